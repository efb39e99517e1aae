"""`lmaps classify ...`: train, apply and evaluate the force and audio classifiers; fuse.

``lmaps classify force|audio train SESSION... -o MODEL.h5``,
``lmaps classify audio train --clips DIR -o MODEL.h5`` (DIR/<class>/*.wav|*.flac),
``lmaps classify force|audio apply MODEL.h5 SESSION -o CLASSES.h5``,
``lmaps classify force|audio eval MODEL.h5 SESSION... --json``,
``lmaps classify audio eval MODEL.h5 --clips DIR --json``,
``lmaps classify audio stream MODEL.h5 --file A.wav|--stdin --port N``,
``lmaps classify fuse FORCE.h5 AUDIO.h5 -o FUSED.h5``,
``lmaps classify score TIMELINE.h5 --labels truth.h5 --channel contact``
(``fuse`` and ``score`` live in :mod:`lmaps.cli.classify_extra_cmd`, registered here).
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from lmaps.cli import classify_extra_cmd
from lmaps.cli._common import cli_reporter, emit_json, sub_app
from lmaps.cli.classify_extra_cmd import ChannelOpt, JsonOpt, SaveOpt, print_eval

if TYPE_CHECKING:
    from lmaps.workflow.classify import Prior, Rename, Sensor, TrainResult
    from lmaps.workflow.classify_clips import ClipTrainResult

app = sub_app("Classify local-sensor data: force (Gaussian Bayes), audio (FFT + k-NN), fusion.")
force_app = sub_app("Force classifier: (mean, std) of |F| over 0.1 s, Gaussian Bayes.")
audio_app = sub_app("Audio classifier: Blackman-windowed FFT frames, k-nearest neighbours.")
app.add_typer(force_app, name="force")
app.add_typer(audio_app, name="audio")


class CovChoice(str, Enum):
    full = "full"
    diag = "diag"


class SmoothChoice(str, Enum):
    none = "none"
    forward = "forward"
    forward_backward = "forward-backward"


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
OptSessions = Annotated[list[Path] | None, typer.Argument(
    exists=True, dir_okay=False, help="Session HDF5 files (lmaps ingest); or, instead, --clips DIR.")]
ClipsOpt = Annotated[Path | None, typer.Option(
    "--clips", help="A folder of labelled clips instead of sessions: one sub-folder per class holding "
    "its WAV/FLAC clips (DIR/<class>/*.wav|*.flac); other rates are resampled to the model's.")]
MixStereoOpt = Annotated[bool, typer.Option(
    "--mix-stereo", help="With --clips: mix multi-channel clips to mono (the mean of their channels); "
    "default: refuse them.")]
LabelsOpt = Annotated[
    list[Path] | None,
    typer.Option("--labels", exists=True, dir_okay=False,
                 help="Ground truth: a truth HDF5 (/intervals/<channel>) or a CSV of intervals; "
                 "one for all sessions or one per session, in order. Default: the session's "
                 "label topic."),
]
RelabelOpt = Annotated[
    list[str] | None,
    typer.Option("--relabel", help="Rename labels before training: NAME=CLASS,... (repeatable). "
                 "Default for audio: contact-state labels (off, air, bone, dura) become the audio "
                 "classes they imply (off=motion, air=milling, dura=milling); giving --relabel "
                 "replaces that (e.g. --relabel off=off keeps the labels as they are)."),
]


# ---------------------------------------------------------------------------------- parsing


def _parse_priors(text: str | None) -> tuple[Prior, ...] | None:
    from lmaps.workflow.classify import Prior

    if not text:
        return None
    out = []
    for part in text.split(","):
        name, _, value = part.partition("=")
        try:
            out.append(Prior(name.strip(), float(value)))
        except ValueError:
            raise typer.BadParameter(f"expected NAME=P,..., got {text!r}", param_hint="--priors") from None
    return tuple(out)


def _parse_relabel(items: list[str] | None) -> tuple[Rename, ...]:
    from lmaps.workflow.classify import Rename

    parts = [p for item in items or [] for p in item.split(",") if p.strip()]
    return tuple(Rename.parse(p, "--relabel", "NAME=CLASS", "off=motion") for p in parts)


def _print_train(r: TrainResult, json_out: bool) -> None:
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"{r.sensor} model -> {r.model}: classes {', '.join(r.classes)}")
    if r.relabel:
        typer.echo("labels renamed: " + ", ".join(f"{k} -> {v}" for k, v in r.relabel.items()))
    typer.echo("samples per class: " + ", ".join(f"{k} {v}" for k, v in r.counts.items()))
    st = r.stats
    typer.echo(f"left out: {st.unlabelled} unlabelled/straddling, {st.unmodelled} other "
               f"labels, {st.invalid} NaN; {st.clipped} clipped kept")


def _print_clip_train(r: ClipTrainResult, json_out: bool) -> None:
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"{r.sensor} model -> {r.model}: classes {', '.join(r.classes)}")
    typer.echo(f"clips per class ({r.clips}): " + ", ".join(f"{k} {v}" for k, v in r.clip_counts.items()))
    typer.echo("frames per class: " + ", ".join(f"{k} {v}" for k, v in r.counts.items()))
    typer.echo(f"{r.resampled} clips resampled, {r.mixed} mixed to mono, {r.ignored} other files ignored; "
               f"left out: {r.stats.invalid} NaN frames; {r.stats.clipped} clipped kept")


def _sessions_or_clips(sessions: list[Path] | None, clips: Path | None, verb: str,
                       session_only: dict[str, bool], mix_stereo: bool) -> bool:
    """True for --clips, False for sessions; a usage error (exit 2) for both, neither, or
    an option of the other kind."""
    from lmaps.errors import InputError

    if clips is not None:
        if sessions:
            raise InputError(f"give the sessions to {verb} on (SESSION...) or --clips DIR, not both")
        for flag, given in session_only.items():
            if given:
                raise InputError(f"{flag} is not an option with --clips (each clip's class is its folder)")
        return True
    if not sessions:
        raise InputError(f"give the sessions to {verb} on (SESSION...) or a folder of clips (--clips DIR)")
    if mix_stereo:
        raise InputError("--mix-stereo is an option of --clips only")
    return False


def _apply(sensor: Sensor, model: Path, session: Path, output: Path, reject: float | None,
           json_out: bool, reject_sigma: float = 0.0, smooth: str = "none") -> None:
    from lmaps.workflow.classify import ApplyOptions, apply_classifier

    r = apply_classifier(ApplyOptions(sensor, model, session, output, reject, reject_sigma, smooth),
                         cli_reporter(quiet=True))
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"{r.results} results -> {r.timeline}: " + ", ".join(f"{k} {v}" for k, v in r.counts.items()))


def _eval(sensor: Sensor, model: Path, sessions: list[Path], labels: list[Path] | None,
          channel: str | None, cv: bool, save: Path | None, json_out: bool) -> None:
    from lmaps.workflow.classify import EvalOptions, evaluate_classifier

    options = EvalOptions(sensor, model, tuple(sessions), tuple(labels or ()), channel, cv, save)
    doc = evaluate_classifier(options, cli_reporter(quiet=True)).to_json()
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
    tare: Annotated[float, typer.Option("--tare", min=0.0, help="Subtract each recording's mean force "
                                        "and torque over its first SECONDS (0: off; applied the same "
                                        "to every recording the model classifies).")] = 0.0,
    reject: Annotated[float, typer.Option("--reject", min=0.0, max=1.0, help="Unknown below this "
                                          "best posterior (does not flag inputs far from all "
                                          "training data; see apply --reject-sigma).")] = 0.0,
    exclude: ExcludeOpt = None, relabel: RelabelOpt = None, json_out: JsonOpt = False,
) -> None:
    """Train the force classifier on labelled sessions."""
    from lmaps.workflow.classify import TrainOptions, train_classifier

    options = TrainOptions(
        sensor="force", sessions=tuple(sessions), output=output, labels=tuple(labels or ()), channel=channel,
        exclude=tuple(exclude or ()), relabel=_parse_relabel(relabel),
        window=window, features=tuple(s.strip() for s in features.split(",") if s.strip()),
        covariance=covariance.value, priors=_parse_priors(priors), var_smoothing=var_smoothing, reject=reject,
        tare=tare)
    _print_train(train_classifier(options, cli_reporter(quiet=True)), json_out)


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
    smooth: Annotated[SmoothChoice, typer.Option(
        help="Temporal smoothing by the model's Markov chain of its classes: forward (online, "
        "the past only) or forward-backward (offline). See docs/classifiers.md.")] = SmoothChoice.none,
    json_out: JsonOpt = False,
) -> None:
    """Classify a session's force stream into a timeline (time, label, posterior)."""
    _apply("force", model, session, output, reject, json_out, reject_sigma, smooth.value)


@force_app.command("eval")
def force_eval(model: ModelArg, sessions: Sessions, labels: LabelsOpt = None,
               channel: ChannelOpt = None, cv: CvOpt = False, save: SaveOpt = None,
               json_out: JsonOpt = False) -> None:
    """Confusion matrix, accuracy, per-class precision/recall/F1 on labelled sessions."""
    _eval("force", model, sessions, labels, channel, cv, save, json_out)


# ---------------------------------------------------------------------------------- audio


@audio_app.command("train")
def audio_train(
    output: OutModel, sessions: OptSessions = None, labels: LabelsOpt = None, channel: ChannelOpt = None,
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
    exclude: ExcludeOpt = None, relabel: RelabelOpt = None, json_out: JsonOpt = False,
    clips: ClipsOpt = None, mix_stereo: MixStereoOpt = False,
) -> None:
    """Train the audio classifier on labelled sessions, or on a folder of labelled clips (--clips)."""
    from lmaps.workflow.classify import TrainOptions, train_classifier

    flags = {"--labels": bool(labels), "--channel": channel is not None, "--exclude": bool(exclude),
             "--relabel": bool(relabel)}
    if _sessions_or_clips(sessions, clips, "train", flags, mix_stereo):
        from lmaps.workflow.classify_clips import ClipTrainOptions, train_from_clips

        assert clips is not None
        clip_options = ClipTrainOptions(
            clips=clips, output=output, mix_stereo=mix_stereo, reject=reject, frame=frame, hop=hop,
            window_function=window.value, log=log, bands=bands, resample=resample, k=k, weights=weights.value,
            pca=pca, max_reference=max_reference, seed=seed, algorithm=algorithm.value,
            precision=precision.value)
        _print_clip_train(train_from_clips(clip_options, cli_reporter(quiet=True)), json_out)
        return
    assert sessions is not None
    options = TrainOptions(
        sensor="audio", sessions=tuple(sessions), output=output, labels=tuple(labels or ()), channel=channel,
        exclude=tuple(exclude or ()), relabel=_parse_relabel(relabel),
        frame=frame, hop=hop, window_function=window.value, log=log, bands=bands, resample=resample,
        k=k, weights=weights.value, pca=pca, max_reference=max_reference, seed=seed,
        algorithm=algorithm.value, precision=precision.value, reject=reject)
    _print_train(train_classifier(options, cli_reporter(quiet=True)), json_out)


@audio_app.command("apply")
def audio_apply(
    model: ModelArg,
    session: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Session HDF5.")],
    output: Annotated[Path, typer.Option("-o", "--output", dir_okay=False, help="Timeline file.")],
    reject: RejectOpt = None,
    smooth: Annotated[SmoothChoice, typer.Option(
        help="Temporal smoothing of the answers by the model's Markov chain of its classes and its "
        "held-out confusion: forward (online, the past only) or forward-backward (offline). "
        "See docs/classifiers.md.")] = SmoothChoice.none,
    json_out: JsonOpt = False,
) -> None:
    """Classify a session's audio into a timeline (frame centre time, label, vote share or posterior)."""
    _apply("audio", model, session, output, reject, json_out, smooth=smooth.value)


@audio_app.command("eval")
def audio_eval(model: ModelArg, sessions: OptSessions = None, labels: LabelsOpt = None,
               channel: ChannelOpt = None, cv: CvOpt = False, save: SaveOpt = None,
               json_out: JsonOpt = False, clips: ClipsOpt = None, mix_stereo: MixStereoOpt = False) -> None:
    """Confusion matrix, accuracy, per-class precision/recall/F1 on labelled sessions or clips (--clips)."""
    flags = {"--labels": bool(labels), "--channel": channel is not None, "--cv": cv}
    if _sessions_or_clips(sessions, clips, "evaluate", flags, mix_stereo):
        from lmaps.workflow.classify_clips import ClipEvalOptions, evaluate_on_clips

        assert clips is not None
        doc = evaluate_on_clips(ClipEvalOptions(model, clips, mix_stereo, save), cli_reporter(quiet=True)).to_json()
        if json_out:
            emit_json(doc)
            return
        print_eval(doc)
        return
    assert sessions is not None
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
    smooth: Annotated[str, typer.Option(help="none, or forward: each answer smoothed by the model's "
                                        "Markov chain from the past only (see docs/classifiers.md).")] = "none",
) -> None:
    """Classify audio as it arrives; send each result as a JSON line to one TCP client."""
    from lmaps.cli.stream_cmd import run_stream

    run_stream(model, file=file, stdin=stdin, stdin_format=stdin_format.value, rate=rate,
               realtime=realtime, host=host, port=port, chunk=chunk, t0_ns=t0_ns, smooth=smooth)


classify_extra_cmd.register(app)  # lmaps classify fuse, lmaps classify score
