"""The pipeline's per-recording work: the bookkeeping of the steps it runs, and each milling
recording from classifiers to map and, where there is a truth, to its scores."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from lmaps.errors import InputError, LmapsError
from lmaps.workflow._step import Reporter, StepOptions
from lmaps.workflow.build import BuildOptions, BuildResult, build
from lmaps.workflow.manifest import Manifest, RecordingSpec
from lmaps.workflow.manifest_navigation import NavigationSpec
from lmaps.workflow.pipeline_result import Coverage, MillingRun, RecordingRun, SensorRun, Variant
from lmaps.workflow.truth_eval import Counts

if TYPE_CHECKING:
    from lmaps.workflow.navigate import ReplayResult

COVERAGE_POINTS = 400  # samples of the known-voxel curve (the report's figure)
NAVIGATION_GRID_MARGIN_MM = 10.0  # a box plan's grid around the box, as lmaps navigate replay's default

R = TypeVar("R")


class Run:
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


def label_file(r: RecordingRun) -> Path | None:
    return r.truth or (Path(r.labels) if r.labels not in (None, "label topic") else None)


@dataclass(frozen=True)
class Context:
    run: Run
    out: Path
    recordings: tuple[RecordingRun, ...]
    tool: Path | None
    compliance: Path | None
    blueprint: tuple[float, float, float] | None
    opt: str
    voxel: float
    force_model: Path | None
    audio_model: Path | None
    navigation: NavigationSpec | None = None
    smooth: str = "none"  # the classifiers' temporal smoothing (force and audio)


def map_coverage(map_path: Path, points: int = COVERAGE_POINTS) -> Coverage:
    """Known voxels against time from a map's histories: a voxel is known from the start of
    its first run (histories are sorted by voxel, then time), counted at ``points`` times
    from 0 to the last report."""
    import numpy as np

    from lmaps.formats.map_file import read_map

    mf = read_map(map_path)
    h = mf.map.histories()
    first = np.flatnonzero(np.r_[True, h.voxel[1:] != h.voxel[:-1]]) if h.n_runs else np.zeros(0, np.int64)
    t_first, label = h.t_first[first], h.label[first]
    end = float(h.t_last.max()) if h.n_runs else 0.0
    t = np.linspace(0.0, end, points)
    order = np.argsort(t_first, kind="stable")
    t_sorted, label_sorted = t_first[order], label[order]
    known = np.searchsorted(t_sorted, t, side="right")
    names = mf.map.labels.names
    by_label = {
        names[c]: tuple(int(x) for x in np.searchsorted(t_sorted[label_sorted == c], t, side="right"))
        for c in np.unique(label_sorted).tolist()
    }
    return Coverage(mf.t0_ns, tuple(float(x) for x in t), tuple(int(x) for x in known), by_label,
                    mf.map.grid.n_voxels)


def _has_audio(session: Path) -> bool:
    from lmaps.formats.session import audio_track

    return audio_track(session) is not None  # checked, not read: a long track stays on disk


def milling_run(ctx: Context, m: RecordingRun, spec: RecordingSpec) -> MillingRun:
    from lmaps.formats.provenance import sha256_file
    from lmaps.formats.tracker_recording import tracked_source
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
            files = [label_file(r) for r in usable]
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
        apply = ApplyOptions(sensor=sensor, model=model, session=m.session, output=timeline, smooth=ctx.smooth)
        run.step(apply_classifier, apply, where)
        evaluation = None
        if m.truth is not None:
            evaluation = run.step(
                evaluate_classifier,
                EvalOptions(sensor=sensor, model=model, sessions=(m.session,), labels=(m.truth,)),
                where,
            )
        sensors.append(SensorRun(sensor, model, trained_on, timeline, evaluation, sha256_file(model)))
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
    compliance = ctx.compliance
    tracked = tracked_source(m.session)
    if tracked is not None and compliance is not None:
        # the compliance model corrects a robot's commanded poses; a tracker sees the tool itself
        run.warn(f"{m.name}: a tracked tool ({tracked}): no compliance model, no deflection correction")
        compliance = None
    where_tool: dict[str, Any] = {"tool": ctx.tool} if ctx.tool is not None else {"tip_offset": ctx.blueprint}
    # trim: streams of a recording end at different times (a force sample after the last pose);
    # such times have no pose and enter no map. The count is a warning, not a failed recording;
    # times that no pose covers at all (clocks apart) still fail it ("none is left").
    base = BuildOptions(
        session=m.session,
        classes=classes,
        output=d / "map.h5",
        opt=ctx.opt,
        compliance=compliance,
        trim=True,
        votes=True,  # the reading votes' view (issue 17) from the map itself
        **grid,
        **where_tool,
    )
    built = run.step(build, base, where)
    if built.dropped_uncovered:
        run.warn(f"{m.name}: {built.dropped_uncovered} of {built.dropped_uncovered + built.entries} classification "
                 f"times lie outside the pose coverage (or in a pose gap over {base.max_gap} s) and were left out "
                 "of the map")
    trained = tuple(dict.fromkeys(n for s in sensors for n in (s.trained_on or ())))
    navigation = _navigate(ctx, m, where, base, not_evaluated)
    if m.truth is None:
        not_evaluated.append("maps, classifiers and tip positions: no ground truth for this recording")
        return MillingRun(m.name, d / "map.h5", classes, trained, tuple(sensors), built,
                          not_evaluated=tuple(not_evaluated), coverage=map_coverage(base.output),
                          navigation=navigation)
    run_ = _evaluate(ctx, m, where, base, built, classes, trained, tuple(sensors), fused_eval, tuple(not_evaluated))
    return dataclasses.replace(run_, navigation=navigation)


def _navigate(
    ctx: Context, m: RecordingRun, where: str, base: BuildOptions, not_evaluated: list[str]
) -> ReplayResult | None:
    """Power control replayed on the recording with the map's own inputs (tool, compliance,
    optimisations). A replay that fails (poses beyond the plan's grid, say) is a warning and
    a line of the report: the map is fine."""
    from lmaps.workflow.navigate import ReplayOptions, navigate_replay

    nav = ctx.navigation
    if nav is None:
        return None
    options = ReplayOptions(
        session=base.session,
        classes=base.classes,
        plan=nav.plan,
        output=ctx.out / m.name / "decisions.h5",
        tool=base.tool,
        tip_offset=base.tip_offset,
        compliance=base.compliance,
        risk=nav.risk,
        working=nav.working,
        plan_in_base_frame=nav.plan_in_base_frame,
        voxel=ctx.voxel,
        grid_margin=NAVIGATION_GRID_MARGIN_MM,
        safety=nav.safety,
        warning=nav.warning,
        latency_ms=nav.latency_ms,
        opt=ctx.opt,
        trim=True,
        outside_off=nav.outside_off,
    )
    try:
        return ctx.run.step(navigate_replay, options, where)
    except LmapsError as err:
        message = " ".join(str(err).split())
        ctx.run.warn(f"{m.name}: navigation not replayed: {message}")
        not_evaluated.append(f"navigation: the replay failed ({message})")
        return None


def _evaluate(
    ctx: Context,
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
    from lmaps.workflow.truth_eval import map_errors, reference_map, timeline_on_map, tip_error, votes_score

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
            per_sensor.append(Variant(s.sensor, options.output, p, t, timeline=timeline_on_map(s.timeline, m.truth),
                                      errors=map_errors(options.output, m.truth)[0]))
        mp, mt = main_score.pair()
        p, t = Counts(mp.correct, mp.incorrect), Counts(mt.correct, mt.incorrect)
        per_sensor.append(Variant("fused", base.output, p, t, timeline=timeline_on_map(classes, m.truth),
                                  errors=map_errors(base.output, m.truth)[0]))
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
    ptm_errors, tfm_errors = map_errors(base.output, m.truth)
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
        coverage=map_coverage(base.output),
        votes_ptm=votes_score(base.output, m.truth),
        ptm_errors=ptm_errors,
        tfm_errors=tfm_errors,
    )
