"""Map core benchmark: insertion, queries, memory; fast kernels against the reference.

    python benchmarks/bench_map.py            # the full table (about a minute)
    python benchmarks/bench_map.py --quick    # smaller workloads

Workloads: a 40 mm cube at 1 mm and 0.25 mm voxels; a raster path and a random walk;
10^5 entries at 1 mm, 10^4 at 0.25 mm; all four optimisation levels. Labels come from a
layered block (empty above z=30 mm, bone 24-30, dura below) at the tool centre.
Times are wall-clock on a shared machine: compare ratios within one run.
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lmaps.mapping.grid import Grid
from lmaps.mapping.histories import BYTES_PER_RUN
from lmaps.mapping.query import query_many
from lmaps.mapping.voxel_map import LEVELS, MapSettings, VoxelMap


def raster(n: int, step: float, line: float = 1.6875) -> np.ndarray:
    """Back-and-forth lines in x, offset `line` in y, layers 1 mm apart from z=32 down."""
    xs = np.arange(4.0, 36.0, step)
    pts = []
    z, y, flip = 32.0, 4.0, False
    while sum(len(p) for p in pts) < n:
        row = xs[::-1] if flip else xs
        pts.append(np.column_stack([row, np.full(row.size, y), np.full(row.size, z)]))
        flip = not flip
        y += line
        if y > 36.0:
            y, z = 4.0, z - 1.0
    return np.concatenate(pts)[:n]


def random_walk(n: int, step: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = np.empty((n, 3))
    p[0] = (20.0, 20.0, 28.0)
    steps = rng.normal(0, step, (n, 3))
    for i in range(1, n):  # reflect at the box walls (benchmark setup only)
        q = p[i - 1] + steps[i]
        p[i] = np.where((q < 3) | (q > 37), p[i - 1] - steps[i], q)
    return p


def layered_labels(p: np.ndarray) -> np.ndarray:
    z = p[:, 2]
    return np.where(z > 30, 1, np.where(z > 24, 2, 3)).astype(np.int64)


def timeline(kind: str, n: int, voxel: float) -> tuple[np.ndarray, ...]:
    step = 0.3 if voxel >= 1 else 0.1
    p = raster(n, step) if kind == "raster" else random_walk(n, step)
    d = np.gradient(p, axis=0)
    return layered_labels(p), np.arange(n) / 300.0, p, d


def bench_insert(voxel: float, kind: str, n: int, level: str, method: str = "auto") -> dict[str, float]:
    grid = Grid((0.0, 0.0, 0.0), voxel, (int(40 / voxel),) * 3)
    lab, t, p, d = timeline(kind, n, voxel)
    m = VoxelMap(grid, settings=MapSettings.from_level(level))
    tracemalloc.start()
    t0 = time.perf_counter()
    r = m.insert_batch(lab, t, p, d, method=method)
    dt = time.perf_counter() - t0
    h = m.histories()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # Single entry latency, at the end of the timeline.
    t1 = time.perf_counter()
    k = 50
    for i in range(k):
        m.insert(int(lab[-1]), float(t[-1]) + 1 + i, p[-1], d[-1])
    single_ms = (time.perf_counter() - t1) / k * 1e3
    # Batched queries: 10^4 poses at once.
    q = min(10_000, n)
    t2 = time.perf_counter()
    query_many(m, t[:q], p[:q], d[:q], mode="at")
    qps = q / (time.perf_counter() - t2)
    return {
        "events_per_s": r.voxel_events / dt,
        "entries_per_s": n / dt,
        "seconds": dt,
        "single_ms": single_ms,
        "queries_per_s": qps,
        "runs": h.n_runs,
        "bytes_per_run": BYTES_PER_RUN,
        "state_mb": m.nbytes / 2**20,
        "peak_mb": peak / 2**20,
        "events": r.voxel_events,
    }


def bench_reference(n: int = 40) -> tuple[float, float]:
    """Voxel events per second of the reference and of the fast code on the same workload."""
    from tests.reference_map import ReferenceMap

    grid = Grid((0.0, 0.0, 0.0), 1.0, (16, 16, 16))
    lab, t, p, d = timeline("walk", n, 1.0)
    p = p - 12.0  # bring the walk into the 16 mm grid
    ref = ReferenceMap((0.0, 0.0, 0.0), 1.0, (16, 16, 16))
    t0 = time.perf_counter()
    for i in range(n):
        ref.insert(int(lab[i]), float(t[i]), tuple(p[i]), tuple(d[i]))
    ref_s = time.perf_counter() - t0
    m = VoxelMap(grid)
    reps = 200
    t1 = time.perf_counter()
    for _ in range(reps):
        m = VoxelMap(grid)
        r = m.insert_batch(lab, t, p, d)
    fast_s = (time.perf_counter() - t1) / reps
    return r.voxel_events / ref_s, r.voxel_events / fast_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10x smaller timelines")
    args = ap.parse_args()
    scale = 10 if args.quick else 1
    rows = []
    for voxel, n in ((1.0, 100_000 // scale), (0.25, 10_000 // scale)):
        for kind in ("raster", "walk"):
            for level in LEVELS:
                rows.append((voxel, kind, level, n, bench_insert(voxel, kind, n, level)))
    hdr = (
        f"{'voxel':>6} {'path':>6} {'level':>7} {'entries':>8} {'Mevents/s':>10} {'entries/s':>10} "
        f"{'1 entry ms':>10} {'queries/s':>10} {'runs':>9} {'B/run':>6} {'state MB':>9} {'peak MB':>8}"
    )
    print(hdr)
    print("-" * len(hdr))
    for voxel, kind, level, n, r in rows:
        print(
            f"{voxel:>6} {kind:>6} {level:>7} {n:>8} {r['events_per_s'] / 1e6:>10.1f} "
            f"{r['entries_per_s']:>10.0f} {r['single_ms']:>10.3f} {r['queries_per_s']:>10.0f} "
            f"{r['runs']:>9} {r['bytes_per_run']:>6} {r['state_mb']:>9.1f} {r['peak_mb']:>8.1f}"
        )
    print()
    for voxel in (1.0, 0.25):
        n = 20_000 // scale if voxel == 1.0 else 2_000 // scale
        s = bench_insert(voxel, "raster", n, "opt1+2", "sorted")["events_per_s"]
        dn = bench_insert(voxel, "raster", n, "opt1+2", "dense")["events_per_s"]
        print(
            f"kernels at {voxel} mm (raster, opt1+2): sorted {s / 1e6:.1f} M events/s, "
            f"dense {dn / 1e6:.1f} M events/s"
        )
    ref, fast = bench_reference()
    print(
        f"reference (pure Python, scans the grid per entry) vs fast, 1 mm, 40 entries on 16^3: "
        f"{ref / 1e3:.1f} k events/s vs {fast / 1e6:.2f} M events/s = {fast / ref:.0f}x"
    )
    # One hour at 300 entries/s at 0.25 mm, extrapolated from the raster opt1+2 run.
    r = next(r for v, k, lv, n, r in rows if v == 0.25 and k == "raster" and lv == "opt1+2")
    n = next(n for v, k, lv, n, _ in rows if v == 0.25 and k == "raster" and lv == "opt1+2")
    per_entry = r["runs"] * BYTES_PER_RUN / n
    dense = 64e6 / 64 * 21 / 2**20  # 160^3 voxels x 21 bytes of open-run state
    hour = 300 * 3600
    print(
        f"one hour at 300 entries/s, 0.25 mm: {r['events'] / n * hour / r['events_per_s']:.0f} s to enter "
        f"({hour / (r['events'] / n * hour / r['events_per_s']):.0f}x faster than real time is "
        f"{hour / 300 / (r['events'] / n * hour / r['events_per_s']):.1f}x real time); memory <= "
        f"{dense:.0f} MB dense + {per_entry * hour / 2**20:.0f} MB runs if runs kept growing at this "
        f"path's rate (they cannot exceed the label changes of the voxels swept)"
    )


if __name__ == "__main__":
    main()
