"""The main job: from a folder of recordings to maps, scores where there is a truth, and a report.

``run_pipeline(PipelineOptions(folder, output))`` calls the steps in order, each with an
options record whose command line it lists (so any step re-runs alone on the files in the
output folder): ingest every recording, calibrate the tool on the pivot recording,
estimate the compliance, train the classifiers on the labelled recordings (leaving out the
one they are applied to) or load given ones, apply and fuse them, build each milling map,
and, where a recording has a ground truth, score it. Real recordings have no truth: their
maps are built and reported, and the report says what could not be evaluated.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, arg
from lmaps.workflow.manifest import Manifest, RecordingSpec, discover
from lmaps.workflow.pipeline_milling import Context, Run, milling_run
from lmaps.workflow.pipeline_result import MillingRun, PipelineResult, RecordingRun, SensorRun, Variant

__all__ = [
    "MillingRun",
    "PipelineOptions",
    "PipelineResult",
    "RecordingRun",
    "SensorRun",
    "Variant",
    "run_pipeline",
]


@dataclass(frozen=True)
class PipelineOptions(StepOptions):
    """Options of :func:`run_pipeline` (``lmaps pipeline``); None takes the manifest's value."""

    command: ClassVar[tuple[str, ...]] = ("pipeline",)

    folder: Path = arg(positional=True)
    output: Path = arg(flag="-o")
    manifest: Path | None = arg(None)
    blueprint: tuple[float, float, float] | None = arg(None)
    opt: str | None = arg(None)
    voxel: float | None = arg(None)
    force_model: Path | None = arg(None)
    audio_model: Path | None = arg(None)


@contextmanager
def _output_folder(out: Path) -> Iterator[None]:
    """Create ``out``; if the run fails, remove it again when this run created it."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        yield
    except BaseException:
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise


def run_pipeline(options: PipelineOptions, reporter: Reporter = NO_REPORT) -> PipelineResult:
    """Run the main job on ``options.folder``; write maps, summary.json and the report to
    ``options.output``. Bad input (a manifest error, a missing file) fails before anything is
    written; a failing step names its recording and manifest key and leaves no new folder."""
    from lmaps.mapping.voxel_map import MapSettings
    from lmaps.workflow.report import write_report

    t_start = time.perf_counter()
    manifest = discover(options.folder, options.manifest)
    opt = options.opt or manifest.opt or "1+2"
    MapSettings.from_level(opt)
    voxel = options.voxel or manifest.voxel or 0.5
    force_model = options.force_model or manifest.force_model
    audio_model = options.audio_model or manifest.audio_model
    for given, key in ((force_model, "force"), (audio_model, "audio")):
        if given is not None and not given.is_file():
            raise InputError(f"{given}: no such {key} model file")
    blueprint = options.blueprint or manifest.blueprint or _truth_blueprint(manifest)
    pivot = next(iter(manifest.by_role("pivot")), None)
    if pivot is None and blueprint is None:
        raise InputError(
            f"{manifest.where('pipeline.blueprint')}: no pivot recording and no blueprint tip offset; "
            "give [pipeline] blueprint = [x, y, z] (mm) or --blueprint X,Y,Z"
        )
    milling = manifest.by_role("milling")
    n_steps = len(manifest.recordings) + 2 + 20 * len(milling)
    with _output_folder(options.output), reporter.task("pipeline", n_steps) as advance:
        run = Run(manifest, reporter, advance)
        recordings = tuple(_ingest(run, r, options.output) for r in manifest.recordings)
        by_name = {r.name: r for r in recordings}
        _check_class_map(manifest, recordings)
        tool = calibration = compliance_result = None
        compliance_file: Path | None = None
        if pivot is not None:
            tool, calibration = _calibrate(run, by_name[pivot.name], pivot, blueprint, options.output)
        else:
            run.warn(f"no pivot recording in {manifest.path or manifest.root}: tips use the blueprint offset "
                     f"{_vec(blueprint)} mm")
        comp = next(iter(manifest.by_role("compliance")), None)
        if comp is not None:
            compliance_file, compliance_result = _compliance(run, by_name[comp.name], comp, tool, options.output)
        else:
            run.warn(f"no compliance recording in {manifest.path or manifest.root}: no deflection correction")
        ctx = Context(
            run, options.output, recordings, tool, compliance_file, blueprint, opt, voxel, force_model, audio_model
        )
        sessions = tuple(milling_run(ctx, by_name[m.name], m) for m in milling)
        main = manifest.main.name
        _copy_atomic(options.output / main / "map.h5", options.output / "map.h5")
        result = PipelineResult(
            folder=options.folder,
            output=options.output,
            manifest=manifest.path,
            recordings=recordings,
            main=main,
            blueprint=blueprint,
            tool=tool,
            calibration=calibration,
            calibration_truth=_truth_tip(pivot),
            compliance=compliance_result,
            sessions=sessions,
            steps=tuple(run.lines),
            warnings=tuple(run.warnings),
            seconds=time.perf_counter() - t_start,
            opt=opt,
        )
        write_report(result)
    return result


def _vec(v: tuple[float, ...] | None) -> str:
    return "none" if v is None else ",".join(f"{x:g}" for x in v)


def _copy_atomic(src: Path, dst: Path) -> None:
    from lmaps.formats._atomic import atomic_path

    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def _truth_blueprint(m: Manifest) -> tuple[float, float, float] | None:
    """A synthetic truth's blueprint (the sample data carry the drawing's offset there)."""
    from lmaps.formats.truth_file import read_truth

    for r in (*m.by_role("pivot"), *m.by_role("milling")):
        if r.truth is not None:
            b = read_truth(r.truth).blueprint_offset_mm
            return (float(b[0]), float(b[1]), float(b[2]))
    return None


def _truth_tip(pivot: RecordingSpec | None) -> tuple[float, float, float] | None:
    if pivot is None or pivot.truth is None:
        return None
    from lmaps.formats.truth_file import read_truth

    t = read_truth(pivot.truth).tip_offset_mm
    return (float(t[0]), float(t[1]), float(t[2]))


def _ingest(run: Run, r: RecordingSpec, out: Path) -> RecordingRun:
    from lmaps.workflow.ingest import IngestOptions, ingest

    (out / r.name).mkdir(exist_ok=True)
    session = out / r.name / "session.h5"
    where = run.manifest.where(r.key)
    fields = {f.name for f in dataclasses.fields(IngestOptions)}
    extra = dict(r.ingest)
    if r.label_topic is not None:
        extra["labels"] = r.label_topic
    try:
        options = IngestOptions(inputs=r.inputs, output=session, **{k: v for k, v in extra.items() if k in fields})
    except (TypeError, ValueError) as err:
        raise InputError(f"{where}: ingest options: {err}") from err
    result = run.step(ingest, options, where)
    for w in getattr(result, "warnings", ()):
        run.warn(f"{r.name}: {w}")
    return RecordingRun(
        name=r.name,
        role=r.role,
        role_from=r.origin,
        inputs=r.inputs,
        session=session,
        labels=_label_source(r, session),
        truth=r.truth,
    )


def _label_source(r: RecordingSpec, session: Path) -> str | None:
    """Where training labels come from: the truth, an intervals file, or the label topic."""
    if r.truth is not None:
        return str(r.truth)
    if r.labels is not None:
        return str(r.labels)
    from lmaps.formats.session import read_session

    return "label topic" if read_session(session, streams=("labels",)).labels is not None else None


def _recorded_names(r: RecordingRun) -> set[str]:
    """The label names a recording's training labels use."""
    from lmaps.formats.labels_file import read_intervals, truth_channels
    from lmaps.formats.session import read_session

    if r.truth is not None:
        return {n for ch in truth_channels(r.truth) for n in read_intervals(r.truth, ch).names}
    if r.labels == "label topic":
        labels = read_session(r.session, streams=("labels",)).labels
        return set() if labels is None else set(labels.names)
    return set() if r.labels is None else set(read_intervals(Path(r.labels)).names)


def _check_class_map(manifest: Manifest, recordings: tuple[RecordingRun, ...]) -> None:
    """Every name on the left of [classes] is a label some recording uses."""
    if not manifest.class_map:
        return
    recorded = set().union(*(_recorded_names(r) for r in recordings))
    for name, _ in manifest.class_map:
        if name not in recorded:
            raise InputError(
                f"{manifest.where('classes.' + name)}: no recording has the label {name!r}; "
                f"their labels are {sorted(recorded) or 'none'}"
            )


def _calibrate(
    run: Run, rec: RecordingRun, spec: RecordingSpec, blueprint: tuple[float, float, float] | None, out: Path
) -> tuple[Path, Any]:
    from lmaps.workflow.calibrate import PivotOptions, calibrate_pivot

    tool = out / "tool.h5"
    options = PivotOptions(session=rec.session, blueprint=blueprint, output=tool, plot=out / "fig-pivot.png")
    return tool, run.step(calibrate_pivot, options, run.manifest.where(spec.key))


def _compliance(run: Run, rec: RecordingRun, spec: RecordingSpec, tool: Path | None, out: Path) -> tuple[Path, Any]:
    from lmaps.workflow.compliance import ComplianceOptions, estimate_compliance

    path = out / "compliance.h5"
    options = ComplianceOptions(session=rec.session, tool=tool, output=path, plot=out / "fig-compliance.png")
    return path, run.step(estimate_compliance, options, run.manifest.where(spec.key))
