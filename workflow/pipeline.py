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
import math
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from lmaps.errors import InputError, LmapsError
from lmaps.workflow._step import NO_REPORT, Advance, Reporter, StepOptions, arg, relabel
from lmaps.workflow.batch import BatchSettings, Outcome, execute, graph
from lmaps.workflow.batch_cache import CACHE_FOLDER, StepCache
from lmaps.workflow.batch_executors import executor
from lmaps.workflow.batch_summary import distribution, write_summary_csv
from lmaps.workflow.manifest import Manifest, RecordingSpec, discover
from lmaps.workflow.manifest_navigation import NavigationSpec
from lmaps.workflow.pipeline_milling import NAVIGATION_GRID_MARGIN_MM, Run
from lmaps.workflow.pipeline_result import (
    MillingRun,
    PipelineResult,
    RecordingRun,
    RemovalRun,
    RemovalSkipped,
    SensorRun,
    Variant,
)

if TYPE_CHECKING:
    from lmaps.formats.report_doc import ReportSection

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
    smooth: str | None = arg(None)  # the classifiers' temporal smoothing (none, forward, forward-backward)
    voxel: float | None = arg(None)
    force_model: Path | None = arg(None)
    audio_model: Path | None = arg(None)
    removal_law: Path | None = arg(None)  # a removal law to apply instead of fitting one (issue 17)
    plan: str | None = arg(None)  # a navigation plan: replay power control on each milling recording
    # 1 (default): serial, in this process; None: the number of cores. Serial is the default
    # because with a few recordings the processes' start-up outweighs the gain (sample_data,
    # 2 cores: 13.5 s serial, 18.0 s with --jobs 2).
    jobs: int | None = arg(1)
    scheduler: str | None = arg(None)  # a Dask distributed scheduler's address
    fail_fast: bool = arg(False)
    force: bool = arg(False)  # re-run steps found complete


@contextmanager
def _output_folder(out: Path) -> Iterator[None]:
    """Create ``out``; if the run fails, remove it again when this run created it. An
    interrupted run (Ctrl-C, SIGTERM) keeps its complete artefacts, so a re-run resumes."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        yield
    except Exception:
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise


def run_pipeline(options: PipelineOptions, reporter: Reporter = NO_REPORT) -> PipelineResult:
    """Run the main job on ``options.folder``; write maps, summary.json and the report to
    ``options.output``. Bad input (a manifest error, a missing file) fails before anything is
    written. The steps run as the task graph of :mod:`lmaps.workflow.batch` on ``jobs`` local
    processes or a Dask scheduler; a recording whose step fails is listed in ``failed`` (and
    summary.json) while the others go on. With ``fail_fast`` the first failure raises,
    naming its recording and manifest key, and a folder this run created is removed."""
    from lmaps.mapping.voxel_map import MapSettings
    from lmaps.workflow.report import write_report

    t_start = time.perf_counter()
    manifest = discover(options.folder, options.manifest)
    opt = options.opt or manifest.opt or "1+2"
    MapSettings.from_level(opt)
    smooth = options.smooth or manifest.smooth or "none"
    from lmaps.sensing.hmm import SMOOTHING

    if smooth not in SMOOTHING:
        raise InputError(f"--smooth must be one of {', '.join(SMOOTHING)}, got {smooth!r}")
    voxel = options.voxel if options.voxel is not None else (manifest.voxel or 0.5)
    if not (math.isfinite(voxel) and voxel > 0):  # 0 must not silently become the default
        raise InputError(f"--voxel must be a positive number of mm, got {voxel}")
    force_model = options.force_model or manifest.force_model
    audio_model = options.audio_model or manifest.audio_model
    removal_law = options.removal_law or manifest.removal_law
    for given, key in ((force_model, "force model"), (audio_model, "audio model"), (removal_law, "removal law")):
        if given is not None and not given.is_file():
            raise InputError(f"{given}: no such {key} file")
    if removal_law is not None:  # damaged or foreign: refused before anything is written
        from lmaps.formats.removal_file import read_removal_law

        read_removal_law(removal_law)
    blueprint = options.blueprint or manifest.blueprint or _truth_blueprint(manifest)
    pivot = next(iter(manifest.by_role("pivot")), None)
    if pivot is None and blueprint is None:
        raise InputError(
            f"{manifest.where('pipeline.blueprint')}: no pivot recording and no blueprint tip offset; "
            "give [pipeline] blueprint = [x, y, z] (mm) or --blueprint X,Y,Z"
        )
    navigation = _navigation(options, manifest, voxel)
    milling = manifest.by_role("milling")
    jobs = options.jobs if options.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise InputError(f"--jobs {jobs}: give at least 1")
    tasks = graph(manifest)
    with _output_folder(options.output), reporter.task("pipeline", len(tasks)) as advance:
        out = options.output
        settings = BatchSettings(manifest, out, blueprint, opt, voxel, force_model, audio_model,
                                 removal_law,
                                 StepCache(out / CACHE_FOLDER, uuid.uuid4().hex, options.force), navigation,
                                 smooth)
        with executor(jobs, options.scheduler, options.folder, out) as (submit, wait_any):
            done = execute(tasks, settings, submit, wait_any, options.fail_fast, _counting(advance))
        lines: list[str] = []
        warnings: list[str] = []

        def gather(kind: str) -> list[Outcome]:
            got = [done[t.key] for t in tasks if t.kind == kind]
            for o in got:
                if kind != "train":  # the milling task lists (and finds complete) its training steps again
                    lines.extend(o.lines)
                    warnings.extend(o.warnings)
            return got

        recordings = tuple(o.value for o in gather("ingest") if o.error is None)
        tool = calibration = compliance_result = None
        calibrated = gather("calibrate")
        if pivot is None:
            warnings.append(f"no pivot recording in {manifest.path or manifest.root}: tips use the blueprint "
                            f"offset {_vec(blueprint)} mm")
        elif calibrated[0].error is None:
            tool, calibration = calibrated[0].value
        comp_done = gather("compliance")
        if not comp_done:
            warnings.append(f"no compliance recording in {manifest.path or manifest.root}: no deflection correction")
        elif comp_done[0].error is None:
            compliance_result = comp_done[0].value[1]
        gather("labels")
        gather("train")
        milled = gather("milling")
        sessions = tuple(o.value for o in milled if o.error is None)
        removals = {o.key.removeprefix("removal:"): o for o in gather("removal")}
        for name, o in removals.items():
            if o.error is not None and any(s.name == name for s in sessions):
                warnings.append(f"{name}: no removal view: {o.error}")
        sessions = tuple(dataclasses.replace(s, removal=_removal(removals.get(s.name))) for s in sessions)
        if not sessions:  # nothing to report: the run failed, as a single step does (folder removed)
            first = next(o for o in milled if o.error is not None)
            raise first.exception if isinstance(first.exception, LmapsError) else LmapsError(str(first.error))
        failed = tuple((m.name, o.error) for m, o in zip(milling, milled, strict=True) if o.error is not None)
        sections: dict[str, ReportSection] = {}
        for m, mo, ro in zip(milling, milled, gather("report"), strict=True):
            if ro.error is None:
                sections[m.name] = ro.value
            elif mo.error is None:  # the map is fine, its figures are not: say so, do not fail it
                warnings.append(f"{m.name}: its report section could not be drawn: {ro.error}")
                sections[m.name] = _undrawn(m.name, ro.error)
        for t in tasks:
            o = done[t.key]
            own = t.kind in ("ingest", "calibrate", "compliance") and t.recording is not None
            if o.error is not None and own and all(t.recording != name for name, _ in failed):
                failed += ((str(t.recording), o.error),)
        main = manifest.main.name
        if (out / main / "map.h5").is_file() and any(s.name == main for s in sessions):
            _copy_atomic(out / main / "map.h5", out / "map.h5")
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
            steps=tuple(lines),
            warnings=tuple(warnings),
            seconds=time.perf_counter() - t_start,
            opt=opt,
            smooth=smooth,
            tasks=tuple(t.describe() for t in tasks),
            failed=failed,
            skipped_steps=sum(o.skipped for o in done.values()),
            task_seconds=tuple((k, o.seconds) for k, o in done.items()),
        )
        result = dataclasses.replace(result, distribution=distribution(result, len(milling)))
        write_report(result, sections)
        write_summary_csv(result)
    return result


def _removal(o: Outcome | None) -> RemovalRun | RemovalSkipped | None:
    if o is None:
        return None
    if o.error is not None:
        return RemovalSkipped(f"failed: {o.error}")
    value: RemovalRun | RemovalSkipped = o.value
    return value


def _navigation(options: PipelineOptions, manifest: Manifest, voxel: float) -> NavigationSpec | None:
    """The navigation replay's settings (``--plan`` over the manifest's plan), its plan read
    once here so that a bad plan fails the run before anything is written."""
    from lmaps.formats.plan_file import read_plan
    from lmaps.workflow.manifest_navigation import NavigationSpec, resolve_plan

    spec = manifest.navigation
    if options.plan is not None:
        given = resolve_plan(options.plan, Path.cwd(), "--plan")
        spec = NavigationSpec(given) if spec is None else dataclasses.replace(spec, plan=given)
    if spec is not None:
        from lmaps.navigation import ControlSettings, Tool
        from lmaps.navigation.control import check_margins
        from lmaps.workflow.navigate import ReplayOptions

        plan, _ = read_plan(spec.plan, voxel_mm=voxel, margin_mm=NAVIGATION_GRID_MARGIN_MM, working=spec.working,
                            risk=spec.risk, in_base_frame=spec.plan_in_base_frame)
        try:  # the margins against the working volume, as the replay will check them
            check_margins(plan, Tool(ReplayOptions.tool_diameter),
                          ControlSettings(spec.safety, spec.warning, spec.latency_ms / 1e3))
        except InputError as err:
            raise InputError(f"navigation plan {spec.plan}: {err}") from None
    return spec


def _counting(advance: Advance) -> Callable[[Outcome], None]:
    """The bar's step per task ended; its description counts what failed so far
    ("pipeline (1 failed)"): recordings (a recording's ingest, training and milling tasks
    count once) and the shared tasks (calibrate, compliance)."""
    failed: set[str] = set()

    def on_done(o: Outcome) -> None:
        # figures or the removal view failing fail no recording
        if o.error is not None and not o.key.startswith(("report:", "removal:")):
            failed.add(o.key.split(":", 1)[-1])
            relabel(advance, f"pipeline ({len(failed)} failed)")
        advance(1)

    return on_done


def _undrawn(name: str, error: str) -> ReportSection:
    from lmaps.formats.report_doc import ReportDoc

    doc = ReportDoc("")
    doc.heading(f"Milling recording {name}")
    doc.text(f"This section could not be drawn: {error} (the map and its scores are in summary.json).")
    return doc.section()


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
            b = read_truth(r.truth, arrays=()).blueprint_offset_mm
            return (float(b[0]), float(b[1]), float(b[2]))
    return None


def _truth_tip(pivot: RecordingSpec | None) -> tuple[float, float, float] | None:
    if pivot is None or pivot.truth is None:
        return None
    from lmaps.formats.truth_file import read_truth

    t = read_truth(pivot.truth, arrays=()).tip_offset_mm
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


def _compliance(run: Run, rec: RecordingRun, spec: RecordingSpec, tool: Path | None, out: Path
                ) -> tuple[Path | None, Any]:
    from lmaps.formats.tracker_recording import tracked_source
    from lmaps.workflow.compliance import ComplianceOptions, estimate_compliance

    pivot = next(iter(run.manifest.by_role("pivot")), None)
    tracked = None if pivot is None else tracked_source(out / pivot.name / "session.h5")
    if tracked is not None:  # the compliance model corrects a robot's commanded poses
        run.warn(f"{spec.name}: not used: the tool is tracked ({tracked}), and a tracked tool has no compliance "
                 "model (no deflection correction)")
        return None, None

    path = out / "compliance.h5"
    options = ComplianceOptions(session=rec.session, tool=tool, output=path, plot=out / "fig-compliance.png")
    return path, run.step(estimate_compliance, options, run.manifest.where(spec.key))
