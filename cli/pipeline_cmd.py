"""`lmaps pipeline DIR -o OUT`: from recordings to scored maps and a report.

The pipeline is a script of lmaps commands: each step runs the same command a user would
type (its command line is listed in the report and recorded in its artefact's provenance),
so any step can be re-run alone on the HDF5 files left in OUT.
"""

from __future__ import annotations

import io
import json
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer

from lmaps.cli._common import emit_json, progress

AUDIO_NAMES = ("audio.flac", "audio.wav", "audio.FLAC", "audio.WAV")


@dataclass
class Recording:
    name: str
    folder: Path
    role: str  # milling | pivot | compliance
    recording: Path
    audio: Path | None
    truth: Path | None
    train: bool = True
    main: bool = False
    session: Path = field(default=Path())


def _truth_kind(path: Path) -> str | None:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            kind = f.attrs.get("kind")
    except OSError:
        return None
    return kind.decode() if isinstance(kind, bytes) else (str(kind) if kind is not None else None)


def discover(root: Path) -> tuple[list[Recording], dict[str, Any]]:
    """Recordings below ``root``: one per folder holding a recording (MCAP, bag or rosbag2
    folder), described by ``root/manifest.toml`` where present, else by each truth.h5's
    kind or the folder name."""
    import tomllib

    from lmaps.errors import InputError

    if not root.is_dir():
        raise InputError(f"{root}: not a folder of recordings")
    manifest: dict[str, Any] = {}
    if (root / "manifest.toml").is_file():
        try:
            manifest = tomllib.loads((root / "manifest.toml").read_text())
        except tomllib.TOMLDecodeError as err:
            raise InputError(f"{root / 'manifest.toml'}: {err}") from err
    entries = {e["name"]: e for e in manifest.get("session", [])}
    found = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        recs = sorted([*folder.glob("*.mcap"), *folder.glob("*.bag")])
        if (folder / "metadata.yaml").exists():
            recs = [folder]
        if not recs:
            continue
        truth = folder / "truth.h5" if (folder / "truth.h5").exists() else None
        entry = entries.get(folder.name, {})
        role = (
            entry.get("role")
            or (truth and _truth_kind(truth))
            or next((r for r in ("pivot", "compliance") if r in folder.name), "milling")
        )
        if role not in ("milling", "pivot", "compliance"):
            raise InputError(f"{folder}: unknown role {role!r}; use milling, pivot or compliance")
        audio = next((folder / a for a in AUDIO_NAMES if (folder / a).exists()), None)
        found.append(
            Recording(
                folder.name,
                folder,
                role,
                recs[0],
                audio,
                truth,
                bool(entry.get("train", True)),
                bool(entry.get("main", False)),
            )
        )
    if not any(r.role == "milling" for r in found):
        raise InputError(f"{root}: no milling recording found (folders with an .mcap, .bag or rosbag2 folder)")
    milling = [r for r in found if r.role == "milling"]
    if not any(r.main for r in milling):
        (next((r for r in milling if "raster" in r.name), milling[0])).main = True
    return found, manifest.get("pipeline", {})


class Steps:
    """Runs lmaps commands in this process and keeps their command lines."""

    def __init__(self, advance: Any) -> None:
        self.lines: list[str] = []
        self.seconds: dict[str, float] = {}
        self.advance = advance

    def run(self, *args: str | Path) -> Any:
        from lmaps.cli.main import app
        from lmaps.formats._atomic import unprotect_all

        argv = [str(a) for a in args]
        line = "lmaps " + " ".join(argv)
        self.lines.append(line)
        buf, err = io.StringIO(), io.StringIO()
        saved = sys.argv
        sys.argv = ["lmaps", *argv]  # the step's provenance records its own command line
        unprotect_all()  # each step protects its own inputs
        t0 = time.perf_counter()
        try:
            with redirect_stdout(buf), redirect_stderr(err):
                code = app(argv, standalone_mode=False)
        finally:
            sys.argv = saved
        self.seconds[line] = time.perf_counter() - t0
        self.advance(1)
        if code not in (None, 0):
            why = next((x for x in err.getvalue().splitlines() if x.startswith("error: ")), "error: step failed")
            typer.echo(f"{why} (pipeline step: {line})", err=True)
            raise typer.Exit(int(code))
        out = buf.getvalue()
        return json.loads(out) if "--json" in argv else out


def pipeline(
    folder: Annotated[Path, typer.Argument(help="A folder of recordings (one sub-folder each), e.g. sample_data/.")],
    out: Annotated[Path, typer.Option("-o", "--output", help="Output folder: report, maps, every artefact.")],
    blueprint: Annotated[
        str | None,
        typer.Option(help="Blueprint tip offset X,Y,Z (mm); default: manifest or the pivot truth's blueprint."),
    ] = None,
    opt: Annotated[str, typer.Option("--opt", help="Optimisations of the maps.")] = "1+2",
    voxel: Annotated[float, typer.Option(help="Voxel size (mm) where no truth grid is given.")] = 0.5,
    force_model: Annotated[Path | None, typer.Option(help="Use this force model instead of training.")] = None,
    audio_model: Annotated[Path | None, typer.Option(help="Use this audio model instead of training.")] = None,
    json: Annotated[bool, typer.Option("--json", help="Print summary.json.")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Ingest, calibrate, estimate compliance, train/apply/fuse classifiers, build, score, report."""
    from lmaps.cli._common import parse_vector
    from lmaps.errors import InputError
    from lmaps.formats.pipeline_report import write_pipeline_report
    from lmaps.mapping.voxel_map import MapSettings

    t_start = time.perf_counter()
    MapSettings.from_level(opt)  # refuse bad options before any work
    if blueprint is not None:
        parse_vector(blueprint, 3, "--blueprint")
    for given in (force_model, audio_model):
        if given is not None and not given.is_file():
            raise InputError(f"{given}: no such model file")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    recs, settings = discover(folder)
    out.mkdir(parents=True, exist_ok=True)
    milling = [r for r in recs if r.role == "milling"]
    pivot = next((r for r in recs if r.role == "pivot"), None)
    comp = next((r for r in recs if r.role == "compliance"), None)
    n_steps = len(recs) + 2 + len(milling) * 20
    results: dict[str, Any] = {"sessions": {}, "calibration": None, "compliance": None}
    with progress("pipeline", n_steps, not quiet) as advance:
        steps = Steps(advance)
        for r in recs:
            (out / r.name).mkdir(exist_ok=True)
            r.session = out / r.name / "session.h5"
            args: list[str | Path] = ["ingest", r.recording]
            if r.audio is not None:
                args += [r.audio, "--audio", r.audio.name]
            steps.run(*args, "-o", r.session, "--quiet")
        bp = (
            blueprint
            or ",".join(str(x) for x in settings.get("blueprint", []))
            or _truth_blueprint(pivot or milling[0])
        )
        tool: Path | None = None
        if pivot is not None:
            tool = out / "tool.h5"
            results["calibration"] = steps.run(
                "calibrate",
                "pivot",
                pivot.session,
                "--blueprint",
                bp,
                "-o",
                tool,
                "--plot",
                out / "fig-pivot.png",
                "--json",
            )
        compliance: Path | None = None
        if comp is not None:
            compliance = out / "compliance.h5"
            tool_args: list[str | Path] = ["--tool", tool] if tool else []
            results["compliance"] = steps.run(
                "compliance",
                "estimate",
                comp.session,
                *tool_args,
                "-o",
                compliance,
                "--plot",
                out / "fig-compliance.png",
                "--json",
            )
        if tool is None and not bp:
            raise InputError("no pivot session and no blueprint: give --blueprint X,Y,Z")
        if tool is None:
            typer.echo(f"warning: no pivot session in {folder}: tips use the blueprint offset {bp} mm", err=True)
        if compliance is None:
            typer.echo(f"warning: no compliance session in {folder}: no deflection correction", err=True)
        for m in milling:
            results["sessions"][m.name] = _milling(
                steps, m, milling, out, tool, compliance, bp, opt, voxel, force_model, audio_model
            )
    main = next(m for m in milling if m.main)
    (out / "map.h5").write_bytes((out / main.name / "map.h5").read_bytes())
    results["main"] = main.name
    results["steps"] = steps.lines
    results["seconds"] = time.perf_counter() - t_start
    summary = write_pipeline_report(out, folder, recs, results, bp)
    if json:
        emit_json(summary)
    else:
        typer.echo(str(out / "report.html"))
        for name, s in summary["sessions"].items():
            typer.echo(
                f"{name}: PTM {s['ptm']['correct']}/{s['ptm']['incorrect']}, TFM {s['tfm']['correct']}/"
                f"{s['tfm']['incorrect']}"
                + (f", tip error mean {s['tip_error_mm']['mean']:.2f} mm" if "tip_error_mm" in s else "")
            )
        if not quiet:
            typer.echo(f"pipeline took {results['seconds']:.1f} s", err=True)


def _truth_blueprint(r: Recording) -> str:
    if r.truth is None:
        return ""
    from lmaps.formats.truth_file import read_truth

    return ",".join(f"{x:g}" for x in read_truth(r.truth).blueprint_offset_mm)


def _milling(
    steps: Steps,
    m: Recording,
    milling: list[Recording],
    out: Path,
    tool: Path | None,
    compliance: Path | None,
    bp: str,
    opt: str,
    voxel: float,
    force_model: Path | None,
    audio_model: Path | None,
) -> dict[str, Any]:
    d = out / m.name
    res: dict[str, Any] = {}
    train = [r for r in milling if r.train and r is not m] or [m]
    res["trained_on"] = [r.name for r in train]
    models = {}
    for sensor, given in (("force", force_model), ("audio", audio_model)):
        if given is not None:
            models[sensor] = given
            continue
        models[sensor] = d / f"{sensor}-model.h5"
        labels: list[str | Path] = []
        for r in train:
            if r.truth is not None:
                labels += ["--labels", r.truth]
        if labels and len(labels) // 2 != len(train):
            labels = []  # mixed: fall back to the label topics
        steps.run("classify", sensor, "train", *[r.session for r in train], *labels, "-o", models[sensor], "--json")
    for sensor in ("force", "audio"):
        steps.run("classify", sensor, "apply", models[sensor], m.session, "-o", d / f"{sensor}.h5", "--json")
        if m.truth is not None:
            res[f"eval_{sensor}"] = steps.run(
                "classify", sensor, "eval", models[sensor], m.session, "--labels", m.truth, "--json"
            )
    steps.run("classify", "fuse", d / "force.h5", d / "audio.h5", "-o", d / "classes.h5", "--json")
    if m.truth is not None:
        res["eval_fused"] = steps.run(
            "classify", "score", d / "classes.h5", "--labels", m.truth, "--channel", "contact", "--json"
        )
    grid: list[str | Path] = ["--grid-from", m.truth] if m.truth is not None else ["--voxel", str(voxel)]
    tool_args: list[str | Path] = ["--tool", tool] if tool is not None else ["--tip-offset", bp]
    comp_args: list[str | Path] = ["--compliance", compliance] if compliance is not None else []
    base = ["build", m.session, "--classes", d / "classes.h5", "--opt", opt, *grid, "--quiet", "--json"]
    res["build"] = steps.run(*base, *tool_args, *comp_args, "-o", d / "map.h5")
    if m.truth is None:
        return res
    res["score"] = steps.run("score", d / "map.h5", "--truth", m.truth, "--json")
    # Ablation (the paper's Section V): the blueprint instead of the calibration, and no
    # deflection correction.
    # What each sensor adds: maps from the force and the audio timeline alone.
    res["per_sensor"] = {}
    for sensor in ("force", "audio"):
        path = d / f"map-{sensor}-only.h5"
        steps.run(
            "build",
            m.session,
            "--classes",
            d / f"{sensor}.h5",
            "--opt",
            opt,
            *grid,
            "--quiet",
            "--json",
            *tool_args,
            *comp_args,
            "-o",
            path,
        )
        res["per_sensor"][sensor] = steps.run("score", path, "--truth", m.truth, "--json")
    res["per_sensor"]["fused"] = res["score"]
    res["ablation"] = {}
    variants = {"blueprint tip offset": ["--tip-offset", bp, *comp_args], "no deflection correction": tool_args}
    for name, extra in variants.items():
        path = d / ("map-blueprint.h5" if name.startswith("blueprint") else "map-no-deflection.h5")
        steps.run(*base, *extra, "-o", path)
        res["ablation"][name] = {"map": path, "score": steps.run("score", path, "--truth", m.truth, "--json")}
    return res
