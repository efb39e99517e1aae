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
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from lmaps.errors import InputError, LmapsError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal
from lmaps.workflow.build import BuildOptions, BuildResult, build
from lmaps.workflow.manifest import Manifest, RecordingSpec, discover
from lmaps.workflow.truth_eval import Counts, TimelineOnMap, TipError

__all__ = ["MillingRun", "PipelineOptions", "PipelineResult", "RecordingRun", "Variant", "run_pipeline"]

R = TypeVar("R")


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


@dataclass(frozen=True)
class RecordingRun:
    """One recording as the pipeline used it."""

    name: str
    role: str
    role_from: str  # manifest | truth file | folder name | default
    inputs: tuple[Path, ...]
    session: Path
    labels: str | None  # where its training labels come from, or None
    truth: Path | None


@dataclass(frozen=True)
class SensorRun:
    """One classifier on one milling recording."""

    sensor: str
    model: Path
    trained_on: tuple[str, ...] | None  # None: a given model
    timeline: Path
    evaluation: Any = None  # the classify eval step's result, where there is a truth


@dataclass(frozen=True)
class Variant:
    """A map built another way (one sensor alone, an ablation), scored against the truth."""

    name: str
    map: Path
    ptm: Counts
    tfm: Counts
    tip_error: TipError | None = None
    timeline: TimelineOnMap | None = None


@dataclass(frozen=True)
class MillingRun:
    """One milling recording's map, and what was evaluated of it."""

    name: str
    map: Path
    classes: Path
    trained_on: tuple[str, ...]
    sensors: tuple[SensorRun, ...]
    build: BuildResult
    truth: Path | None = None
    fused_evaluation: Any = None
    score: Any = None  # the score step's result
    tip_error: TipError | None = None
    reference: tuple[Counts, Counts] | None = None
    per_sensor: tuple[Variant, ...] = ()
    ablation: tuple[Variant, ...] = ()
    not_evaluated: tuple[str, ...] = ()

    @property
    def held_out(self) -> bool:
        return self.name not in self.trained_on

    @property
    def ptm(self) -> Counts | None:
        return None if self.score is None else Counts(self.score.pair()[0].correct, self.score.pair()[0].incorrect)

    @property
    def tfm(self) -> Counts | None:
        return None if self.score is None else Counts(self.score.pair()[1].correct, self.score.pair()[1].incorrect)


@dataclass(frozen=True)
class PipelineResult(StepResult):
    """Everything the pipeline did; ``summary()`` is summary.json, the report renders it."""

    folder: Path
    output: Path
    manifest: Path | None
    recordings: tuple[RecordingRun, ...]
    main: str
    blueprint: tuple[float, float, float] | None
    tool: Path | None
    calibration: Any  # the calibrate-pivot step's result, or None
    calibration_truth: tuple[float, float, float] | None  # the synthetic truth's tip offset
    compliance: Any  # the compliance step's result, or None
    sessions: tuple[MillingRun, ...]
    steps: tuple[str, ...]
    warnings: tuple[str, ...]
    seconds: float
    opt: str = internal("1+2")

    def session(self, name: str) -> MillingRun:
        return next(s for s in self.sessions if s.name == name)

    def to_json(self) -> dict[str, Any]:
        return self.summary()

    def summary(self) -> dict[str, Any]:
        """summary.json: per milling session its map and, where scored, the scores."""
        import numpy as np

        from lmaps.workflow._step import jsonable

        out: dict[str, Any] = {
            "input": str(self.folder),
            "manifest": None if self.manifest is None else str(self.manifest),
            "main": self.main,
            "recordings": {r.name: {"role": r.role, "role_from": r.role_from} for r in self.recordings},
            "sessions": {},
            "warnings": list(self.warnings),
            "seconds": round(self.seconds, 2),
        }
        if self.calibration is not None:
            out["tip_offset_mm"] = jsonable(self.calibration.tip_offset_mm)
            if self.calibration_truth is not None:
                err = np.asarray(self.calibration.tip_offset_mm) - np.asarray(self.calibration_truth)
                out["calibration_error_mm"] = float(np.linalg.norm(err))
        else:
            out["tip_offset_mm"] = None if self.blueprint is None else list(self.blueprint)
            out["tip_offset_from"] = "blueprint"
        if self.compliance is not None:
            out["compliance_mm_per_n"] = jsonable(self.compliance.compliance_mm_per_n)
        for s in self.sessions:
            d: dict[str, Any] = {
                "map": str(s.map),
                "trained_on": list(s.trained_on),
                "voxels_known": s.build.voxels_known,
                "scored_against": None if s.truth is None else str(s.truth),
                "not_evaluated": list(s.not_evaluated),
            }
            for sr in s.sensors:
                if sr.evaluation is not None:
                    d[f"{sr.sensor}_accuracy"] = sr.evaluation.accuracy
            if s.per_sensor:
                d["per_sensor"] = {
                    v.name: {
                        "accuracy": None if v.timeline is None else v.timeline.accuracy,
                        "recall": None if v.timeline is None else v.timeline.recall,
                        "ptm": dataclasses.asdict(v.ptm),
                        "tfm": dataclasses.asdict(v.tfm),
                    }
                    for v in s.per_sensor
                }
            if s.fused_evaluation is not None:
                d["fused_accuracy"] = s.fused_evaluation.accuracy
            if s.ptm is not None and s.tfm is not None:
                d["ptm"] = dataclasses.asdict(s.ptm)
                d["tfm"] = dataclasses.asdict(s.tfm)
            if s.tip_error is not None:
                d["tip_error_mm"] = s.tip_error.to_json()
            if s.reference is not None:
                d["reference"] = {"ptm": dataclasses.asdict(s.reference[0]), "tfm": dataclasses.asdict(s.reference[1])}
            if s.ablation:
                d["ablation"] = {
                    v.name: {
                        "ptm": dataclasses.asdict(v.ptm),
                        "tfm": dataclasses.asdict(v.tfm),
                        "tip_error_mm": None if v.tip_error is None else v.tip_error.to_json(),
                    }
                    for v in s.ablation
                }
            out["sessions"][s.name] = d
        result: dict[str, Any] = jsonable(out)
        return result


class _Run:
    """The pipeline's bookkeeping: the steps' command lines, what it wrote, where it failed."""

    def __init__(self, manifest: Manifest, reporter: Reporter, advance: Callable[[float], None]) -> None:
        self.manifest = manifest
        self.reporter = reporter
        self.advance = advance
        self.lines: list[str] = []
        self.warnings: list[str] = []

    def step(self, fn: Callable[..., R], options: StepOptions, where: str) -> R:
        """Run one step; a failure names the recording and the manifest key."""
        self.lines.append(options.command_line())
        try:
            result = fn(options)
        except LmapsError as err:
            raise type(err)(f"{where}: {err}") from err
        finally:
            self.advance(1)
        return result

    def warn(self, message: str) -> None:
        self.warnings.append(message)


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
        run = _Run(manifest, reporter, advance)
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
        ctx = _Context(
            run, options.output, recordings, tool, compliance_file, blueprint, opt, voxel, force_model, audio_model
        )
        sessions = tuple(_milling(ctx, by_name[m.name], m) for m in milling)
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


def _ingest(run: _Run, r: RecordingSpec, out: Path) -> RecordingRun:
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


def _label_file(r: RecordingRun) -> Path | None:
    return r.truth or (Path(r.labels) if r.labels not in (None, "label topic") else None)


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
    run: _Run, rec: RecordingRun, spec: RecordingSpec, blueprint: tuple[float, float, float] | None, out: Path
) -> tuple[Path, Any]:
    from lmaps.workflow.calibrate import PivotOptions, calibrate_pivot

    tool = out / "tool.h5"
    options = PivotOptions(session=rec.session, blueprint=blueprint, output=tool, plot=out / "fig-pivot.png")
    return tool, run.step(calibrate_pivot, options, run.manifest.where(spec.key))


def _compliance(run: _Run, rec: RecordingRun, spec: RecordingSpec, tool: Path | None, out: Path) -> tuple[Path, Any]:
    from lmaps.workflow.compliance import ComplianceOptions, estimate_compliance

    path = out / "compliance.h5"
    options = ComplianceOptions(session=rec.session, tool=tool, output=path, plot=out / "fig-compliance.png")
    return path, run.step(estimate_compliance, options, run.manifest.where(spec.key))


@dataclass(frozen=True)
class _Context:
    run: _Run
    out: Path
    recordings: tuple[RecordingRun, ...]
    tool: Path | None
    compliance: Path | None
    blueprint: tuple[float, float, float] | None
    opt: str
    voxel: float
    force_model: Path | None
    audio_model: Path | None


def _has_audio(session: Path) -> bool:
    from lmaps.formats.session import read_session

    return read_session(session, streams=("audio",)).audio is not None


def _milling(ctx: _Context, m: RecordingRun, spec: RecordingSpec) -> MillingRun:
    from lmaps.workflow.classify import (
        ApplyOptions,
        EvalOptions,
        FuseOptions,
        Rename,
        ScoreTimelineOptions,
        Sensor,
        TrainOptions,
        apply_classifier,
        evaluate_classifier,
        fuse_timelines,
        score_timeline,
        train_classifier,
    )

    run, d = ctx.run, ctx.out / m.name
    where = run.manifest.where(spec.key)
    specs = {r.name: r for r in run.manifest.recordings}
    labelled = [
        r for r in ctx.recordings if r.labels is not None and specs[r.name].train and r.role in ("milling", "training")
    ]
    train = [r for r in labelled if r.name != m.name] or [r for r in labelled if r.name == m.name]
    not_evaluated: list[str] = []
    sensors: list[SensorRun] = []
    pairs: tuple[tuple[Sensor, Path | None], ...] = (("force", ctx.force_model), ("audio", ctx.audio_model))
    for sensor, given in pairs:
        if sensor == "audio" and not _has_audio(m.session):
            not_evaluated.append("audio classifier: the recording has no audio")
            continue
        trained_on: tuple[str, ...] | None = None
        if given is not None:
            model = given
        elif train:
            model = d / f"{sensor}-model.h5"
            usable = [r for r in train if sensor == "force" or _has_audio(r.session)]
            if not usable:
                not_evaluated.append(f"{sensor} classifier: no labelled recording has {sensor}")
                continue
            files = [_label_file(r) for r in usable]
            if any(files) and not all(files):
                # train takes one labels file per session or none (the label topics): keep the files
                run.warn(f"{m.name}: {sensor} classifier trained on the recordings with label files only, not on "
                         + ", ".join(r.name for r, f in zip(usable, files, strict=True) if f is None))
                usable = [r for r, f in zip(usable, files, strict=True) if f is not None]
            label_files = tuple(f for f in files if f is not None)
            relabel = tuple(Rename(a, b) for a, b in run.manifest.class_map)
            run.step(
                train_classifier,
                TrainOptions(sensor=sensor, sessions=tuple(r.session for r in usable), labels=label_files,
                             relabel=relabel, output=model),
                where,
            )
            trained_on = tuple(r.name for r in usable)
        else:
            not_evaluated.append(f"{sensor} classifier: no labelled recording and no given model")
            continue
        timeline = d / f"{sensor}.h5"
        run.step(apply_classifier, ApplyOptions(sensor=sensor, model=model, session=m.session, output=timeline), where)
        evaluation = None
        if m.truth is not None:
            evaluation = run.step(
                evaluate_classifier,
                EvalOptions(sensor=sensor, model=model, sessions=(m.session,), labels=(m.truth,)),
                where,
            )
        sensors.append(SensorRun(sensor, model, trained_on, timeline, evaluation))
    if not sensors:
        raise InputError(
            f"{where}: nothing classifies this recording: no recording carries labels (label_topic, labels "
            "or truth) and no [models] are given"
        )
    if len(sensors) == 2:
        classes = d / "classes.h5"
        fuse = FuseOptions(force=sensors[0].timeline, audio=sensors[1].timeline, output=classes)
        run.step(fuse_timelines, fuse, where)
    else:
        classes = sensors[0].timeline
    fused_eval = None
    if m.truth is not None:
        fused_eval = run.step(
            score_timeline, ScoreTimelineOptions(timeline=classes, labels=m.truth, channel="contact"), where
        )
    grid = {"grid_from": m.truth} if m.truth is not None else {"voxel": ctx.voxel}
    where_tool: dict[str, Any] = {"tool": ctx.tool} if ctx.tool is not None else {"tip_offset": ctx.blueprint}
    base = BuildOptions(
        session=m.session,
        classes=classes,
        output=d / "map.h5",
        opt=ctx.opt,
        compliance=ctx.compliance,
        **grid,
        **where_tool,
    )
    built = run.step(build, base, where)
    trained = tuple(dict.fromkeys(n for s in sensors for n in (s.trained_on or ())))
    if m.truth is None:
        not_evaluated.append("maps, classifiers and tip positions: no ground truth for this recording")
        return MillingRun(m.name, d / "map.h5", classes, trained, tuple(sensors), built,
                          not_evaluated=tuple(not_evaluated))
    return _evaluate(ctx, m, where, base, built, classes, trained, tuple(sensors), fused_eval, tuple(not_evaluated))


def _evaluate(
    ctx: _Context,
    m: RecordingRun,
    where: str,
    base: BuildOptions,
    built: BuildResult,
    classes: Path,
    trained: tuple[str, ...],
    sensors: tuple[SensorRun, ...],
    fused_eval: Any,
    not_evaluated: tuple[str, ...],
) -> MillingRun:
    """Scores against the truth: the map, the reference map of the ground-truth sensor, the
    map of each sensor alone and the paper's ablation (blueprint offset, no deflection)."""
    from lmaps.workflow.score import ScoreOptions, score
    from lmaps.workflow.truth_eval import reference_map, timeline_on_map, tip_error

    assert m.truth is not None
    run, d = ctx.run, ctx.out / m.name

    def scored(options: BuildOptions) -> tuple[Counts, Counts]:
        p, t = run.step(score, ScoreOptions(map=options.output, truth=m.truth), where).pair()
        return Counts(p.correct, p.incorrect), Counts(t.correct, t.incorrect)

    main_score = run.step(score, ScoreOptions(map=base.output, truth=m.truth), where)
    ref_path = d / "reference-map.h5"
    reference = reference_map(base.output, m.truth, ref_path, f"lmaps pipeline (reference map of {m.truth})")
    per_sensor = []
    if len(sensors) == 2:
        for s in sensors:
            options = dataclasses.replace(base, classes=s.timeline, output=d / f"map-{s.sensor}-only.h5")
            run.step(build, options, where)
            p, t = scored(options)
            per_sensor.append(Variant(s.sensor, options.output, p, t, timeline=timeline_on_map(s.timeline, m.truth)))
        mp, mt = main_score.pair()
        p, t = Counts(mp.correct, mp.incorrect), Counts(mt.correct, mt.incorrect)
        per_sensor.append(Variant("fused", base.output, p, t, timeline=timeline_on_map(classes, m.truth)))
    ablation = []
    if ctx.blueprint is not None:
        variants = {
            "blueprint tip offset": dataclasses.replace(
                base, tool=None, tip_offset=ctx.blueprint, output=d / "map-blueprint.h5"
            ),
            "no deflection correction": dataclasses.replace(base, compliance=None, output=d / "map-no-deflection.h5"),
        }
        for name, options in variants.items():
            if name == "blueprint tip offset" and base.tool is None:
                continue  # the map already uses the blueprint
            if name == "no deflection correction" and base.compliance is None:
                continue
            run.step(build, options, where)
            p, t = scored(options)
            ablation.append(Variant(name, options.output, p, t, tip_error=tip_error(options.output, m.truth)))
    return MillingRun(
        name=m.name,
        map=base.output,
        classes=classes,
        trained_on=trained,
        sensors=sensors,
        build=built,
        truth=m.truth,
        fused_evaluation=fused_eval,
        score=main_score,
        tip_error=tip_error(base.output, m.truth),
        reference=reference,
        per_sensor=tuple(per_sensor),
        ablation=tuple(ablation),
        not_evaluated=not_evaluated,
    )
