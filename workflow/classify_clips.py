"""The audio classifier trained and evaluated on a folder of labelled clips.

``lmaps classify audio train --clips DIR -o MODEL.h5`` is
``train_from_clips(ClipTrainOptions(clips=DIR, output=MODEL.h5))`` and
``lmaps classify audio eval MODEL.h5 --clips DIR --json`` is
``evaluate_on_clips(ClipEvalOptions(MODEL.h5, DIR))``. ``DIR`` holds one sub-folder per
class of WAV/FLAC clips (:mod:`lmaps.formats.audio_clips`); each clip is read at the
model's sample rate (resampled with ``resample_poly``), mono (multi-channel clips refused,
or mixed with ``mix_stereo``).

Each clip is its own recording, labelled from its first sample to its last with its
folder's class, so that no frame straddles two clips; the model is fitted by
:func:`~lmaps.workflow.classify_train.fit_classifier`, as from sessions, and written as the
same model file (its ``training`` record holds the same ``fit`` parameters, so ``eval
--cv`` on sessions refits a clip-trained model too). The folder names are the classes as
they are: no automatic renaming of contact-state labels. The provenance lists every clip
with its SHA-256 (and the folder, in the parameters).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from lmaps.errors import ClassifierError
from lmaps.sensing.classifiers import LabelStats
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, step_scope
from lmaps.workflow.classify_inputs import EvaluationFields, report_fields, save_report, swap_flags
from lmaps.workflow.classify_train import TrainOptions

if TYPE_CHECKING:
    from collections.abc import Mapping

    from lmaps.formats.audio_clips import ClipSet
    from lmaps.sensing.timeline import Intervals
    from lmaps.types import AudioLog

__all__ = [
    "ClipAccuracy",
    "ClipEvalOptions",
    "ClipEvalResult",
    "ClipTrainOptions",
    "ClipTrainResult",
    "clip_recordings",
    "evaluate_on_clips",
    "train_from_clips",
]


@dataclass(frozen=True)
class ClipTrainOptions(StepOptions):
    """Options of :func:`train_from_clips`: clips : the folder of class folders; output : the
    model file; mix_stereo : mix multi-channel clips to mono (the mean of their channels;
    else refused). The audio options are those of :class:`TrainOptions` (``resample=False``
    refuses clips not at 44.1 kHz instead of resampling them)."""

    command: ClassVar[tuple[str, ...]] = ("classify", "audio", "train")

    clips: Path = arg(flag="--clips")
    output: Path = arg(flag="-o")
    mix_stereo: bool = arg(False)
    reject: float = arg(0.0)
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
        return swap_flags(super().to_argv(), {"--no-log": "--linear"})

    def _as_train_options(self) -> TrainOptions:
        """The same audio options as a session :class:`TrainOptions` (its checks and fit
        parameters: one definition of each; the folder stands in for the sessions)."""
        return TrainOptions(
            sensor="audio",
            sessions=(self.clips,),
            output=self.output,
            reject=self.reject,
            frame=self.frame,
            hop=self.hop,
            window_function=self.window_function,
            log=self.log,
            bands=self.bands,
            resample=self.resample,
            k=self.k,
            weights=self.weights,
            pca=self.pca,
            max_reference=self.max_reference,
            seed=self.seed,
            algorithm=self.algorithm,
            precision=self.precision,
        )

    def check(self) -> None:
        """Refuse options that cannot be used, before reading anything."""
        self._as_train_options().check()

    def fit_params(self) -> dict[str, Any]:
        """The fit parameters stored in the model (those of a session-trained model)."""
        return self._as_train_options().fit_params()


@dataclass(frozen=True)
class ClipTrainResult(StepResult):
    """What ``lmaps classify audio train --clips DIR --json`` prints.

    counts : training frames per class; clip_counts : clips per class; resampled : clips
    resampled to the model's rate; mixed : multi-channel clips mixed to mono; ignored :
    files and nested folders of DIR that are not clips; stats : what labelling left out
    (frames of NaN samples; clipped frames are kept and counted); reference_size : reference
    frames kept.
    """

    model: Path
    sensor: str
    fit: dict[str, Any]
    classes: tuple[str, ...]
    counts: dict[str, int]
    clips: Path
    clip_counts: dict[str, int]
    resampled: int
    mixed: int
    ignored: int
    stats: LabelStats
    reference_size: int

    def training(self) -> dict[str, Any]:
        """The ``training`` attribute of the model file: this JSON without model and sensor."""
        doc = self.to_json()
        del doc["model"], doc["sensor"]
        return doc


def clip_recordings(clips: ClipSet, relabel: Mapping[str, str] | None = None) -> tuple[list[AudioLog], list[Intervals]]:
    """One recording per clip: its track from t = 0 and one interval over all of its samples
    labelled with its class (renamed by ``relabel``)."""
    import numpy as np

    from lmaps.sensing.timeline import Intervals

    logs, truths = [], []
    for c in clips.clips:
        log = c.audio_log()
        end = np.array([c.samples.size * 1_000_000_000 // c.sample_rate + 1], np.int64)
        code = np.array([clips.classes.index(c.label)], np.int16)
        truth = Intervals(np.zeros(1, np.int64), end, code, clips.classes)
        logs.append(log)
        truths.append(truth.relabelled(relabel) if relabel else truth)
    return logs, truths


def train_from_clips(options: ClipTrainOptions, reporter: Reporter = NO_REPORT) -> ClipTrainResult:
    """Train the audio classifier on a folder of labelled clips and write its model file."""
    from lmaps.formats.audio_clips import read_clips
    from lmaps.formats.model_file import write_model
    from lmaps.formats.provenance import Provenance
    from lmaps.sensing.classifiers import AudioClassifier
    from lmaps.sensing.features import AudioFeatureConfig
    from lmaps.workflow.classify_train import fit_classifier

    o = options
    o.check()
    fit = o.fit_params()
    rate = AudioFeatureConfig().sample_rate  # the rate the features are computed at
    with step_scope():
        with reporter.task(f"reading the clips of {o.clips}", None):
            clips = read_clips(o.clips, rate, min_samples=o.frame, mix_stereo=o.mix_stereo, resample=o.resample)
        logs, truths = clip_recordings(clips)
        with reporter.task(f"training the audio classifier on {len(logs)} clips", None):
            clf, stats = fit_classifier("audio", fit, logs, truths, clips.classes)
        assert isinstance(clf, AudioClassifier) and clf.model.train_counts is not None
        result = ClipTrainResult(
            model=o.output,
            sensor="audio",
            fit=fit,
            classes=clips.classes,
            counts=dict(zip(clips.classes, [int(c) for c in clf.model.train_counts], strict=True)),
            clips=o.clips,
            clip_counts=clips.counts(),
            resampled=sum(c.resampled for c in clips.clips),
            mixed=sum(c.mixed for c in clips.clips),
            ignored=len(clips.ignored),
            stats=stats,
            reference_size=int(clf.model.reference.shape[0]),
        )
        params = {"sensor": "audio", **fit, "clips": str(o.clips), "mix_stereo": o.mix_stereo}
        prov = Provenance.capture(params, [c.path for c in clips.clips], o.command_line())
        write_model(o.output, clf, prov, result.training())
    return result


@dataclass(frozen=True)
class ClipEvalOptions(StepOptions):
    """Options of :func:`evaluate_on_clips`: model : an audio model file; clips : the folder
    of class folders (the classes the model knows are scored; clips of other classes are
    counted in ``label_stats.unmodelled``); mix_stereo : as for training; save : write the
    report (JSON) there too. Clips are resampled to the model's rate unless the model was
    trained with ``--no-resample``."""

    command: ClassVar[tuple[str, ...]] = ("classify", "audio", "eval")

    model: Path = arg(positional=True)
    clips: Path = arg(flag="--clips")
    mix_stereo: bool = arg(False)
    save: Path | None = arg(None)


@dataclass(frozen=True)
class ClipAccuracy(StepResult):
    """The accuracy over one clip's frames (None for a class the model does not know)."""

    clip: Path
    label: str
    accuracy: float


@dataclass(frozen=True)
class ClipEvalResult(EvaluationFields):
    """What ``lmaps classify audio eval MODEL.h5 --clips DIR --json`` prints: the keys of the
    session evaluation (accuracy over ``samples`` frames, the confusion matrix with rows
    truth and columns predicted, ``rejected`` per truth class, per-class precision/recall/F1,
    ``recordings``: here each clip's accuracy, and ``label_stats``), then the folder."""

    sensor: str
    model: Path
    recordings: tuple[ClipAccuracy, ...]
    label_stats: LabelStats
    clips: Path


def evaluate_on_clips(options: ClipEvalOptions, reporter: Reporter = NO_REPORT) -> ClipEvalResult:
    """Confusion matrix, accuracy, per-class precision/recall/F1 of an audio model on clips."""
    from lmaps.formats.audio_clips import read_clips
    from lmaps.formats.model_file import read_model
    from lmaps.sensing.classifiers import AudioClassifier
    from lmaps.sensing.metrics import evaluate

    o = options
    with step_scope():
        mf = read_model(o.model, "audio")
        clf = mf.classifier
        assert isinstance(clf, AudioClassifier)
        cfg = clf.config
        with reporter.task(f"reading the clips of {o.clips}", None):
            clips = read_clips(
                o.clips, cfg.sample_rate, min_samples=cfg.frame, mix_stereo=o.mix_stereo, resample=cfg.resample
            )
        logs, truths = clip_recordings(clips, mf.training.get("relabel") or {})
        with reporter.task("evaluating", len(logs)):
            ev, accs, stats = evaluate(clf, logs, truths)
        doc = ev.report()
        if doc["samples"] == 0:
            raise ClassifierError(
                f"no class of {o.clips} ({', '.join(clips.classes)}) is one the model knows "
                f"({o.model}: {', '.join(clf.model.names)}); nothing to evaluate"
            )
        result = ClipEvalResult(
            **report_fields(doc),
            sensor="audio",
            model=o.model,
            recordings=tuple(ClipAccuracy(c.path, c.label, a) for c, a in zip(clips.clips, accs, strict=True)),
            label_stats=stats,
            clips=o.clips,
        )
        if o.save is not None:
            save_report(o.save, result.to_json())
    return result
