"""A small map with a history, a time origin and a timeline, for the export tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lmaps.formats.map_file import write_map
from lmaps.formats.provenance import Provenance
from lmaps.mapping.grid import Grid
from lmaps.mapping.voxel_map import VoxelMap

# Second 0 of the map: epoch 1700000000.25 s on the recordings' clock.
T0_NS = 1_700_000_000_250_000_000
# An off-origin, non-cubic grid (0.5 mm voxels), so axis order and origin mistakes show.
GRID = Grid((-3.0, 2.0, 10.0), 0.5, (24, 20, 16))
# The tool moves along +x: empty, bone, bone, dura, empty, bone (codes 1, 2, 2, 3, 1, 2).
CODES = np.array([1, 2, 2, 3, 1, 2], dtype=np.uint8)
TIMES = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
TIPS = np.array([[0.0 + 1.0 * i, 7.0, 14.0] for i in range(6)])


def history_map(path: Path, *, version1: bool = False) -> VoxelMap:
    """Write the map (format version 2 with t0 and the 'recording' clock, or as a version-1
    file: no time origin) and return it."""
    m = VoxelMap(GRID)
    directions = np.tile([1.0, 0.0, 0.0], (CODES.size, 1))
    m.insert_batch(CODES, TIMES, TIPS, directions)
    timeline = {
        "t_ns": T0_NS + (TIMES * 1e9).astype(np.int64),
        "times_s": TIMES,
        "positions_mm": TIPS,
        "directions": directions,
        "labels": CODES,
    }
    prov = Provenance.capture({}, command_line="lmaps build ...")
    write_map(path, m, prov, None, timeline, t0_ns=T0_NS, clock="recording", frame_id="base_link")
    if version1:
        import h5py

        with h5py.File(path, "a") as f:  # what files written before the time origin look like
            f.attrs["lmaps_format_version"] = 1
            for key in ("t0_ns", "clock", "frame_id"):
                del f.attrs[key]
    return m
