"""`lmaps classify ...`: train, apply and evaluate the force and audio classifiers; fuse.

``lmaps classify force|audio train SESSION... -o MODEL.h5``,
``lmaps classify force|audio apply MODEL.h5 SESSION -o CLASSES.h5``,
``lmaps classify force|audio eval MODEL.h5 SESSION... --json``,
``lmaps classify audio stream MODEL.h5 --file A.wav|--stdin --port N``,
``lmaps classify fuse FORCE.h5 AUDIO.h5 -o FUSED.h5``,
``lmaps classify score TIMELINE.h5 --labels truth.h5 --channel contact``
(``fuse`` and ``score`` live in :mod:`lmaps.cli.classify_extra_cmd`, registered here).
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from lmaps.cli import classify_extra_cmd
from lmaps.cli._common import emit_json, sub_app
from lmaps.cli.classify_extra_cmd import ChannelOpt, JsonOpt, SaveOpt, print_eval, save_report

if TYPE_CHECKING:
    from lmaps.formats.model_file import Classifier
    from lmaps.formats.session import Session
    from lmaps.sensing.classifiers import LabelStats
    from lmaps.sensing.timeline import Intervals

app = sub_app("Classify local-sensor data: force (Gaussian Bayes), audio (FFT + k-NN), fusion.")
force_app = sub_app("Force classifier: (mean, std) of |F| over 0.1 s, Gaussian Bayes.")
audio_app = sub_app("Audio classifier: Blackman-windowed FFT frames, k-nearest neighbours.")
app.add_typer(force_app, name="force")
app.add_typer(audio_app, name="audio")

DEFAULT_CHANNEL = {"force": "force_state", "audio": "audio_state"}


class CovChoice(str, Enum):
    full = "full"
    diag = "diag"


class WindowChoice(str, Enum):
    blackman = "blackman"
    hann = "hann"
    hamming = "hamming"
    rect = "rect"


class WeightChoice(str, Enum):
    distance = "distance"
    uniform = "uniform"


class AlgoChoice(str, Enum):
    auto = "auto"
    brute = "brute"
    kdtree = "kdtree"


class StdinFormat(str, Enum):
    s16le = "s16le"
    f32le = "f32le"


class PrecisionChoice(str, Enum):
    float32 = "float32"
    float64 = "float64"


Sessions = Annotated[list[Path], typer.Argument(exists=True, dir_okay=False,
                                                help="Session HDF5 files (lmaps ingest).")]
ModelArg = Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Model file.")]
LabelsOpt = Annotated[
    list[Path] | None,
    typer.Option("--labels", exists=True, dir_okay=False,
                 help="Ground truth: a truth HDF5 (/intervals/<channel>) or a CSV of intervals; "
                 "one for all sessions or one per session, in order. Default: the session's "
                 "label topic."),
]


# ---------------------------------------------------------------------------------- helpers


def _end_ns(sess: Session) -> int:
    ends = [int(s.t_ns[-1]) for s in (sess.force, sess.pose, sess.labels)
            if s is not None and s.t_ns.size]
    if sess.audio is not None:
        ends.append(sess.audio.t0_ns + int(sess.audio.samples.size * 1e9 // sess.audio.sample_rate))
    return max(ends, default=0) + 1


def _truth(sess: Session, path: Path, labels: Path | None, channel: str | None,
           sensor: str) -> Intervals:
    from lmaps.errors import InputError
    from lmaps.formats.labels_file import intervals_from_labels, read_intervals, truth_channels

    if labels is None:
        if sess.labels is None:
            raise InputError(f"{path}: the session has no label topic; give --labels "
                             "(truth HDF5 or CSV of intervals)")
        return intervals_from_labels(sess.labels, _end_ns(sess))
    if channel is None and labels.suffix.lower() in (".h5", ".hdf5"):
        chans = truth_channels(labels)
        if DEFAULT_CHANNEL[sensor] in chans:
            channel = DEFAULT_CHANNEL[sensor]
    return read_intervals(labels, channel)


def _load(sessions: list[Path], labels: list[Path] | None, channel: str | None,
          sensor: str) -> tuple[list[Any], list[Intervals]]:
    from lmaps.errors import InputError
    from lmaps.formats.session import read_session

    labs = labels or []
    if len(labs) not in (0, 1, len(sessions)):
        raise InputError(f"{len(labs)} --labels files for {len(sessions)} sessions; give one for "
                         "all or one per session")
    logs, truths = [], []
    for i, p in enumerate(sessions):
        sess = read_session(p)
        log = sess.require(sensor, p)
        n = log.t_ns.size if sensor == "force" else log.samples.size
        if n == 0:
            raise InputError(f"{p}: the {sensor} stream is empty (no samples)")
        lab = labs[i] if len(labs) == len(sessions) else (labs[0] if labs else None)
        logs.append(log)
        truths.append(_truth(sess, p, lab, channel, sensor))
    return logs, truths


def _stats_doc(st: LabelStats) -> dict[str, Any]:
    from dataclasses import asdict

    d = asdict(st)
    d["unmodelled_names"] = list(st.unmodelled_names)
    return d


def _parse_priors(text: str | None) -> dict[str, float] | None:
    if not text:
        return None
    out = {}
    for part in text.split(","):
        name, _, value = part.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise typer.BadParameter(f"expected NAME=P,..., got {text!r}", param_hint="--priors") from None
    return out


def _fit(sensor: str, fit: dict[str, Any], logs: list[Any], truths: list[Intervals],
         classes: tuple[str, ...] | None = None) -> tuple[Classifier, LabelStats]:
    from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier
    from lmaps.sensing.features import AudioFeatureConfig, ForceFeatureConfig

    if sensor == "force":
        return ForceClassifier.train(
            logs, truths, config=ForceFeatureConfig(fit["window_s"], tuple(fit["sets"])),
            classes=classes, covariance=fit["covariance"], priors=fit["priors"],
            var_smoothing=fit["var_smoothing"], reject_below=fit["reject_below"])
    cfg = AudioFeatureConfig(frame=fit["frame"], hop=fit["hop"], window=fit["window"],
                             log=fit["log"], bands=fit["bands"], resample=fit["resample"])
    return AudioClassifier.train(
        logs, truths, config=cfg, classes=classes, k=fit["k"], weights=fit["weights"],
        pca=fit["pca"], max_reference=fit["max_reference"], seed=fit["seed"],
        algorithm=fit["algorithm"], precision=fit["precision"],
        reject_distance=fit["reject_distance"])


def _train(sensor: str, sessions: list[Path], labels: list[Path] | None, channel: str | None,
           output: Path, fit: dict[str, Any], exclude: list[str], json_out: bool) -> None:
    from lmaps.formats.model_file import write_model
    from lmaps.formats.provenance import Provenance
    from lmaps.sensing.classifiers import class_names

    _check_reject_options(sensor, fit["reject_below" if sensor == "force" else "reject_distance"])
    logs, truths = _load(sessions, labels, channel, sensor)
    classes = class_names(truths, exclude)
    clf, stats = _fit(sensor, fit, logs, truths, classes)
    counts = (clf.model.counts if sensor == "force" else clf.model.train_counts)  # type: ignore[union-attr]
    training = {"fit": fit, "classes": list(classes), "exclude": exclude,
                "counts": dict(zip(classes, [int(c) for c in counts], strict=True)),
                "labels": [str(p) for p in labels or []] or "session label topic",
                "channel": channel, "stats": _stats_doc(stats)}
    if sensor == "audio":
        training["reference_size"] = int(clf.model.reference.shape[0])  # type: ignore[union-attr]
    inputs = [*sessions, *(labels or [])]
    write_model(output, clf, Provenance.capture({"sensor": sensor, **fit}, inputs), training)
    doc = {"model": str(output), "sensor": sensor, **training}
    if json_out:
        emit_json(doc)
        return
    typer.echo(f"{sensor} model -> {output}: classes {', '.join(classes)}")
    typer.echo("samples per class: " + ", ".join(f"{k} {v}" for k, v in training["counts"].items()))
    typer.echo(f"left out: {stats.unlabelled} unlabelled/straddling, {stats.unmodelled} other "
               f"labels, {stats.invalid} NaN; {stats.clipped} clipped kept")


def _apply(sensor: str, model: Path, session: Path, output: Path, reject: float | None,
           json_out: bool, reject_sigma: float = 0.0) -> None:
    from dataclasses import replace

    import numpy as np

    from lmaps.errors import InputError
    from lmaps.formats.model_file import read_model
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.timeline_file import write_timeline

    _check_reject_options(sensor, reject, reject_sigma)
    mf = read_model(model, sensor)
    clf = _with_reject(mf.classifier, reject)
    if reject_sigma > 0:
        clf = replace(clf, reject_sigma=reject_sigma)  # type: ignore[arg-type]
    sess = read_session(session)
    log = sess.require(sensor, session)
    if (log.t_ns.size if sensor == "force" else log.samples.size) == 0:
        raise InputError(f"{session}: the {sensor} stream is empty (no samples)")
    tl = clf.classify(log)
    params: dict[str, Any] = {"sensor": sensor, "reject": reject}
    if reject_sigma > 0:
        params["reject_sigma"] = reject_sigma
    write_timeline(output, tl, sensor, Provenance.capture(params, [model, session]))
    counts = np.bincount(tl.codes, minlength=len(tl.names))
    doc = {"timeline": str(output), "results": len(tl), "labels": list(tl.names),
           "counts": dict(zip(tl.names, counts.tolist(), strict=True))}
    if json_out:
        emit_json(doc)
        return
    typer.echo(f"{len(tl)} results -> {output}: " + ", ".join(f"{k} {v}" for k, v in doc["counts"].items()))


def _check_reject_options(sensor: str, reject: float | None, reject_sigma: float = 0.0) -> None:
    """--reject: force a best posterior in [0, 1], audio a distance >= 0; finite (0: off)."""
    import math

    from lmaps.errors import InputError

    if reject is not None:
        upper = 1.0 if sensor == "force" else math.inf
        if not (math.isfinite(reject) and 0 <= reject <= upper):
            where = "between 0 and 1" if sensor == "force" else "at least 0"
            raise InputError(f"--reject must be a finite number {where} for the {sensor} "
                             f"classifier (0: off), got {reject}")
    if not (math.isfinite(reject_sigma) and reject_sigma >= 0):
        raise InputError(f"--reject-sigma must be a finite number at least 0 (0: off), "
                         f"got {reject_sigma}")


def _with_reject(clf: Classifier, reject: float | None) -> Classifier:
    from dataclasses import replace

    from lmaps.sensing.classifiers import ForceClassifier

    if reject is None:
        return clf
    if isinstance(clf, ForceClassifier):
        return replace(clf, reject_below=reject)
    return replace(clf, reject_distance=reject)


def _eval(sensor: str, model: Path, sessions: list[Path], labels: list[Path] | None,
          channel: str | None, cv: bool, save: Path | None, json_out: bool) -> None:
    from lmaps.errors import InputError
    from lmaps.formats.model_file import read_model
    from lmaps.sensing.metrics import cross_validate, evaluate

    mf = read_model(model, sensor)
    logs, truths = _load(sessions, labels, channel, sensor)
    ev, accs, stats = evaluate(mf.classifier, logs, truths)
    doc = ev.report()
    if doc["samples"] == 0:
        from lmaps.errors import ClassifierError

        where = ", ".join(str(p) for p in labels) if labels else "the session label topic"
        raise ClassifierError(
            f"no result of {', '.join(str(p) for p in sessions)} falls in a labelled interval "
            f"of {where} with a label the model knows ({model}: "
            f"{', '.join(mf.classifier.model.names)}); nothing to evaluate")
    doc.update(sensor=sensor, model=str(model),
               recordings=[{"session": str(p), "accuracy": a} for p, a in zip(sessions, accs, strict=True)],
               label_stats=_stats_doc(stats))
    if cv:
        if len(sessions) < 2:
            raise InputError("--cv (leave-one-recording-out) needs at least two sessions")
        fit = mf.training.get("fit")
        if not fit:
            raise InputError(f"{model}: the model records no training parameters to refit with")
        names = mf.classifier.model.names
        total, fold_accs = cross_validate(logs, truths, lambda lg, tr: _fit(sensor, fit, lg, tr, names)[0])
        folds = [{"held_out": str(p), "accuracy": a} for p, a in zip(sessions, fold_accs, strict=True)]
        doc["cross_validation"] = {"scheme": "leave-one-recording-out", **total.report(), "folds": folds}
    if save is not None:
        save_report(save, doc)
    if json_out:
        emit_json(doc)
        return
    print_eval(doc)


# ---------------------------------------------------------------------------------- force

RejectOpt = Annotated[float | None, typer.Option(
    "--reject", help="Reject option: force — unknown when the best posterior is below this "
    "(0 to 1; posteriors are relative: inputs far from all training data still score near 1, "
    "see --reject-sigma); audio — unknown when the nearest reference is farther than this "
    "(standardised units, >= 0); 0: off. Default: the model's.")]
OutModel = Annotated[Path, typer.Option("-o", "--output", dir_okay=False, help="Model file to write.")]
ExcludeOpt = Annotated[list[str] | None, typer.Option("--exclude", help="Label names not to train on.")]
CvOpt = Annotated[bool, typer.Option("--cv", help="Also leave-one-recording-out cross-validation, "
                                     "refitting with the model's training parameters.")]


@force_app.command("train")
def force_train(
    sessions: Sessions, output: OutModel, labels: LabelsOpt = None, channel: ChannelOpt = None,
    window: Annotated[float, typer.Option("--window", min=1e-4, help="Window d in seconds.")] = 0.1,
    features: Annotated[str, typer.Option("--features", help="Comma list of force (|F|), torque "
                                          "(|T|), axes (Fx, Fy, Fz).")] = "force",
    covariance: Annotated[CovChoice, typer.Option(help="Per-class covariance.")] = CovChoice.full,
    priors: Annotated[str | None, typer.Option("--priors", help="NAME=P,... (default: learned "
                                               "from the class frequencies).")] = None,
    var_smoothing: Annotated[float, typer.Option(min=0.0, help="Added variance, times the largest "
                                                 "feature variance.")] = 1e-9,
    reject: Annotated[float, typer.Option("--reject", min=0.0, max=1.0, help="Unknown below this "
                                          "best posterior (does not flag inputs far from all "
                                          "training data; see apply --reject-sigma).")] = 0.0,
    exclude: ExcludeOpt = None, json_out: JsonOpt = False,
) -> None:
    """Train the force classifier on labelled sessions."""
    fit = {"window_s": window, "sets": [s.strip() for s in features.split(",") if s.strip()],
           "covariance": covariance.value, "priors": _parse_priors(priors),
           "var_smoothing": var_smoothing, "reject_below": reject}
    _train("force", sessions, labels, channel, output, fit, exclude or [], json_out)


@force_app.command("apply")
def force_apply(
    model: ModelArg,
    session: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Session HDF5.")],
    output: Annotated[Path, typer.Option("-o", "--output", dir_okay=False, help="Timeline file.")],
    reject: RejectOpt = None,
    reject_sigma: Annotated[float, typer.Option(
        "--reject-sigma", min=0.0, help="Also unknown when farther than this from every class "
        "in Mahalanobis distance (class standard deviations; flags inputs unlike any training "
        "data; 0: off).")] = 0.0,
    json_out: JsonOpt = False,
) -> None:
    """Classify a session's force stream into a timeline (time, label, posterior)."""
    _apply("force", model, session, output, reject, json_out, reject_sigma)


@force_app.command("eval")
def force_eval(model: ModelArg, sessions: Sessions, labels: LabelsOpt = None,
               channel: ChannelOpt = None, cv: CvOpt = False, save: SaveOpt = None,
               json_out: JsonOpt = False) -> None:
    """Confusion matrix, accuracy, per-class precision/recall/F1 on labelled sessions."""
    _eval("force", model, sessions, labels, channel, cv, save, json_out)


# ---------------------------------------------------------------------------------- audio


@audio_app.command("train")
def audio_train(
    sessions: Sessions, output: OutModel, labels: LabelsOpt = None, channel: ChannelOpt = None,
    frame: Annotated[int, typer.Option(min=8, help="Samples per frame.")] = 512,
    hop: Annotated[int | None, typer.Option(min=1, help="Samples between frames (default: frame).")] = None,
    window: Annotated[WindowChoice, typer.Option(help="Window function.")] = WindowChoice.blackman,
    log: Annotated[bool, typer.Option("--log/--linear", help="Log-magnitude spectrum.")] = True,
    bands: Annotated[int, typer.Option(min=0, help="Log-spaced bands to pool the bins into "
                                       "(0: all frame/2+1 bins).")] = 32,
    resample: Annotated[bool, typer.Option("--resample/--no-resample", help="Resample other rates "
                                           "to 44.1 kHz (else refuse).")] = True,
    k: Annotated[int, typer.Option("-k", min=1, help="Neighbours.")] = 1,
    weights: Annotated[WeightChoice, typer.Option(help="Vote weights.")] = WeightChoice.distance,
    pca: Annotated[int, typer.Option(min=0, help="Principal components to keep (0: none).")] = 0,
    max_reference: Annotated[int, typer.Option(min=0, help="Cap the reference set (class-balanced "
                                               "subsample; 0: keep all).")] = 20000,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the subsampling.")] = 0,
    algorithm: Annotated[AlgoChoice, typer.Option(help="Exact search.")] = AlgoChoice.auto,
    precision: Annotated[PrecisionChoice,
                         typer.Option(help="Brute-force arithmetic.")] = PrecisionChoice.float32,
    reject: Annotated[float, typer.Option("--reject", min=0.0, help="Unknown when the nearest "
                                          "reference is farther (0: never).")] = 0.0,
    exclude: ExcludeOpt = None, json_out: JsonOpt = False,
) -> None:
    """Train the audio classifier on labelled sessions."""
    fit = {"frame": frame, "hop": hop or frame, "window": window.value, "log": log, "bands": bands,
           "resample": resample, "k": k, "weights": weights.value, "pca": pca,
           "max_reference": max_reference, "seed": seed, "algorithm": algorithm.value,
           "precision": precision.value, "reject_distance": reject}
    _train("audio", sessions, labels, channel, output, fit, exclude or [], json_out)


@audio_app.command("apply")
def audio_apply(
    model: ModelArg,
    session: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Session HDF5.")],
    output: Annotated[Path, typer.Option("-o", "--output", dir_okay=False, help="Timeline file.")],
    reject: RejectOpt = None, json_out: JsonOpt = False,
) -> None:
    """Classify a session's audio into a timeline (frame centre time, label, vote share)."""
    _apply("audio", model, session, output, reject, json_out)


@audio_app.command("eval")
def audio_eval(model: ModelArg, sessions: Sessions, labels: LabelsOpt = None,
               channel: ChannelOpt = None, cv: CvOpt = False, save: SaveOpt = None,
               json_out: JsonOpt = False) -> None:
    """Confusion matrix, accuracy, per-class precision/recall/F1 on labelled sessions."""
    _eval("audio", model, sessions, labels, channel, cv, save, json_out)


@audio_app.command("stream")
def audio_stream(
    model: ModelArg,
    file: Annotated[Path | None, typer.Option("--file", exists=True, dir_okay=False,
                                              help="WAV/FLAC file or session HDF5 to stream.")] = None,
    stdin: Annotated[bool, typer.Option("--stdin", help="Read raw mono samples from stdin.")] = False,
    stdin_format: Annotated[StdinFormat, typer.Option(
        "--stdin-format", help="Raw samples on stdin: s16le or f32le.")] = StdinFormat.s16le,
    rate: Annotated[int, typer.Option("--rate", min=1, help="Sample rate of stdin (Hz).")] = 44100,
    realtime: Annotated[bool, typer.Option("--realtime/--fast", help="Pace a file in real time, "
                                           "or as fast as possible.")] = True,
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=0, max=65535, help="TCP port (0: any free port, "
                                      "printed on stderr).")] = 5005,
    chunk: Annotated[int, typer.Option(min=1, help="Samples read per step.")] = 512,
    t0_ns: Annotated[int | None, typer.Option("--t0-ns", help="Time stamp of the first sample "
                                              "(default: the file's; for stdin, the clock when the "
                                              "first block is read after the client connects).")] = None,
) -> None:
    """Classify audio as it arrives; send each result as a JSON line to one TCP client."""
    from lmaps.cli.stream_cmd import run_stream

    run_stream(model, file=file, stdin=stdin, stdin_format=stdin_format.value, rate=rate,
               realtime=realtime, host=host, port=port, chunk=chunk, t0_ns=t0_ns)


classify_extra_cmd.register(app)  # lmaps classify fuse, lmaps classify score
