"""Long recordings in bounded memory (issue 21): 15 min, 1 h and 4 h through every step.

    python benchmarks/bench_long.py [--durations 15m,1h,4h] [--work DIR] [--keep]
                                    [--pipeline/--no-pipeline] [--csv/--no-csv]

For each duration a synthetic Brownian milling recording is made with
``lmaps synth milling --path brownian --set path.brownian_steps=N --set 'block.size_mm=[40.0,40.0,12.0]'``,
N scaled to the duration: the issue's 6,000 steps gave 832 s and 200 steps give 36.1 s, so a
recording lasts about 8.7 s + 0.1372 s per step and N = round((seconds - 8.7) / 0.1372)
(6,496 steps for 15 min, 26,175 for 1 h, 104,890 for 4 h); the real duration is measured
from the session (pose samples / 250 Hz). Then, each step a subprocess (``lmaps ... --json``
under ``/usr/bin/time``): ingest (MCAP + FLAC), ``classify force apply``, ``classify audio
apply``, ``classify fuse``, ``build --voxel 0.25``, ``removal view`` (the tool and compliance
calibrated, the classifiers trained and the removal law fitted once, by ``lmaps pipeline
sample_data``: setup, not timed) and the
``pipeline`` on the recording with the sample pivot and compliance recordings. With
``--csv`` (default) two rows outside the chain: ``ingest CSV``, the same recording's force
and pose written as vendor CSV logs (with the FLAC), and ``ingest 1kHz CSV``, a 6-axis
force log at 1 kHz for the recording's duration (an F/T sensor's own logger: 200 MB an hour).

Printed per duration and step: seconds, the multiple of real time, the peak resident memory
(``/usr/bin/time``'s maximum RSS and the command's own ``peak_rss_mb``, MB = 2**20 bytes)
and, for build, the map's histories (runs x 29 bytes). Then the issue's aims: every step's
peak under 1.5 GB at 4 h; growth from 1 h to 4 h under 10 % (also shown without three times
the histories' bytes for build and the pipeline: the run log, its doubling capacity and the
sorted copy written to the file, which grow with label changes, not with time); the chain
synth + ingest + classify (force, audio, fuse) + build at least 50x real time.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_data"
DURATIONS = {"15m": 900.0, "1h": 3600.0, "4h": 14400.0}
SECONDS_0, SECONDS_PER_STEP = 8.7, 0.1372
BYTES_PER_RUN = 29
CHAIN = ("synth", "ingest", "classify force", "classify audio", "classify fuse", "build")
AIM_MB, AIM_GROWTH, AIM_SPEED = 1536.0, 0.10, 50.0


@dataclass
class Step:
    name: str
    seconds: float
    time_mb: float | None
    json_mb: float | None
    out: dict[str, object]
    error: str = ""


def seconds_of(text: str) -> float:
    """``90s``, ``15m``, ``4h`` as seconds."""
    unit = {"s": 1.0, "m": 60.0, "h": 3600.0}.get(text[-1:])
    try:
        value = float(text[:-1])
    except ValueError:
        value = -1.0
    if unit is None or not value > 0:
        raise SystemExit(f"a duration is a number with s, m or h (15m, 1h, 4h), got {text!r}")
    return value * unit


def steps_for(seconds: float) -> int:
    return max(1, round((seconds - SECONDS_0) / SECONDS_PER_STEP))


def lmaps() -> list[str]:
    exe = Path(sys.executable).with_name("lmaps")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "lmaps.cli.main"]


def run(name: str, args: list[str], cwd: Path) -> Step:
    """One ``lmaps`` command with ``--json``, under /usr/bin/time where there is one."""
    argv = [*lmaps(), *args, "--json"]
    stats = cwd / f".time-{name.replace(' ', '-')}.txt"
    timer = Path("/usr/bin/time")
    if timer.exists():
        argv = [str(timer), "-f", "%M", "-o", str(stats), *argv]
    t = time.perf_counter()
    p = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - t
    time_mb = None
    if stats.exists():
        lines = [x for x in stats.read_text().split() if x.isdigit()]
        time_mb = int(lines[-1]) / 1024 if lines else None
        stats.unlink()
    if p.returncode != 0:
        why = (p.stderr.strip().splitlines() or ["?"])[-1]
        sys.stderr.write(f"{name} failed with exit {p.returncode}: {why}\n")
        return Step(name, seconds, time_mb, None, {}, f"exit {p.returncode}: {why}")
    out = json.loads(p.stdout)
    peak = out.get("peak_rss_mb")
    return Step(name, seconds, time_mb, float(peak) if isinstance(peak, (int, float)) else None, out)


def setup(work: Path) -> dict[str, Path]:
    """Tool, compliance and classifiers from the sample data's pipeline (once)."""
    out = work / "setup"
    if not (out / "tool.h5").exists():
        shutil.rmtree(out, ignore_errors=True)
        subprocess.run([*lmaps(), "pipeline", str(SAMPLES), "-o", str(out)], check=True, capture_output=True)
    m = out / "milling-brownian"
    return {"tool": out / "tool.h5", "compliance": out / "compliance.h5", "force": m / "force-model.h5",
            "audio": m / "audio-model.h5", "removal": m / "removal-law.h5"}


def one_duration(label: str, seconds: float, work: Path, given: dict[str, Path], pipeline: bool,
                 csv: bool) -> tuple[float, list[Step]]:
    d = work / label
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    n = steps_for(seconds)
    rec = d / "study" / "milling"
    rec.parent.mkdir()
    out: list[Step] = [run("synth", ["synth", "milling", "-o", str(rec), "--path", "brownian", "--set",
                                     f"path.brownian_steps={n}", "--set", "block.size_mm=[40.0,40.0,12.0]", "--set",
                                     "audio.in_mcap=false"], d)]
    if out[0].error:
        return 0.0, out
    flac = rec / "audio.flac"
    out.append(run("ingest", ["ingest", str(rec / "recording.mcap"), str(flac), "--audio", str(flac),
                              "-o", str(d / "s.h5")], d))
    streams = out[-1].out.get("streams")
    if not isinstance(streams, dict):
        return 0.0, out
    real = float(streams["pose"]["count"]) / 250.0
    if csv:  # the same recording as a vendor's CSV logs, and a 1 kHz force log: outside the chain
        t0 = time.perf_counter()
        write_csv_logs(d / "s.h5", d / "ft.csv", d / "robot.csv", d / "ft1k.csv", real)
        print(f"  ({label}: CSV logs written in {time.perf_counter() - t0:.0f} s, "
              f"{sum((d / n).stat().st_size for n in ('ft.csv', 'robot.csv', 'ft1k.csv')) / 2**20:.0f} MB)")
        out.append(run("ingest CSV", ["ingest", str(d / "ft.csv"), str(d / "robot.csv"), str(flac), "--audio",
                                      str(flac), "-o", str(d / "s_csv.h5")], d))
        out.append(run("ingest 1kHz CSV", ["ingest", str(d / "ft1k.csv"), "-o", str(d / "s_1k.h5")], d))
        for name in ("ft.csv", "robot.csv", "ft1k.csv", "s_csv.h5", "s_1k.h5"):
            (d / name).unlink()
    out.append(run("classify force", ["classify", "force", "apply", str(given["force"]), str(d / "s.h5"),
                                      "-o", str(d / "force.h5")], d))
    out.append(run("classify audio", ["classify", "audio", "apply", str(given["audio"]), str(d / "s.h5"),
                                      "-o", str(d / "audio.h5")], d))
    out.append(run("classify fuse", ["classify", "fuse", str(d / "force.h5"), str(d / "audio.h5"),
                                     "-o", str(d / "fused.h5")], d))
    out.append(run("build", ["build", str(d / "s.h5"), "--classes", str(d / "fused.h5"), "--tool",
                             str(given["tool"]), "--compliance", str(given["compliance"]), "--voxel", "0.25", "--trim",
                             "-o", str(d / "map.h5")], d))
    out.append(run("removal view", ["removal", "view", str(d / "map.h5"), str(d / "s.h5"), "--law",
                                    str(given["removal"]), "-o", str(d / "removal.h5"), "--quiet"], d))
    if pipeline:
        for name in ("pivot", "compliance"):
            (d / "study" / name).symlink_to(SAMPLES / name, target_is_directory=True)
        out.append(run("pipeline", ["pipeline", str(d / "study"), "-o", str(d / "pout")], d))
    return real, out


def write_csv_logs(session: Path, force: Path, pose: Path, force_1k: Path, seconds: float,
                   rows: int = 200_000) -> None:
    """The session's force and pose as the CSV logs a vendor writes (time in s with nine
    decimals: the stamps exactly), and a 6-axis force log at 1 kHz for ``seconds`` (random
    values, four decimals: a force/torque sensor's own logger), all written in blocks."""
    import h5py
    import numpy as np

    def stamps(t: np.ndarray) -> list[np.ndarray]:
        return [t // 1_000_000_000, t % 1_000_000_000]

    with h5py.File(session, "r") as f:
        for path, g, names, cols in ((force, f["force"], "t,fx,fy,fz,tx,ty,tz", ("force", "torque")),
                                     (pose, f["pose"], "t,x,y,z,qx,qy,qz,qw", ("position", "orientation"))):
            with path.open("w") as fh:
                fh.write(names + "\n")
                for i in range(0, g["t_ns"].shape[0], rows):
                    t = g["t_ns"][i:i + rows]
                    block = np.column_stack([*stamps(t), *(g[c][i:i + rows] for c in cols)])
                    np.savetxt(fh, block, fmt=",".join(["%d.%09d"] + ["%.9g"] * (block.shape[1] - 2)))
    rng = np.random.default_rng(0)
    n = int(seconds * 1000)
    with force_1k.open("w") as fh:
        fh.write("t,fx,fy,fz,tx,ty,tz\n")
        for i in range(0, n, rows):
            k = np.arange(i, min(n, i + rows))
            block = np.column_stack([k // 1000, k % 1000, rng.normal(size=(k.size, 6)).round(4)])
            np.savetxt(fh, block, fmt=",".join(["%d.%03d"] + ["%.4f"] * 6))


def histories_mb(s: Step) -> float | None:
    runs = s.out.get("runs")
    return runs * BYTES_PER_RUN / 2**20 if isinstance(runs, int) else None


def peak(s: Step) -> float | None:
    values = [v for v in (s.time_mb, s.json_mb) if v is not None]
    return max(values) if values else None


def fmt(x: float | None, spec: str = ".0f") -> str:
    return "-" if x is None else format(x, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="15m,1h,4h",
                    help="comma list of durations such as 15m, 1h, 4h, 90s (default: 15m,1h,4h)")
    ap.add_argument("--work", type=Path, default=None, help="folder for the recordings (default: temporary)")
    ap.add_argument("--keep", action="store_true", help="keep each duration's files")
    ap.add_argument("--pipeline", action=argparse.BooleanOptionalAction, default=True,
                    help="also run lmaps pipeline on each recording (default: yes)")
    ap.add_argument("--csv", action=argparse.BooleanOptionalAction, default=True,
                    help="also ingest the recording as CSV logs and a 1 kHz force CSV (default: yes)")
    args = ap.parse_args()
    labels = [x.strip() for x in args.durations.split(",") if x.strip()]
    for x in labels:
        DURATIONS.setdefault(x, seconds_of(x))
    work = (args.work or Path(tempfile.mkdtemp(prefix="bench-long-"))).resolve()
    work.mkdir(parents=True, exist_ok=True)
    print(f"work folder {work}; cores: {os.cpu_count()}; python {sys.version.split()[0]}")
    given = setup(work)
    results: dict[str, tuple[float, list[Step]]] = {}
    for label in labels:
        real, steps = one_duration(label, DURATIONS[label], work, given, args.pipeline, args.csv)
        if real <= 0:
            print(f"\n{label}: {steps[-1].name} failed ({steps[-1].error}); nothing more measured")
            continue
        results[label] = (real, steps)
        print(f"\n{label}: {steps_for(DURATIONS[label])} Brownian steps, {real:.0f} s recorded")
        print(f"{'step':<16} {'seconds':>8} {'x real':>8} {'RSS MB':>8} {'json MB':>8} {'hist MB':>8}")
        for s in steps:
            print(f"{s.name:<16} {s.seconds:>8.1f} {real / s.seconds:>8.1f} {fmt(s.time_mb):>8} {fmt(s.json_mb):>8} "
                  f"{fmt(histories_mb(s), '.1f'):>8}" + (f"  FAILED ({s.error})" if s.error else ""))
        chain = sum(s.seconds for s in steps if s.name in CHAIN)
        print(f"{'chain':<16} {chain:>8.1f} {real / chain:>8.1f}")
        if not args.keep:
            shutil.rmtree(work / label, ignore_errors=True)
        sys.stdout.flush()
    aims(results)


def aims(results: dict[str, tuple[float, list[Step]]]) -> None:
    print("\naims of issue 21")
    if "4h" in results:
        worst = max(results["4h"][1], key=lambda s: peak(s) or 0.0)
        ok = all((peak(s) or 0.0) < AIM_MB and not s.error for s in results["4h"][1])
        print(f"  peak < 1.5 GB at 4 h, every step: {'met' if ok else 'NOT met'} "
              f"(largest: {worst.name} {fmt(peak(worst))} MB)")
    else:
        print("  peak < 1.5 GB at 4 h: not measured (no 4 h run)")
    if "1h" in results and "4h" in results:
        one = {s.name: s for s in results["1h"][1]}
        rows = []
        for s in results["4h"][1]:
            a, b = peak(one[s.name]), peak(s)
            if a is None or b is None:
                continue
            growth = (b - a) / a
            ha, hb = histories_mb(one[s.name]), histories_mb(s)
            apart = None
            if ha is not None and hb is not None:
                apart = ((b - 3 * hb) - (a - 3 * ha)) / (a - 3 * ha)
            rows.append((s.name, growth, apart))
        ok = all((apart if apart is not None else g) < AIM_GROWTH for _, g, apart in rows)
        print(f"  growth 1 h -> 4 h < 10 %, every step: {'met' if ok else 'NOT met'}")
        for name, g, apart in rows:
            extra = "" if apart is None else f" ({100 * apart:+.1f} % without the histories)"
            print(f"    {name:<16} {100 * g:+.1f} %{extra}")
    else:
        print("  growth 1 h -> 4 h: not measured (needs the 1 h and 4 h runs)")
    for label, (real, steps) in results.items():
        chain = sum(s.seconds for s in steps if s.name in CHAIN)
        if any(s.error for s in steps if s.name in CHAIN):
            print(f"  chain >= 50x real time at {label}: not measured (a step failed)")
            continue
        print(f"  chain >= 50x real time at {label}: {'met' if real / chain >= AIM_SPEED else 'NOT met'} "
              f"({real / chain:.1f}x: {chain:.0f} s for {real:.0f} s)")


if __name__ == "__main__":
    main()
