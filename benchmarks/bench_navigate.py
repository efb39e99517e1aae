"""Power control replayed at 1 kHz (issue 15): time per decision and the multiple of real time.

    python benchmarks/bench_navigate.py                   # one hour of poses (about 10 min)
    python benchmarks/bench_navigate.py --minutes 5       # shorter
    python benchmarks/bench_navigate.py --plan box        # a box plan: the unknown rule is live

The workload: a layered block 40 x 40 x 30 mm at 0.25 mm voxels (4.2 M voxels with the grid's
margin; air 6 mm, bone 6 mm, dura below), a raster (lines 1.6875 mm apart, layers 0.2 mm apart,
from the bone's top down, so the last minutes of an hour reach the dura) at 5 mm/s with a pose
every millisecond, and a classifier result every 10 ms (100 Hz): the layer the tool sphere
meets with the highest rank (bone > dura > empty), from the block's layers at the tool without
removal (a reading for timing, not a simulation of the cut). The plan is the block's
segmentation (``truth``: the plan knows every voxel; the working volume bone and air) or a box
over the block (``box``: it knows nothing, so the map's unknown voxels are checked at every pose).

:func:`lmaps.navigation.replay.replay` enters each result into the online map as it comes (one
map update per result, 100 per second) and decides every pose against the map as it stands.
Printed: decision time per pose (the decide call's wall time over its poses) p50/p99, map update
time p50/p99, the risk-field rebuilds, the replay's multiple of real time and the peak resident
memory. Wall-clock on a shared machine.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.voxel_map import MapSettings
from lmaps.navigation import ControlSettings, Plan, Tool
from lmaps.navigation.replay import Track, replay, summarise
from lmaps.simulation.paths import motion_directions, raster_path

RATE, READ_EVERY, SPEED = 1000, 10, 5.0
SIZE, VOXEL, MARGIN = (40.0, 40.0, 30.0), 0.25, 2.0
BONE_TOP, DURA_TOP = 24.0, 18.0  # air above 24 mm, bone 18-24, dura below
R = 2.25


def workload(seconds: float) -> tuple[Track, Grid]:
    n = int(seconds * RATE)
    line = raster_path(
        (5.0, 5.0, 0.0),
        (35.0, 35.0, BONE_TOP + R - 0.3),
        line_offset_mm=1.6875,
        step_mm=SPEED / RATE,
        layer_step_mm=0.2,
    )
    if line.shape[0] < n:
        raise SystemExit(f"the raster holds {line.shape[0] / RATE:.0f} s, fewer than {seconds:.0f} s")
    p = line[:n]
    t = np.arange(n) / RATE
    v = np.vstack([np.zeros((1, 3)), np.diff(p, axis=0) * RATE])
    table = LabelTable.default()
    pr, tr = p[::READ_EVERY], t[::READ_EVERY]
    bottom, top = pr[:, 2] - R, pr[:, 2] + R
    lab = np.where(
        (bottom < BONE_TOP) & (top > DURA_TOP),
        table.code("bone"),
        np.where(bottom < DURA_TOP, table.code("dura"), table.code("empty")),
    )
    d = motion_directions(pr)
    grid = Grid.from_bounds(np.full(3, -MARGIN), np.asarray(SIZE) + MARGIN, VOXEL)
    track = Track(tr, lab.astype(np.int64), pr, d, t, p, v)
    return track, grid


def plan_of(kind: str, grid: Grid) -> Plan:
    table = LabelTable.default()
    if kind == "box":
        return Plan.box(grid, (0.0, 0.0, 0.0), (40.0, 40.0, 40.0))
    z = grid.all_centres()[:, 2].reshape(grid.shape)
    lab = np.full(grid.shape, table.code("empty"), np.uint8)
    lab[z < BONE_TOP] = table.code("bone")
    lab[z < DURA_TOP] = table.code("dura")
    return Plan.from_labels(grid, lab, table, working=("bone", "empty"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--plan", choices=("truth", "box"), default="truth")
    a = ap.parse_args()
    track, grid = workload(a.minutes * 60)
    plan = plan_of(a.plan, grid)
    print(
        f"{a.minutes:g} min: {track.pose_t_s.size:,} poses at {RATE} Hz, {track.entry_t_s.size:,} results at "
        f"{RATE // READ_EVERY} Hz, grid {grid.shape} = {grid.n_voxels / 1e6:.1f} M voxels at {VOXEL} mm, plan {a.plan}"
    )
    table = LabelTable.default()
    t0 = time.perf_counter()
    r = replay(track, plan, Tool(2 * R), ControlSettings(), MapSettings.from_level("1+2", ShapeSpec(4.5, 5.5)), table)
    wall = time.perf_counter() - t0
    s = summarise(track, r)
    duration = float(track.pose_t_s[-1])
    per_pose = wall / track.pose_t_s.size * 1e3
    print(
        f"replay {wall:.1f} s for {duration:.0f} s: {duration / wall:.1f}x real time "
        f"({per_pose:.3f} ms per pose, all in)"
    )
    print(f"decision per pose: p50 {s.decision_ms['p50']:.3f} ms, p99 {s.decision_ms['p99']:.3f} ms (aim p99 < 1 ms)")
    print(
        f"map update: p50 {s.update_ms['p50']:.3f} ms, p99 {s.update_ms['p99']:.3f} ms; {s.updates:,} updates, "
        f"{s.rebuilds} risk-field rebuilds"
    )
    print(
        f"states (s): {s.states_s}; cut-offs {s.cutoffs}; risk entries {s.risk_entries} "
        f"({s.risk_entries_prevented} prevented)"
    )
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    print(
        f"aims: p99 < 1 ms: {'met' if s.decision_ms['p99'] < 1 else 'NOT met'}; "
        f">= 10x real time: {'met' if duration / wall >= 10 else 'NOT met'}"
    )


if __name__ == "__main__":
    main()
