"""The batch pipeline: serial against --jobs 2 against a 2-worker Dask LocalCluster.

    python benchmarks/bench_batch.py [--n 12] [--work DIR]

Makes N synthetic milling recordings once (``lmaps.workflow.synth``, the sample_data
configurations, raster and brownian alternately, seeds 100, 101, ...) plus one pivot and one
compliance recording, then runs ``run_pipeline`` on them serially (``--jobs 1``), on two
local processes (``--jobs 2``) and, when ``distributed`` is importable, on a LocalCluster of
two single-threaded worker processes (its start-up timed apart). Prints wall times,
speed-ups, the per-recording cost (seconds of the per-recording tasks of the serial run) and
each scheduler's per-recording overhead (worker-seconds beyond the serial run's, per
recording), then an estimate for 1,000 recordings on 8 machines of 16 cores.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lmaps.workflow.pipeline import PipelineOptions, PipelineResult, run_pipeline
from lmaps.workflow.synth import SynthComplianceOptions, SynthMillingOptions, SynthPivotOptions, synth

CONFIGS = Path(__file__).resolve().parents[1] / "sample_data" / "configs"


def make_study(folder: Path, n: int) -> None:
    for i in range(n):
        path = ("raster", "brownian")[i % 2]
        synth(SynthMillingOptions(folder / f"milling-{i:03d}", seed=100 + i, config=CONFIGS / f"milling-{path}.toml",
                                  path=path))
    synth(SynthPivotOptions(folder / "pivot", seed=3))
    synth(SynthComplianceOptions(folder / "compliance", seed=4))


def per_recording(result: PipelineResult) -> tuple[float, float]:
    """(seconds of the per-recording tasks per milling recording, seconds of everything else)."""
    names = {s.name for s in result.sessions}
    own = sum(s for k, s in result.task_seconds if k.partition(":")[2] in names)
    return own / len(names), result.seconds - own


def _all_built(name: str, result: PipelineResult, n: int) -> None:
    """A failed recording would make every per-recording figure wrong: stop instead."""
    if result.failed or len(result.sessions) != n:
        raise SystemExit(f"{name}: {len(result.sessions)} of {n} milling recordings built; failed: {result.failed}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=12, help="milling recordings (default 12)")
    ap.add_argument("--work", type=Path, default=None, help="folder for recordings and outputs (default: temporary)")
    args = ap.parse_args()
    work = (args.work or Path(tempfile.mkdtemp(prefix="bench-batch-"))).resolve()  # absolute: Dask workers use paths
    study = work / "study"
    t0 = time.perf_counter()
    if not study.exists():
        make_study(study, args.n)
    print(f"{args.n} milling recordings + pivot + compliance in {study} ({time.perf_counter() - t0:.1f} s to make)")
    print(f"cores: {os.cpu_count()}")

    rows: list[tuple[str, int, float, float | None]] = []  # (scheduler, workers, wall s, start-up s)
    runs: dict[str, PipelineResult] = {}
    for name, jobs in (("serial (--jobs 1)", 1), ("local processes (--jobs 2)", 2)):
        out = work / f"out-jobs{jobs}"
        shutil.rmtree(out, ignore_errors=True)
        t = time.perf_counter()
        runs[name] = run_pipeline(PipelineOptions(study, out, jobs=jobs))
        rows.append((name, jobs, time.perf_counter() - t, None))
        _all_built(name, runs[name], args.n)
    try:
        from distributed import LocalCluster
    except ImportError:
        print("distributed is not importable: no LocalCluster run (pip install 'lmaps[dask]')")
    else:
        t = time.perf_counter()
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)  # type: ignore[no-untyped-call]
        startup = time.perf_counter() - t
        try:
            out = work / "out-dask"
            shutil.rmtree(out, ignore_errors=True)
            t = time.perf_counter()
            runs["dask"] = run_pipeline(PipelineOptions(study, out, scheduler=cluster.scheduler_address))
            rows.append(("Dask LocalCluster, 2 workers", 2, time.perf_counter() - t, startup))
            _all_built("dask", runs["dask"], args.n)
        finally:
            cluster.close()  # type: ignore[no-untyped-call]

    serial = rows[0][2]
    cost, shared = per_recording(runs["serial (--jobs 1)"])
    report = (serial - runs["serial (--jobs 1)"].seconds) / args.n  # the report, after the tasks, in this process
    print()
    print("| scheduler | workers | wall (s) | speed-up | overhead per recording (worker-s) |")
    print("|---|---:|---:|---:|---:|")
    for name, workers, wall, startup in rows:
        overhead = (workers * wall - serial) / args.n
        extra = "" if startup is None else f" (+ {startup:.1f} s cluster start-up)"
        print(f"| {name} | {workers} | {wall:.1f}{extra} | {serial / wall:.2f}x | {overhead:+.2f} |")
    print()
    print(f"serial: {cost:.2f} s per milling recording in its tasks (ingest, training, milling, its report "
          f"section with the figures), {shared:.1f} s in the shared tasks (pivot, compliance, label check) and "
          f"the orchestration, {report:.2f} s per recording joining the report and summaries afterwards in the "
          "calling process")
    dask_overhead = max(0.0, (2 * rows[-1][2] - serial) / args.n) if "dask" in runs else 0.0
    cores, n_big = 8 * 16, 1000
    waves = math.ceil(n_big / cores)
    estimate = shared + waves * (cost + dask_overhead) + n_big * report
    print(f"estimate, {n_big} recordings on 8 machines x 16 cores ({cores} Dask workers): {shared:.0f} s shared + "
          f"{waves} waves x ({cost:.1f} + {dask_overhead:.1f}) s + {n_big} x {report:.2f} s joining the report "
          f"= {estimate / 60:.1f} min (assumes: per-recording cost independent of N, i.e. a given or fixed-size "
          "classifier training; one worker per core with memory to spare; a shared file system that keeps up; "
          "the report's joining serial and linear in N)")


if __name__ == "__main__":
    main()
