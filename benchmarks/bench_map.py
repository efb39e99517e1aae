"""Map core benchmark: insertion, queries, memory; fast kernels against the reference.

    python benchmarks/bench_map.py            # the full table (about a minute)
    python benchmarks/bench_map.py --quick    # smaller workloads

Workloads: a 40 mm cube at 1 mm and 0.25 mm voxels; a raster path and a random walk;
10^5 entries at 1 mm, 10^4 at 0.25 mm; the four optimisation levels and Opt 1+2+3. Labels come from a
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
from lmaps.mapping.voxel_map import ALL_LEVELS, MapSettings, VoxelMap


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
    m.insert_batch(lab[:1], t[:1] - 1.0, p[:1], d[:1], method=method)  # compile/load kernels first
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
    # Batched queries: 10^4 poses at once (histories built beforehand, as after loading a map).
    q = min(10_000, n)
    m.histories()
    query_many(m, t[:1], p[:1], d[:1], mode="at")  # compile/load the query kernel first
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


def bench_reference(n: int = 150) -> tuple[float, float]:
    """Voxel events per second of the reference and of the fast code on the same workload
    (20^3 grid at 1 mm; the reference scans the whole grid per entry, as its clarity asks)."""
    from tests.reference_map import ReferenceMap

    grid = Grid((0.0, 0.0, 0.0), 1.0, (20, 20, 20))
    lab, t, p, d = timeline("walk", n, 1.0)
    p = p - 10.0  # bring the walk into the 20 mm grid
    ref = ReferenceMap((0.0, 0.0, 0.0), 1.0, (20, 20, 20))
    t0 = time.perf_counter()
    for i in range(n):
        ref.insert(int(lab[i]), float(t[i]), tuple(p[i]), tuple(d[i]))
    ref_s = time.perf_counter() - t0
    reps = 100
    VoxelMap(grid).insert_batch(lab, t, p, d)
    t1 = time.perf_counter()
    for _ in range(reps):
        r = VoxelMap(grid).insert_batch(lab, t, p, d)
    fast_s = (time.perf_counter() - t1) / reps
    return r.voxel_events / ref_s, r.voxel_events / fast_s


def bench_octomap(voxel: float, n: int) -> tuple[float, float] | None:
    """OctoMap (octomap-python) updating the same voxels one by one, against lmaps."""
    try:
        import octomap
    except ImportError:
        return None
    from lmaps.mapping.shapes import stamp

    grid = Grid((0.0, 0.0, 0.0), voxel, (int(40 / voxel),) * 3)
    lab, t, p, d = timeline("raster", n, voxel)
    m = VoxelMap(grid)
    m.insert_batch(lab[:1], t[:1] - 1, p[:1], d[:1])
    t0 = time.perf_counter()
    r = m.insert_batch(lab, t, p, d)
    ours = r.voxel_events / (time.perf_counter() - t0)
    st, _ = stamp(m.stencils, p, d)
    centres = grid.centres(grid.unravel(st.voxel))
    tree = octomap.OcTree(voxel)
    t1 = time.perf_counter()
    tree.updateNodes(centres, True, lazy_eval=True)
    theirs = centres.shape[0] / (time.perf_counter() - t1)
    return ours, theirs


def bench_hour() -> None:
    """One hour at 300 entries/s at 0.25 mm: a raster at 3 mm/s feed over the 40 mm cube."""
    n = 300 * 3600
    grid = Grid((0.0, 0.0, 0.0), 0.25, (160, 160, 160))
    p = raster(n, 0.01)
    lab, t, d = layered_labels(p), np.arange(n) / 300.0, np.gradient(p, axis=0)
    m = VoxelMap(grid)
    tracemalloc.start()
    t0 = time.perf_counter()
    r = m.insert_batch(lab, t, p, d)
    dt = time.perf_counter() - t0
    runs = m.histories().n_runs
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(
        f"one hour (1.08e6 entries) at 0.25 mm, opt1+2: {dt:.1f} s ({3600 / dt:.0f}x real time), "
        f"{r.voxel_events / dt / 1e6:.0f} M events/s, {runs} runs, state {m.nbytes / 2**20:.0f} MB, "
        f"peak traced {peak / 2**20:.0f} MB"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10x smaller timelines")
    ap.add_argument("--hour", action="store_true", help="also enter one hour of entries at 0.25 mm")
    args = ap.parse_args()
    scale = 10 if args.quick else 1
    rows = []
    for voxel, n in ((1.0, 100_000 // scale), (0.25, 10_000 // scale)):
        for kind in ("raster", "walk"):
            for level in ALL_LEVELS:  # the paper's four and Opt 1+2+3, side by side
                rows.append((voxel, kind, level, n, bench_insert(voxel, kind, n, level)))
    hdr = (
        f"{'voxel':>6} {'path':>6} {'level':>8} {'entries':>8} {'Mevents/s':>10} {'entries/s':>10} "
        f"{'1 entry ms':>10} {'queries/s':>10} {'runs':>9} {'B/run':>6} {'state MB':>9} {'peak MB':>8}"
    )
    print(hdr)
    print("-" * len(hdr))
    for voxel, kind, level, n, r in rows:
        print(
            f"{voxel:>6} {kind:>6} {level:>8} {n:>8} {r['events_per_s'] / 1e6:>10.1f} "
            f"{r['entries_per_s']:>10.0f} {r['single_ms']:>10.3f} {r['queries_per_s']:>10.0f} "
            f"{r['runs']:>9} {r['bytes_per_run']:>6} {r['state_mb']:>9.1f} {r['peak_mb']:>8.1f}"
        )
    print()
    for voxel in (1.0, 0.25):
        n = 20_000 // scale if voxel == 1.0 else 2_000 // scale
        rates = {
            k: bench_insert(voxel, "raster", n, "opt1+2", k)["events_per_s"]
            for k in ("compiled", "sorted", "dense")
        }
        print(
            f"kernels at {voxel} mm (raster, opt1+2, {n} entries): "
            + ", ".join(f"{k} {v / 1e6:.1f}" for k, v in rates.items())
            + " M events/s"
        )
    ref, fast = bench_reference()
    print(
        f"reference (pure Python) vs fast, 1 mm, 150 entries on 20^3: {ref / 1e3:.1f} k events/s "
        f"vs {fast / 1e6:.2f} M events/s = {fast / ref:.0f}x"
    )
    for voxel, n in ((1.0, 20_000 // scale), (0.25, 2_000 // scale)):
        o = bench_octomap(voxel, n)
        if o is None:
            print("OctoMap: not installed (pip install octomap-python to compare)")
            break
        print(
            f"OctoMap updateNodes on the same voxel events at {voxel} mm: lmaps {o[0] / 1e6:.1f} vs "
            f"OctoMap {o[1] / 1e6:.2f} M events/s = {o[0] / o[1]:.0f}x"
        )
    if args.hour:
        bench_hour()


if __name__ == "__main__":
    main()
