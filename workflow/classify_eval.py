"""The eval step: a model scored on labelled sessions, optionally leave-one-recording-out.

``lmaps classify force|audio eval MODEL.h5 SESSION... [--labels ...] [--cv] [--save R.json]``
is ``evaluate_classifier(EvalOptions("force", model, sessions, ...))``. The labels are
renamed as the model's training renamed them (its ``relabel``), so an audio model trained
on contact-state labels is evaluated on the same label topic.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lmaps.errors import ClassifierError, InputError
from lmaps.sensing.classifiers import LabelStats
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, omit_none, step_scope
from lmaps.workflow.classify_inputs import (
    EvaluationFields,
    Sensor,
    check_sensor,
    load_labelled,
    report_fields,
    save_report,
    sensor_argv,
)

__all__ = ["CrossValidation", "EvalOptions", "EvalResult", "FoldAccuracy", "RecordingAccuracy",
           "evaluate_classifier"]


@dataclass(frozen=True)
class EvalOptions(StepOptions):
    """Options of :func:`evaluate_classifier`: labels as for training (one file for all
    sessions, one per session, or the label topic); cv : also leave-one-recording-out,
    refitting with the model's training parameters (needs two sessions); save : write the
    report (JSON) there too."""

    sensor: Sensor = arg(argv=False)
    model: Path = arg(positional=True)
    sessions: tuple[Path, ...] = arg(positional=True, many=True)
    labels: tuple[Path, ...] = arg((), many=True)
    channel: str | None = arg(None)
    cv: bool = arg(False)
    save: Path | None = arg(None)

    def to_argv(self) -> tuple[str, ...]:
        return sensor_argv(super().to_argv(), self.sensor, "eval")

    def check(self) -> None:
        check_sensor(self.sensor)
        if not self.sessions:
            raise InputError("give at least one session to evaluate on")
        if self.cv and len(self.sessions) < 2:
            raise InputError("--cv (leave-one-recording-out) needs at least two sessions")


@dataclass(frozen=True)
class RecordingAccuracy(StepResult):
    session: Path
    accuracy: float


@dataclass(frozen=True)
class FoldAccuracy(StepResult):
    held_out: Path
    accuracy: float


@dataclass(frozen=True)
class CrossValidation(StepResult):
    """Leave-one-recording-out: the summed evaluation of the folds and each fold's accuracy."""

    scheme: str
    accuracy: float
    labels: tuple[str, ...]
    confusion: list[list[int]]
    rejected: list[int]
    per_class: dict[str, dict[str, Any]]
    samples: int
    folds: tuple[FoldAccuracy, ...]


@dataclass(frozen=True)
class EvalResult(EvaluationFields):
    """What ``lmaps classify force|audio eval --json`` prints: accuracy over ``samples``
    labelled results, the confusion matrix (rows truth, columns predicted), ``rejected`` per
    truth class, per-class precision/recall/F1, each recording's accuracy, what labelling
    left out, and (``--cv``) the cross-validation."""

    sensor: str
    model: Path
    recordings: tuple[RecordingAccuracy, ...]
    label_stats: LabelStats
    cross_validation: CrossValidation | None = omit_none()


def evaluate_classifier(options: EvalOptions, reporter: Reporter = NO_REPORT) -> EvalResult:
    """Confusion matrix, accuracy, per-class precision/recall/F1 of a model on labelled sessions."""
    from lmaps.formats.model_file import read_model
    from lmaps.sensing.metrics import cross_validate, evaluate
    from lmaps.workflow.classify_train import fit_classifier

    o = options
    o.check()
    with step_scope():
        mf = read_model(o.model, o.sensor)
        relabel = mf.training.get("relabel") or {}
        logs, truths = load_labelled(o.sessions, o.labels, o.channel, o.sensor, relabel)
        with reporter.task("evaluating", len(o.sessions)):
            ev, accs, stats = evaluate(mf.classifier, logs, truths)
        doc = ev.report()
        if doc["samples"] == 0:
            where = ", ".join(str(p) for p in o.labels) if o.labels else "the session label topic"
            raise ClassifierError(
                f"no result of {', '.join(str(p) for p in o.sessions)} falls in a labelled interval "
                f"of {where} with a label the model knows ({o.model}: "
                f"{', '.join(mf.classifier.model.names)}); nothing to evaluate")
        cv = None
        if o.cv:
            fit = mf.training.get("fit")
            if not fit:
                raise InputError(f"{o.model}: the model records no training parameters to refit with")
            names = mf.classifier.model.names
            with reporter.task("cross-validating", len(o.sessions)):
                total, fold_accs = cross_validate(
                    logs, truths, lambda lg, tr: fit_classifier(o.sensor, fit, lg, tr, names)[0])
            cv = CrossValidation(
                scheme="leave-one-recording-out", **report_fields(total.report()),
                folds=tuple(FoldAccuracy(p, a) for p, a in zip(o.sessions, fold_accs, strict=True)))
        result = EvalResult(
            **report_fields(doc), sensor=o.sensor, model=o.model,
            recordings=tuple(RecordingAccuracy(p, a) for p, a in zip(o.sessions, accs, strict=True)),
            label_stats=stats, cross_validation=cv)
        if o.save is not None:
            save_report(o.save, result.to_json())
    return result
