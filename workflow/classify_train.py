"""The train step: a force (Gaussian Bayes) or audio (k-NN) classifier from labelled sessions.

``lmaps classify force train SESSION... -o MODEL.h5`` is
``train_classifier(TrainOptions(sensor="force", sessions=(...), output=...))``; audio likewise.
Labels come from ``--labels`` files (truth HDF5 or CSV of intervals) or the sessions' label
topic. Contact-state labels (``off, air, bone, dura``) are renamed to the audio classes they
imply before an audio model trains on them (:mod:`lmaps.sensing.vocabulary`), unless
``relabel`` says otherwise, so that the model's classes are the ones
:func:`~lmaps.workflow.classify_fuse.fuse_timelines` maps onto the map's labels.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from lmaps.errors import InputError
from lmaps.sensing.classifiers import LabelStats
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, omit_none, step_scope
from lmaps.workflow.classify_inputs import (
    Prior,
    Rename,
    Sensor,
    check_reject_options,
    check_sensor,
    load_labelled,
    renames,
    sensor_argv,
    swap_flags,
)

if TYPE_CHECKING:
    from lmaps.formats.model_file import Classifier
    from lmaps.sensing.timeline import Intervals

__all__ = ["TrainOptions", "TrainResult", "fit_classifier", "train_classifier"]


#: fields that only one sensor's training reads (left at their defaults for the other)
FORCE_ONLY = ("window", "features", "covariance", "priors", "var_smoothing", "tare")
AUDIO_ONLY = ("frame", "hop", "window_function", "log", "bands", "resample", "k", "weights", "pca",
              "max_reference", "seed", "algorithm", "precision")


@dataclass(frozen=True)
class TrainOptions(StepOptions):
    """Options of :func:`train_classifier` (``lmaps classify force|audio train``).

    sessions : session HDF5 files (lmaps ingest); labels : one labels file for all sessions,
    one per session, or none (the label topic); channel : of a truth HDF5 (default
    force_state / audio_state when present); exclude : label names not to train on;
    relabel : ``NAME=CLASS`` renamings of the labels before training (given: replaces the
    automatic contact-state -> audio renaming); reject : force — unknown below this best
    posterior (0 to 1), audio — unknown when the nearest reference is farther (>= 0); 0: off.

    Force only: window (s), features among force (|F|), torque (|T|), axes (Fx, Fy, Fz),
    covariance, priors NAME=P (default: the class frequencies), var_smoothing (times the
    largest feature variance). Audio only: frame and hop in samples (hop default: the frame),
    window_function (``--window``), log (or linear) magnitude, bands (log-spaced; 0: every
    bin), resample other rates to 44.1 kHz (else refuse), k neighbours, vote weights, pca
    components (0: none), max_reference frames (0: all), seed of the subsampling, the exact
    search algorithm and its precision.
    """

    sensor: Sensor = arg(argv=False)
    sessions: tuple[Path, ...] = arg(positional=True, many=True)
    output: Path = arg(flag="-o")
    labels: tuple[Path, ...] = arg((), many=True)
    channel: str | None = arg(None)
    exclude: tuple[str, ...] = arg((), many=True)
    relabel: tuple[Rename, ...] = arg(())
    reject: float = arg(0.0)
    # force
    window: float = arg(0.1)
    features: tuple[str, ...] = arg(("force",))
    covariance: Literal["full", "diag"] = arg("full")
    priors: tuple[Prior, ...] | None = arg(None)
    var_smoothing: float = arg(1e-9)
    tare: float = arg(0.0)
    # audio
    frame: int = arg(512)
    hop: int | None = arg(None)
    window_function: Literal["blackman", "hann", "hamming", "rect"] = arg("blackman", flag="--window")
    log: bool = arg(True)
    bands: int = arg(32)
    resample: bool = arg(True)
    k: int = arg(1, flag="-k")
    weights: Literal["distance", "uniform"] = arg("distance")
    pca: int = arg(0)
    max_reference: int = arg(20000)
    seed: int = arg(0)
    algorithm: Literal["auto", "brute", "kdtree"] = arg("auto")
    precision: Literal["float32", "float64"] = arg("float32")

    def to_argv(self) -> tuple[str, ...]:
        return sensor_argv(swap_flags(super().to_argv(), {"--no-log": "--linear"}), self.sensor, "train")

    def check(self) -> None:
        """Refuse options that cannot be used, before reading anything."""
        check_sensor(self.sensor)
        if not self.sessions:
            raise InputError("give at least one session to train on")
        other = AUDIO_ONLY if self.sensor == "force" else FORCE_ONLY
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for name in other:
            if getattr(self, name) != defaults[name]:
                flag = "--window" if name == "window_function" else "--" + name.replace("_", "-")
                raise InputError(f"{flag} is not an option of the {self.sensor} classifier")
        check_reject_options(self.sensor, self.reject)
        if self.sensor == "force":
            self._check_force()
        else:
            self._check_audio()

    def _check_force(self) -> None:
        if not (math.isfinite(self.window) and self.window >= 1e-4):
            raise InputError(f"--window must be at least 1e-4 s, got {self.window}")
        if self.covariance not in ("full", "diag"):
            raise InputError(f"--covariance must be full or diag, got {self.covariance!r}")
        if not (math.isfinite(self.var_smoothing) and self.var_smoothing >= 0):
            raise InputError(f"--var-smoothing must be a finite number at least 0, got {self.var_smoothing}")
        if not (math.isfinite(self.tare) and self.tare >= 0):
            raise InputError(f"--tare must be a number of seconds at least 0, got {self.tare}")

    def _check_audio(self) -> None:
        for name, value, low in (("--frame", self.frame, 8), ("--hop", self.hop, 1), ("--bands", self.bands, 0),
                                 ("-k", self.k, 1), ("--pca", self.pca, 0),
                                 ("--max-reference", self.max_reference, 0), ("--seed", self.seed, 0)):
            if value is not None and value < low:
                raise InputError(f"{name} must be at least {low}, got {value}")
        for name, choice, choices in (
                ("--window", self.window_function, ("blackman", "hann", "hamming", "rect")),
                ("--weights", self.weights, ("distance", "uniform")),
                ("--algorithm", self.algorithm, ("auto", "brute", "kdtree")),
                ("--precision", self.precision, ("float32", "float64"))):
            if choice not in choices:
                raise InputError(f"{name} must be one of {', '.join(choices)}, got {choice!r}")

    def fit_params(self) -> dict[str, Any]:
        """The fit parameters stored in the model (``eval --cv`` refits with them)."""
        if self.sensor == "force":
            return {"window_s": self.window, "sets": list(self.features), "covariance": self.covariance,
                    "priors": None if not self.priors else {p.name: p.p for p in self.priors},
                    "var_smoothing": self.var_smoothing, "reject_below": self.reject, "tare_s": self.tare}
        return {"frame": self.frame, "hop": self.hop or self.frame, "window": self.window_function,
                "log": self.log, "bands": self.bands, "resample": self.resample, "k": self.k,
                "weights": self.weights, "pca": self.pca, "max_reference": self.max_reference,
                "seed": self.seed, "algorithm": self.algorithm, "precision": self.precision,
                "reject_distance": self.reject}


@dataclass(frozen=True)
class TrainResult(StepResult):
    """What ``lmaps classify force|audio train --json`` prints.

    counts : training vectors per class; labels : the labels files, or "session label
    topic"; stats : what labelling left out; reference_size : (audio) reference frames kept;
    relabel : the renaming applied to the labels (only listed when not empty).
    """

    model: Path
    sensor: str
    fit: dict[str, Any]
    classes: tuple[str, ...]
    exclude: tuple[str, ...]
    counts: dict[str, int]
    labels: tuple[Path, ...] | str
    channel: str | None
    stats: LabelStats
    reference_size: int | None = omit_none()  # listed only where they apply, as before
    relabel: dict[str, str] | None = omit_none()

    def training(self) -> dict[str, Any]:
        """The ``training`` attribute of the model file: this JSON without model and sensor."""
        doc = self.to_json()
        del doc["model"], doc["sensor"]
        return doc


def fit_classifier(sensor: str, fit: Mapping[str, Any], logs: Sequence[Any], truths: Sequence[Intervals],
                   classes: tuple[str, ...] | None = None) -> tuple[Classifier, LabelStats]:
    """Train a classifier of ``sensor`` with the fit parameters of a model's ``training``."""
    from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier
    from lmaps.sensing.features import AudioFeatureConfig, ForceFeatureConfig

    if sensor == "force":
        return ForceClassifier.train(
            logs, truths, config=ForceFeatureConfig(fit["window_s"], tuple(fit["sets"]), fit.get("tare_s", 0.0)),
            classes=classes, covariance=fit["covariance"], priors=fit["priors"],
            var_smoothing=fit["var_smoothing"], reject_below=fit["reject_below"])
    cfg = AudioFeatureConfig(frame=fit["frame"], hop=fit["hop"], window=fit["window"],
                             log=fit["log"], bands=fit["bands"], resample=fit["resample"])
    return AudioClassifier.train(
        logs, truths, config=cfg, classes=classes, k=fit["k"], weights=fit["weights"],
        pca=fit["pca"], max_reference=fit["max_reference"], seed=fit["seed"],
        algorithm=fit["algorithm"], precision=fit["precision"],
        reject_distance=fit["reject_distance"])


def _relabel(o: TrainOptions, truths: Sequence[Intervals]) -> dict[str, str]:
    """The renaming to apply: the options' own, else (audio) contact states -> audio classes."""
    from lmaps.sensing.vocabulary import audio_classes_for

    if o.relabel:
        return renames(o.relabel)
    if o.sensor != "audio":
        return {}
    used = {t.names[c] for t in truths for c in set(t.codes.tolist())}
    return audio_classes_for(used)


def train_classifier(options: TrainOptions, reporter: Reporter = NO_REPORT) -> TrainResult:
    """Train a classifier on labelled sessions and write its model file."""
    from lmaps.formats.model_file import write_model
    from lmaps.formats.provenance import Provenance
    from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier, class_names

    o = options
    o.check()
    sensor = o.sensor
    fit = o.fit_params()
    with step_scope():
        with reporter.task(f"reading {len(o.sessions)} sessions", len(o.sessions)) as advance:
            logs, truths = load_labelled(o.sessions, o.labels, o.channel, sensor)
            advance(len(o.sessions))
        relabel = _relabel(o, truths)
        if relabel:
            truths = [t.relabelled(relabel) for t in truths]
        classes = class_names(truths, o.exclude)
        with reporter.task(f"training the {sensor} classifier", None):
            clf, stats = fit_classifier(sensor, fit, logs, truths, classes)
        if isinstance(clf, ForceClassifier):
            counts, ref = clf.model.counts, None
        else:
            assert isinstance(clf, AudioClassifier)
            assert clf.model.train_counts is not None
            counts, ref = clf.model.train_counts, int(clf.model.reference.shape[0])
        result = TrainResult(
            model=o.output, sensor=sensor, fit=fit, classes=classes, exclude=o.exclude,
            counts=dict(zip(classes, [int(c) for c in counts], strict=True)),
            labels=o.labels or "session label topic", channel=o.channel, stats=stats,
            reference_size=ref, relabel=relabel or None)
        inputs = [*o.sessions, *o.labels]
        prov = Provenance.capture({"sensor": sensor, **fit}, inputs, o.command_line())
        write_model(o.output, clf, prov, result.training())
    return result
