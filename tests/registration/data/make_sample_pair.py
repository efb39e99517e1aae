"""Make ``sample_pair.npz``: the boundary points ``lmaps register`` pairs when the Brownian
recording's map is registered to the raster recording's PTM (both from sample_data's logs,
no truth, both channels smoothed), the real-recording case where the refit walked 38 degrees.

    lmaps pipeline DIR -o OUT --blueprint 0,0,180 --smooth forward-backward   # DIR: sample_data
    lmaps map view OUT/milling-raster/map.h5 --view ptm -o ptm-raster.h5       # without truth.h5
    python tests/registration/data/make_sample_pair.py OUT/milling-brownian/map.h5 ptm-raster.h5

Both maps share the robot's base frame: the true registration is the identity.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from lmaps.formats.map_file import read_map, read_volumes
from lmaps.mapping.lattice import Lattice
from lmaps.mapping.views import project
from lmaps.registration import boundary_points
from lmaps.workflow.register import volume_near_map

LABELS = ("bone", "dura")


def main(map_path: str, ptm_path: str) -> None:
    m = read_map(map_path).map
    mine = project(m.histories(), "ptm").reshape(m.grid.shape)
    grid, table, volumes = read_volumes(ptm_path)
    theirs = np.asarray(next(iter(volumes.values()))).reshape(grid.shape)
    src = boundary_points(m.grid, mine, tuple(m.labels.code(n) for n in LABELS))
    near_grid, near = volume_near_map(m.grid, mine, None, Lattice.of_grid(grid), theirs)
    tgt = boundary_points(near_grid, near, tuple(table.code(n) for n in LABELS))
    # label codes as positions in LABELS, as the register step pairs them
    by = {n: i for i, n in enumerate(LABELS)}
    out = {}
    for side, pts, names in (("source", src, m.labels.names), ("target", tgt, table.names)):
        lut = np.array([by.get(n, -1) for n in names])
        out[f"{side}_points"] = pts.points_mm.astype(np.float32)
        out[f"{side}_normals"] = pts.normals.astype(np.float32)
        out[f"{side}_labels"] = lut[pts.labels].astype(np.int8)
    np.savez_compressed(Path(__file__).with_name("sample_pair.npz"), **out)


if __name__ == "__main__":
    main(*sys.argv[1:3])
