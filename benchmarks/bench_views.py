"""The reading votes' view against the paper's PTM / TFM views (issue 17's speed target).

    python benchmarks/bench_views.py          # the paper experiment's raster and Brownian maps
    python benchmarks/bench_views.py --quick  # one repeat

Maps: ``lmaps experiment paper``'s complete raster and Brownian runs (seed 0, Opt 1+2, the
paper's 4.5 / 5.5 mm tool on 0.5 mm voxels). Per map, best of ``--repeat`` wall-clock times:

- ``histories``: the map's run-length histories (what every view of the map reads);
- ``ptm``, ``tfm``: the paper's views from the histories (``lmaps.mapping.views.project``);
- ``votes (stored)``: the reading votes from counts kept while the map was built
  (``lmaps build --votes``): the argmax ``vote_labels``; the target is within 2x ``ptm``;
- ``votes (count, compiled)`` / ``(count, numpy)``: counting them afterwards from the entries
  (a map file's /timeline, as ``map view --view votes`` does for a map built without --votes);
- ``insert``: the compiled insertion that built the map, for scale.

Times are wall-clock on a shared machine: compare ratios within one run.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lmaps.mapping.views import project
from lmaps.mapping.votes import VoteCounter, vote_labels
from lmaps.mapping.voxel_map import MapSettings, VoxelMap
from lmaps.simulation.experiment import PaperSetup
from lmaps.simulation.miller import SensorModel, simulate


def best(fn: Callable[[], Any], repeat: int) -> float:
    """The best of ``repeat`` wall-clock times (ms)."""
    out = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t)
    return out * 1e3


def bench_case(setup: PaperSetup, path: str, repeat: int) -> tuple[int, dict[str, float]]:
    """The entries of the complete run on ``path`` and the times (ms) of the module notes."""
    env = setup.environment()
    run = simulate(env, setup.path(path, 0), shapes=setup.shapes, sensor=SensorModel(seed=0),
                   exploration="complete", contacts=setup.contacts, dt_s=setup.dt_s,
                   max_steps=setup.brownian_max_steps)
    settings = MapSettings.from_level("opt1+2", setup.shapes)

    def insert() -> VoxelMap:
        m = VoxelMap(env.grid, env.labels, settings)
        m.insert_batch(run.readings, run.times, run.map_positions, run.directions)
        return m

    m = insert()

    def count(method: str) -> Any:
        c = VoteCounter(m.stencils, len(m.labels.names))
        for lo in range(0, run.steps, 1 << 16):
            sl = slice(lo, lo + (1 << 16))
            c.add(run.readings[sl], run.map_positions[sl], run.directions[sl], method=method)
        return c.result()

    votes = count("compiled")  # compiles once, outside the timings
    h = m.histories()
    return run.steps, {
        "histories": best(m.histories, repeat),
        "ptm": best(lambda: project(h, "ptm"), repeat),
        "tfm": best(lambda: project(h, "last"), repeat),
        "votes (stored)": best(lambda: vote_labels(votes, m.labels), repeat),
        "votes (count, compiled)": best(lambda: count("compiled"), repeat),
        "votes (count, numpy)": best(lambda: count("numpy"), min(repeat, 2)),
        "insert (compiled)": best(insert, repeat),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one repeat")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat
    print(f"{'map':<18} {'entries':>8} {'what':<26} {'ms':>9} {'x ptm':>7}")
    for path in ("raster", "brownian"):
        steps, times = bench_case(PaperSetup(), path, repeat)
        for what, ms in times.items():
            print(f"{path + ' complete':<18} {steps:>8} {what:<26} {ms:>9.2f} {ms / times['ptm']:>7.2f}")
        ratio = times["votes (stored)"] / times["ptm"]
        print(f"{'':<18} {'':>8} target: votes (stored) within 2x ptm: {'met' if ratio <= 2 else 'NOT met'} "
              f"({ratio:.2f}x)")


if __name__ == "__main__":
    main()
