"""Registration speed and memory (issue 19): a 0.25 mm map of about 10^5 known voxels registered
to a 512 x 512 x 200 label volume.

    python benchmarks/bench_register.py [--work DIR] [--volume 512,512,200] [--ct-voxel 0.4]

The volume is a "CT" of a ridged bone layer over dura (the bone top z = 40 + 2 sin(2 pi x / 15)
cos(2 pi y / 20) + 0.1 (x - x_mid) mm; 6 mm of bone; ``--ct-voxel`` mm voxels, so 205 x 205 x
80 mm at 0.4 mm), written as an lmaps volume file. The map: the same environment seen through a
known 2 mm / 3 degree misalignment (the turn about the patch's centre), known on a 16 x 16 mm
patch of the surface at 0.25 mm (64 x 64 columns, 24 voxels deep: 98,304 known voxels), written
as an lmaps map. Then ``lmaps register
MAP --to VOLUME -o REG.h5 --json`` in a subprocess under ``/usr/bin/time``: seconds, peak
resident memory (MB = 2**20 bytes), the command's own ``peak_rss_mb``, and the transform's error
against the known one. One method is measured: lmaps's ICP (SimpleITK is not a dependency: see
docs/registration.md).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation


def labels_at(points: np.ndarray, x_mid: float, top0: float) -> np.ndarray:
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    top = top0 + 2.0 * np.sin(2 * np.pi * x / 15) * np.cos(2 * np.pi * y / 20) + 0.1 * (x - x_mid)
    return np.where(z > top, 1, np.where(z > top - 6.0, 2, 3)).astype(np.uint8)  # empty, bone, dura


def patch_and_truth(x_mid: float, y_mid: float, top0: float) -> tuple[Any, np.ndarray]:
    """The map's grid (64 x 64 columns of 0.25 mm, 48 deep, around the surface at the volume's
    middle) and the true map -> volume transform: 3 degrees about the patch's centre and 2 mm."""
    from lmaps.mapping.grid import Grid

    g = Grid((x_mid - 8.0, y_mid - 8.0, top0 - 5.0), 0.25, (64, 64, 48))
    axis = np.array([0.3, -0.5, 0.81])
    R = Rotation.from_rotvec(np.radians(3.0) * axis / np.linalg.norm(axis)).as_matrix()
    centre = np.array([x_mid, y_mid, top0])
    truth = np.eye(4)
    truth[:3, :3] = R
    truth[:3, 3] = centre - R @ centre + 2.0 * np.array([0.6, 0.64, -0.48])
    return g, truth


def lmaps() -> list[str]:
    exe = shutil.which("lmaps")
    return [exe] if exe else [sys.executable, "-m", "lmaps.cli.main"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None, help="folder for the files (default: temporary)")
    ap.add_argument("--volume", default="512,512,200", help="voxels of the volume (default 512,512,200)")
    ap.add_argument("--ct-voxel", type=float, default=0.4, help="voxel size of the volume, mm (default 0.4)")
    args = ap.parse_args()
    from lmaps.formats.map_file import write_map, write_volume
    from lmaps.formats.provenance import Provenance
    from lmaps.mapping.grid import Grid
    from lmaps.mapping.histories import Histories
    from lmaps.mapping.labels import LabelTable
    from lmaps.mapping.voxel_map import MapSettings, VoxelMap

    work = (args.work or Path(tempfile.mkdtemp(prefix="bench-register-"))).resolve()
    work.mkdir(parents=True, exist_ok=True)
    shape = tuple(int(v) for v in args.volume.split(","))
    ct = Grid((0.0, 0.0, 0.0), args.ct_voxel, shape)  # type: ignore[arg-type]
    x_mid, top0 = shape[0] * args.ct_voxel / 2, shape[2] * args.ct_voxel / 2
    print(f"work folder {work}; cores: {os.cpu_count()}; volume {shape} at {args.ct_voxel} mm "
          f"({np.prod(shape) / 1e6:.1f} M voxels)")
    t0 = time.perf_counter()
    vol = np.empty(shape, np.uint8)
    for i in range(shape[0]):  # a slab at a time: the centres of 52 M voxels would be 1.2 GB
        idx = np.stack(np.meshgrid([i], np.arange(shape[1]), np.arange(shape[2]), indexing="ij"), -1).reshape(-1, 3)
        vol[i] = labels_at(ct.centres(idx), x_mid, top0).reshape(shape[1], shape[2])
    write_volume(work / "ct.h5", ct, LabelTable.default(), {"initial": vol}, Provenance.capture({}))
    del vol
    # the map: 64 x 64 columns of 0.25 mm around the surface at the volume's middle; its voxel at
    # x_map is the volume's point T x_map, T (map -> volume) 3 degrees about the patch's centre
    # and 2 mm (a turn about the volume's corner would move a patch 100 mm away by 5 mm)
    g, truth = patch_and_truth(x_mid, shape[1] * args.ct_voxel / 2, top0)
    lab = labels_at(g.all_centres() @ truth[:3, :3].T + truth[:3, 3], x_mid, top0)
    z = np.arange(g.n_voxels) % g.shape[2]
    known = np.flatnonzero((z >= 12) & (z < 36))  # 24 voxels of depth around the surface
    h = Histories(known, lab[known], np.zeros(known.size), np.ones(known.size),
                  np.ones(known.size, np.uint32), g.n_voxels)
    write_map(work / "map.h5", VoxelMap.from_histories(g, LabelTable.default(), MapSettings(), h),
              Provenance.capture({}))
    print(f"files written in {time.perf_counter() - t0:.0f} s; map: {known.size:,} known voxels")
    cmd = [*lmaps(), "register", str(work / "map.h5"), "--to", str(work / "ct.h5"), "-o", str(work / "reg.h5"),
           "--json"]
    t1 = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    seconds = time.perf_counter() - t1
    if p.returncode != 0:
        print(f"lmaps register failed ({p.returncode}): {p.stderr.strip().splitlines()[-1:]}")
        return
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
    out = json.loads(p.stdout)
    T = np.asarray(out["transform"])
    E = T @ np.linalg.inv(truth)
    e_mm = float(np.linalg.norm(E[:3, 3]))
    e_deg = float(np.degrees(np.linalg.norm(Rotation.from_matrix(E[:3, :3]).as_rotvec())))
    print(f"{'method':<8} {'seconds':>8} {'RSS MB':>8} {'json MB':>8} {'error mm':>9} {'error deg':>9} {'pairs':>8}")
    print(f"{'icp':<8} {seconds:>8.1f} {int(rss.group(1)) / 1024 if rss else float('nan'):>8.0f} "
          f"{out.get('peak_rss_mb', '-'):>8} {e_mm:>9.3f} {e_deg:>9.3f} {out.get('pairs', '-'):>8}")
    print(f"unconstrained: {out.get('unconstrained')}; rms {out.get('rms_mm'):.3f} mm")


if __name__ == "__main__":
    main()
