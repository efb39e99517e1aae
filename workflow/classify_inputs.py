"""What the classifier steps share: labelled sessions in, typed option items, checks, reports.

Sessions are read with only the streams a step needs (the sensor's, plus the label topic
when no ``--labels`` file is given). The sensor's stream is never loaded whole: the force
is a :class:`~lmaps.sensing.features.ForceStream` and the audio a session's
:class:`~lmaps.formats.session.AudioTrack`, both read in blocks by the features.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from lmaps.errors import InputError
from lmaps.workflow._step import StepResult

if TYPE_CHECKING:
    from lmaps.formats.session import Session
    from lmaps.sensing.timeline import Intervals, Timeline

__all__ = [
    "DEFAULT_CHANNEL",
    "EvaluationFields",
    "Prior",
    "Rename",
    "Sensor",
    "check_reject_options",
    "counts_of",
    "load_labelled",
    "save_report",
]

Sensor = Literal["force", "audio"]
#: the truth-HDF5 channel a sensor's labels default to, when the file has it
DEFAULT_CHANNEL: dict[str, str] = {"force": "force_state", "audio": "audio_state"}


@dataclass(frozen=True)
class Rename:
    """One ``NAME=LABEL`` item: label ``name`` read as ``to``."""

    name: str
    to: str

    def __str__(self) -> str:
        return f"{self.name}={self.to}"

    @classmethod
    def parse(cls, text: str, flag: str, form: str = "NAME=LABEL", example: str = "air=empty") -> Rename:
        """``NAME=LABEL`` (spaces around either side ignored); InputError naming ``flag`` otherwise."""
        a, sep, b = (x.strip() for x in text.partition("="))
        if not sep or not a or not b:
            raise InputError(f"{flag} {text!r}: expected {form}, e.g. {example}")
        return cls(a, b)


@dataclass(frozen=True)
class Prior:
    """One ``NAME=P`` item of ``--priors``: the prior probability of class ``name``."""

    name: str
    p: float

    def __str__(self) -> str:
        return f"{self.name}={self.p!r}"


def renames(items: Sequence[Rename]) -> dict[str, str]:
    return {r.name: r.to for r in items}


def check_reject_options(sensor: str, reject: float | None, reject_sigma: float = 0.0) -> None:
    """--reject: force a best posterior in [0, 1], audio a distance >= 0; finite (0: off)."""
    if reject is not None:
        upper = 1.0 if sensor == "force" else math.inf
        if not (math.isfinite(reject) and 0 <= reject <= upper):
            where = "between 0 and 1" if sensor == "force" else "at least 0"
            raise InputError(f"--reject must be a finite number {where} for the {sensor} "
                             f"classifier (0: off), got {reject}")
    if not (math.isfinite(reject_sigma) and reject_sigma >= 0):
        raise InputError(f"--reject-sigma must be a finite number at least 0 (0: off), "
                         f"got {reject_sigma}")


def check_sensor(sensor: str) -> None:
    if sensor not in ("force", "audio"):
        raise InputError(f"sensor must be 'force' or 'audio', got {sensor!r}")


def _end_ns(sess: Session, log: Any) -> int:
    """One past the last sample of the streams read (where a label topic's last event ends):
    the session's and the sensor's ``log`` (a ForceStream, or an AudioLog or AudioTrack)."""
    from lmaps.sensing.features import ForceStream, audio_length

    ends = [int(s.t_ns[-1]) for s in (sess.force, sess.pose, sess.labels)
            if s is not None and s.t_ns.size]
    if isinstance(log, ForceStream):
        if log.n_samples:
            ends.append(log.t_end_ns)
    else:
        ends.append(log.t0_ns + int(audio_length(log) * 1e9 // log.sample_rate))
    return max(ends, default=0) + 1


def sensor_log(path: Path, sensor: str, streams: tuple[str, ...] = ()) -> tuple[Session, Any]:
    """The session (``streams`` read) and the sensor's log, read in blocks where it is used:
    force, a :class:`~lmaps.sensing.features.ForceStream`; audio, the session's AudioTrack;
    a FormatError without it."""
    from lmaps.errors import FormatError
    from lmaps.formats.session import audio_track, read_session
    from lmaps.formats.session_blocks import force_stream

    sess = read_session(path, streams=tuple(s for s in streams if s != sensor))
    log = force_stream(path) if sensor == "force" else audio_track(path)
    if log is None:
        raise FormatError(f"{path}: session has no '{sensor}' stream")
    return sess, log


def _truth(sess: Session, path: Path, labels: Path | None, channel: str | None,
           sensor: str, log: Any) -> Intervals:
    from lmaps.formats.labels_file import intervals_from_labels, read_intervals, truth_channels

    if labels is None:
        if sess.labels is None:
            raise InputError(f"{path}: the session has no label topic; give --labels "
                             "(truth HDF5 or CSV of intervals)")
        return intervals_from_labels(sess.labels, _end_ns(sess, log))
    h5 = labels.suffix.lower() in (".h5", ".hdf5")
    if channel is None and h5 and DEFAULT_CHANNEL[sensor] in truth_channels(labels):
        channel = DEFAULT_CHANNEL[sensor]
    return read_intervals(labels, channel)


def load_labelled(sessions: Sequence[Path], labels: Sequence[Path], channel: str | None,
                  sensor: str, relabel: Mapping[str, str] | None = None
                  ) -> tuple[list[Any], list[Intervals]]:
    """The sensor's log (read in blocks: :func:`sensor_log`) and the labels of
    each session (one labels file for all, one per session, or none: the label topic), each
    label renamed by ``relabel``."""
    if len(labels) not in (0, 1, len(sessions)):
        raise InputError(f"{len(labels)} --labels files for {len(sessions)} sessions; give one for "
                         "all or one per session")
    logs, truths = [], []
    for i, p in enumerate(sessions):
        sess, log = sensor_log(p, sensor, () if labels else ("labels",))
        if log.n_samples == 0:
            raise InputError(f"{p}: the {sensor} stream is empty (no samples)")
        lab = labels[i] if len(labels) == len(sessions) else (labels[0] if labels else None)
        truth = _truth(sess, p, lab, channel, sensor, log)
        logs.append(log)
        truths.append(truth.relabelled(relabel) if relabel else truth)
    return logs, truths


def counts_of(tl: Timeline) -> dict[str, int]:
    """Results per label of a timeline, every label of its table listed."""
    import numpy as np

    counts = np.bincount(tl.codes, minlength=len(tl.names))
    return dict(zip(tl.names, counts.tolist(), strict=True))


def save_report(path: Path, doc: Mapping[str, Any]) -> None:
    """Write a JSON report atomically (a reader never sees half of it)."""
    from lmaps.formats._atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n")


def sensor_argv(argv: tuple[str, ...], sensor: str, verb: str) -> tuple[str, ...]:
    """``lmaps classify SENSOR VERB ...`` from a base ``to_argv()`` without a command."""
    return (argv[0], "classify", sensor, verb, *argv[1:])


def swap_flags(argv: tuple[str, ...], swaps: Mapping[str, str]) -> tuple[str, ...]:
    """Spell negated booleans as the CLI does (``--no-log`` is ``--linear``)."""
    return tuple(swaps.get(a, a) for a in argv)


@dataclass(frozen=True)
class EvaluationFields(StepResult):
    """What every evaluation prints first: accuracy over ``samples`` labelled results, the
    label names, the confusion matrix (rows truth, columns predicted), ``rejected`` per truth
    class and per-class precision/recall/F1 (:meth:`Evaluation.report`)."""

    accuracy: float
    labels: tuple[str, ...]
    confusion: list[list[int]]
    rejected: list[int]
    per_class: dict[str, dict[str, Any]]
    samples: int


def report_fields(report: Mapping[str, Any]) -> dict[str, Any]:
    """:meth:`Evaluation.report` as keyword arguments of an :class:`EvaluationFields` record."""
    return {"accuracy": report["accuracy"], "labels": tuple(report["labels"]),
            "confusion": report["confusion"], "rejected": report["rejected"],
            "per_class": report["per_class"], "samples": report["samples"]}
