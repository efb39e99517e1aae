"""What the pipeline did, as typed records: each recording, each milling map and what was
evaluated of it. ``PipelineResult.summary()`` is summary.json; the report renders the rest."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lmaps.workflow._step import StepResult, internal
from lmaps.workflow.build import BuildResult
from lmaps.workflow.calibrate import PivotResult
from lmaps.workflow.classify import EvalResult, ScoreTimelineResult
from lmaps.workflow.compliance import ComplianceResult
from lmaps.workflow.navigate import ReplayResult
from lmaps.workflow.score import ScoreResult
from lmaps.workflow.truth_eval import Counts, MapError, ReferenceScores, TimelineOnMap, TipError

__all__ = ["Coverage", "Distribution", "MillingRun", "PipelineResult", "RecordingRun", "RemovalRun", "RemovalSkipped",
           "SensorRun", "Spread", "Variant"]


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
    evaluation: EvalResult | None = None  # where there is a truth
    model_sha256: str = ""  # of the model file applied (given or trained)


@dataclass(frozen=True)
class Variant:
    """A map built another way (one sensor alone, an ablation), scored against the truth."""

    name: str
    map: Path
    ptm: Counts
    tfm: Counts
    tip_error: TipError | None = None
    timeline: TimelineOnMap | None = None
    errors: tuple[MapError, ...] = ()  # the PTM's commonest disagreements with the initial environment


@dataclass(frozen=True)
class Coverage:
    """How the map's known voxels grew: at each of ``t_s`` (s from the map's time origin
    ``t0_ns``, ns on the recordings' clock) the voxels known so far (``known``) and, per
    label, those whose first label was that one (``by_first_label``). ``n_voxels``: the grid's."""

    t0_ns: int
    t_s: tuple[float, ...]
    known: tuple[int, ...]
    by_first_label: dict[str, tuple[int, ...]]
    n_voxels: int

    def time_to(self, share: float) -> float | None:
        """The first time (s) at which ``share`` of the finally known voxels were known."""
        if not self.known or self.known[-1] == 0:
            return None
        goal = share * self.known[-1]
        return next(t for t, k in zip(self.t_s, self.known, strict=True) if k >= goal)


@dataclass(frozen=True)
class RemovalRun:
    """The law (``|F| = c_n rate^p``, rate in mm^3/s) fitted on ``fitted_on`` (empty: a given
    law), the view it gave of this map (``emptied`` voxels read as bone made empty) and, with
    a truth, the view's PTM against the initial environment (the TFM is the map's own)."""

    law: Path
    fitted_on: tuple[str, ...]
    c_n: float
    p: float
    points: int
    view: Path
    emptied: int
    ptm: Counts | None = None


@dataclass(frozen=True)
class RemovalSkipped:
    """Why a recording has no removal view."""

    reason: str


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
    fused_evaluation: ScoreTimelineResult | None = None
    score: ScoreResult | None = None
    tip_error: TipError | None = None
    reference: ReferenceScores | None = None  # the simulation's own ground-truth sensor's map
    per_sensor: tuple[Variant, ...] = ()
    ablation: tuple[Variant, ...] = ()
    not_evaluated: tuple[str, ...] = ()
    coverage: Coverage | None = None
    ptm_errors: tuple[MapError, ...] = ()  # against the initial environment
    tfm_errors: tuple[MapError, ...] = ()  # against the final environment
    navigation: ReplayResult | None = None  # power control replayed on a plan (decisions.h5 beside the map)
    votes_ptm: Counts | None = None  # the reading votes' PTM (issue 17), against the initial environment
    removal: RemovalRun | RemovalSkipped | None = None  # the force's removal view (issue 17), or why none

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
class Spread:
    """One quantity over the milling recordings that have it (in the manifest's order):
    ``values`` one per recording named in ``recordings``, and their min, median and max.
    Shares and accuracies are 0 to 1; the tip error is in mm."""

    quantity: str  # ptm_share, tfm_share, tip_error_mean_mm, force_accuracy, audio_accuracy, fused_accuracy
    recordings: tuple[str, ...]
    values: tuple[float, ...]
    min: float
    median: float
    max: float


@dataclass(frozen=True)
class Distribution:
    """The batch over its milling recordings: how many were scored against a truth, built
    but not scored, or failed, and the spread of each quantity some recording has."""

    scored: int
    not_scored: int
    failed: int
    spreads: tuple[Spread, ...]

    def spread(self, quantity: str) -> Spread | None:
        return next((s for s in self.spreads if s.quantity == quantity), None)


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
    calibration: PivotResult | None
    calibration_truth: tuple[float, float, float] | None  # the synthetic truth's tip offset
    compliance: ComplianceResult | None
    sessions: tuple[MillingRun, ...]
    steps: tuple[str, ...]
    warnings: tuple[str, ...]
    seconds: float
    opt: str = internal("1+2")
    smooth: str = internal("none")  # the classifiers' temporal smoothing (force and audio)
    tasks: tuple[str, ...] = internal(())  # the batch's task graph, "task <- its dependencies"
    failed: tuple[tuple[str, str], ...] = internal(())  # (recording, one-line error)
    skipped_steps: int = internal(0)  # steps found complete (resumed), not run again
    task_seconds: tuple[tuple[str, float], ...] = internal(())  # wall time per task
    distribution: Distribution | None = internal(None)  # over the milling recordings, when 2 or more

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
            # the force and audio timelines' smoothing (the fused labels and the maps use it;
            # force_accuracy and audio_accuracy are the models' own, per window, unsmoothed)
            "force_smoothing": self.smooth,
            "audio_smoothing": self.smooth,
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
            if s.votes_ptm is not None:
                d["ptm_votes"] = dataclasses.asdict(s.votes_ptm)
            if isinstance(s.removal, RemovalRun):
                rm = s.removal
                d["removal"] = {"view": str(rm.view), "law": str(rm.law), "fitted_on": list(rm.fitted_on),
                                "c_n": rm.c_n, "p": rm.p, "points": rm.points, "emptied": rm.emptied}
                if rm.ptm is not None:
                    d["ptm_removal"] = dataclasses.asdict(rm.ptm)
            elif isinstance(s.removal, RemovalSkipped):
                d["removal"] = {"skipped": s.removal.reason}
            if s.tip_error is not None:
                d["tip_error_mm"] = s.tip_error.to_json()
            if s.reference is not None:
                d["reference"] = dataclasses.asdict(s.reference)  # ptm, tfm, ptm_votes
            if s.navigation is not None:
                d["navigation"] = s.navigation.to_json()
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
        for name, error in self.failed:
            out["sessions"][name] = {"failed": error}
        result: dict[str, Any] = jsonable(out)
        return result
