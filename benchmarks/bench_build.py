"""Building a map from a one-hour recording at 0.25 mm (issue: build from recordings).

    python benchmarks/bench_build.py [--minutes M]

An hour of flange poses at 250 Hz (a raster at 3 mm/s over a 40 mm cube, tool pointing
down), forces at 100 Hz, and a classification timeline at 300 entries/s; `build_map` turns
them into tips (interpolation, tip offset, deflection, directions) and enters them at
0.25 mm with Optimizations 1+2. Reports seconds per stage and the multiple of real time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lmaps.building.build import build_map
from lmaps.building.tips import tip_timeline
from lmaps.calibration.compliance import Compliance
from lmaps.calibration.tool import ToolModel
from lmaps.mapping.grid import Grid
from lmaps.sensing.timeline import Timeline
from lmaps.types import ForceLog, PoseLog


def recording(seconds: float) -> tuple[PoseLog, ForceLog, Timeline]:
    rng = np.random.default_rng(0)
    t_pose = np.arange(0, int(seconds * 250)) * 4_000_000  # 250 Hz
    s = t_pose * 1e-9 * 3.0  # 3 mm/s along a boustrophedon of 32 mm lines
    line, along = np.divmod(s, 32.0)
    x = np.where(line % 2 == 0, along, 32.0 - along) + 4
    y = 4 + (line % 19) * 1.6875
    z = 36 - (line // 19) * 1.0
    tip = np.column_stack([x, y, np.maximum(z, 2.0)])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t_pose.size, 1))  # 180 deg about x: tool points down
    flange = tip + np.array([0.0, 0.0, 180.0])  # tip = p + R t with R = diag(1, -1, -1)
    poses = PoseLog(t_pose.astype(np.int64), flange, q)
    t_force = np.sort(rng.integers(0, t_pose[-1], int(seconds * 100))).astype(np.int64)
    f = rng.normal(0, 3, (t_force.size, 3))
    force = ForceLog(t_force, f, np.zeros_like(f))
    t_cls = np.linspace(t_pose[0], t_pose[-1], int(seconds * 300)).astype(np.int64)
    zc = np.interp(t_cls, t_pose, tip[:, 2])
    codes = np.where(zc > 30, 1, np.where(zc > 24, 2, 3)).astype(np.int16)
    tl = Timeline(t_cls, codes, np.ones(t_cls.size, np.float32), ("unknown", "empty", "bone", "dura"))
    return poses, force, tl


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    args = ap.parse_args()
    seconds = args.minutes * 60
    t0 = time.perf_counter()
    poses, force, tl = recording(seconds)
    t1 = time.perf_counter()
    tool = ToolModel.from_blueprint([0.0, 0.0, 180.0])
    comp = Compliance.per_axis([0.065, 0.06, 0.02])
    tip_timeline(poses, tl.t_ns, tool, force=force, compliance=comp)
    t2 = time.perf_counter()
    grid = Grid((0.0, 0.0, 0.0), 0.25, (160, 160, 160))
    built = build_map(poses, tl, tool, force=force, compliance=comp, grid=grid)
    t3 = time.perf_counter()
    insert = (t3 - t2) - (t2 - t1)  # build_map recomputes the tips
    n = tl.t_ns.size
    print(f"{'stage':<34} {'seconds':>8}")
    print(f"{'synthesise the recording':<34} {t1 - t0:>8.1f}")
    print(f"{'tips and directions':<34} {t2 - t1:>8.1f}")
    print(f"{'build_map (tips + insertion)':<34} {t3 - t2:>8.1f}")
    print(f"{'  of which insertion (estimate)':<34} {insert:>8.1f}")
    print(
        f"\n{args.minutes:g} min, {n} entries at 0.25 mm: {t3 - t2:.1f} s = {seconds / (t3 - t2):.0f}x real time; "
        f"{built.report.voxel_events / max(insert, 1e-9) / 1e6:.0f} M voxel events/s in insertion; "
        f"{built.map.histories().n_runs} runs, map state {built.map.nbytes / 2**20:.0f} MB"
    )


if __name__ == "__main__":
    main()
