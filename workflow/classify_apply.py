"""The apply step: a session's force or audio stream classified into a timeline file.

``lmaps classify force|audio apply MODEL.h5 SESSION -o CLASSES.h5`` is
``apply_classifier(ApplyOptions("force", model, session, output))``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, step_scope
from lmaps.workflow.classify_inputs import Sensor, check_reject_options, check_sensor, counts_of, sensor_argv

if TYPE_CHECKING:
    from lmaps.sensing.classifiers import ForceClassifier

__all__ = ["FORCE_BLOCK_ROWS", "ApplyOptions", "ApplyResult", "apply_classifier"]

#: force samples read, featurised and classified at a time (16,384: 16 s at 1 kHz, about 1 MB)
FORCE_BLOCK_ROWS = 1 << 14


@dataclass(frozen=True)
class ApplyOptions(StepOptions):
    """Options of :func:`apply_classifier`.

    reject : the reject threshold instead of the model's (force: best posterior in [0, 1];
    audio: nearest-reference distance >= 0; 0: off); reject_sigma : (force only) also
    unknown when farther than this from every class in Mahalanobis distance (0: off);
    smooth : temporal smoothing by the model's Markov chain of its classes (force: of the
    posteriors; audio: of the answers, through the model's held-out confusion): ``none``,
    ``forward`` (each result from the past only: online) or ``forward-backward`` (offline;
    see lmaps.sensing.hmm).
    """

    sensor: Sensor = arg(argv=False)
    model: Path = arg(positional=True)
    session: Path = arg(positional=True)
    output: Path = arg(flag="-o")
    reject: float | None = arg(None)
    reject_sigma: float = arg(0.0)
    smooth: str = arg("none")

    def to_argv(self) -> tuple[str, ...]:
        return sensor_argv(super().to_argv(), self.sensor, "apply")

    def check(self) -> None:
        check_sensor(self.sensor)
        if self.sensor == "audio" and self.reject_sigma != 0:
            raise InputError("--reject-sigma is an option of the force classifier only")
        check_reject_options(self.sensor, self.reject, self.reject_sigma)
        from lmaps.sensing.hmm import SMOOTHING

        if self.smooth not in SMOOTHING:
            raise InputError(f"--smooth must be one of {', '.join(SMOOTHING)}, got {self.smooth!r}")


@dataclass(frozen=True)
class ApplyResult(StepResult):
    """What ``lmaps classify force|audio apply --json`` prints: the timeline file, its number
    of results, its label table and the results per label."""

    timeline: Path
    results: int
    labels: tuple[str, ...]
    counts: dict[str, int]


def apply_classifier(options: ApplyOptions, reporter: Reporter = NO_REPORT) -> ApplyResult:
    """Classify a session's stream (force: time, label, posterior; audio: frame centre time,
    label, vote share) and write the timeline."""
    from lmaps.formats.model_file import read_model
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.timeline_file import write_timeline
    from lmaps.sensing.classifiers import ForceClassifier
    from lmaps.workflow.classify_inputs import sensor_log

    o = options
    o.check()
    with step_scope():
        clf = read_model(o.model, o.sensor).classifier
        if isinstance(clf, ForceClassifier):
            if o.reject is not None:
                clf = replace(clf, reject_below=o.reject)
            if o.reject_sigma > 0:
                clf = replace(clf, reject_sigma=o.reject_sigma)
        elif o.reject is not None:
            clf = replace(clf, reject_distance=o.reject)
        if isinstance(clf, ForceClassifier):
            return _apply_force(o, clf, reporter)
        # audio: the session's AudioTrack, classified block by block (never loaded whole)
        _, log = sensor_log(o.session, o.sensor)
        if log.n_samples == 0:
            raise InputError(f"{o.session}: the {o.sensor} stream is empty (no samples)")
        if o.smooth != "none" and (clf.chain is None or clf.emission is None):
            raise InputError(f"{o.model}: the model has no Markov chain of its classes (trained before 2026-12-25 "
                             "or from clips): retrain it from labelled sessions to use --smooth")
        with reporter.task(f"classifying {o.session.name}", None):
            tl = clf.classify(log, o.smooth)
        prov = Provenance.capture(_params(o), [o.model, o.session], o.command_line())
        write_timeline(o.output, tl, o.sensor, prov)
    return ApplyResult(timeline=o.output, results=len(tl), labels=tl.names, counts=counts_of(tl))


def _params(o: ApplyOptions) -> dict[str, Any]:
    params: dict[str, Any] = {"sensor": o.sensor, "reject": o.reject}
    if o.reject_sigma > 0:
        params["reject_sigma"] = o.reject_sigma
    if o.smooth != "none":
        params["smooth"] = o.smooth
    return params


def _apply_force(o: ApplyOptions, clf: ForceClassifier, reporter: Reporter) -> ApplyResult:
    """The force stream read in blocks of :data:`FORCE_BLOCK_ROWS` samples (twice: the
    features centre on the stream's mean), classified and written block by block: the
    timeline of ``clf.classify`` on the whole stream, in memory independent of its length."""
    from lmaps.errors import FormatError
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session_blocks import force_stream
    from lmaps.formats.timeline_file import open_timeline_writer
    from lmaps.sensing.classifiers import to_timeline
    from lmaps.sensing.timeline import UNKNOWN_NAME

    stream = force_stream(o.session, FORCE_BLOCK_ROWS)
    if stream is None:
        raise FormatError(f"{o.session}: session has no 'force' stream")
    if stream.n_samples == 0:
        raise InputError(f"{o.session}: the force stream is empty (no samples)")
    names = (UNKNOWN_NAME, *clf.model.names)
    prov = Provenance.capture(_params(o), [o.model, o.session], o.command_line())
    if o.smooth != "none" and clf.chain is None:
        raise InputError(f"{o.model}: the model has no Markov chain of its classes (trained before 2026-12-25): "
                         "retrain it to use --smooth")
    with reporter.task(f"classifying {o.session.name}", None), \
            open_timeline_writer(o.output, names, o.sensor, prov) as w:
        if o.smooth == "forward-backward":  # every result sees the whole recording: features held
            from lmaps.sensing.features import concat_features

            f = concat_features(list(clf.iter_features(stream)))
            codes, score, _ = clf.decide(f, o.smooth)
            w.append(to_timeline(f, codes, score, clf.model.names))
        else:
            state = None
            for f in clf.iter_features(stream):
                codes, score, state = clf.decide(f, o.smooth, state)
                w.append(to_timeline(f, codes, score, clf.model.names))
    return ApplyResult(timeline=o.output, results=w.length, labels=names,
                       counts=dict(zip(names, w.counts.tolist(), strict=True)))
