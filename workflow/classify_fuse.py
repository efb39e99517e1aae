"""The fuse and score steps: force and audio timelines into one on the map's labels; any
timeline scored against ground-truth intervals.

``lmaps classify fuse FORCE.h5 AUDIO.h5 -o FUSED.h5`` is
``fuse_timelines(FuseOptions(force, audio, output))``;
``lmaps classify score TIMELINE.h5 --labels truth.h5`` is
``score_timeline(ScoreTimelineOptions(timeline, labels))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

from lmaps.errors import ClassifierError, FormatError, InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, step_scope
from lmaps.workflow.classify_inputs import EvaluationFields, Rename, report_fields, save_report

__all__ = ["SCORE_CHANNEL", "FuseOptions", "FuseResult", "MapRule", "ScoreTimelineOptions",
           "ScoreTimelineResult", "fuse_timelines", "score_timeline"]

#: score's default truth channel per timeline sensor
SCORE_CHANNEL = {"force": "force_state", "audio": "audio_state", "fused": "contact"}


@dataclass(frozen=True)
class MapRule:
    """One ``--map`` item of fuse: the ``source`` sensor's label ``name`` read as map label ``to``."""

    source: Literal["force", "audio"]
    name: str
    to: str

    def __str__(self) -> str:
        return f"{self.source}:{self.name}={self.to}"

    @classmethod
    def parse(cls, text: str) -> MapRule:
        """``force:NAME=LABEL`` or ``audio:NAME=LABEL``; InputError otherwise."""
        src, _, rule = text.partition(":")
        name, _, target = rule.partition("=")
        if src not in ("force", "audio") or not name or not target:
            raise InputError(f"expected force:NAME=LABEL or audio:NAME=LABEL, got {text!r}")
        return cls(src, name, target)  # type: ignore[arg-type]


@dataclass(frozen=True)
class FuseOptions(StepOptions):
    """Options of :func:`fuse_timelines`: smooth : median over this many results (odd; 1:
    none); hold : seconds a result holds without a newer one; audio_offset, force_offset :
    seconds added to the audio and force time stamps (latency; a force result is stamped at
    its window's end); maps : label mappings over the defaults."""

    command: ClassVar[tuple[str, ...]] = ("classify", "fuse")

    force: Path = arg(positional=True)
    audio: Path = arg(positional=True)
    output: Path = arg(flag="-o")
    smooth: int = arg(1)
    hold: float = arg(0.2)
    audio_offset: float = arg(0.0)
    maps: tuple[MapRule, ...] = arg((), flag="--map", many=True)
    force_offset: float = arg(0.0)

    def check(self) -> None:
        for flag, v in (("--audio-offset", self.audio_offset), ("--force-offset", self.force_offset)):
            if not math.isfinite(v):
                raise InputError(f"{flag} must be a finite number of seconds, got {v}")
        if not math.isfinite(self.hold):
            raise InputError(f"--hold must be a finite number of seconds, got {self.hold}")
        if self.smooth < 1 or self.smooth % 2 == 0:
            raise InputError(f"--smooth needs an odd number of at least 1, got {self.smooth}")
        for m in self.maps:
            if m.source not in ("force", "audio"):
                raise InputError(f"--map {m}: the source must be force or audio")


@dataclass(frozen=True)
class FuseResult(StepResult):
    """What ``lmaps classify fuse --json`` prints; ``warnings`` (for stderr) are not in it."""

    timeline: Path
    results: int
    labels: tuple[str, ...]
    counts: dict[str, int]
    smooth: int
    hold_s: float
    audio_offset_s: float
    force_offset_s: float
    force_map: dict[str, str]
    audio_map: dict[str, str]
    warnings: tuple[str, ...] = internal(())


def _check_sensor(found: str, path: Path, sensor: str, position: str) -> None:
    """A FormatError naming both unless the timeline at ``path`` comes from ``sensor``."""

    def a(word: str) -> str:
        return ("an " if word[:1] in "aeiou" else "a ") + word

    if found != sensor:
        kind = a(found) if found else "an unlabelled (no sensor attribute)"
        raise FormatError(f"{path} is {kind} timeline; expected {a(sensor)} timeline as the "
                          f"{position} argument (lmaps classify fuse FORCE.h5 AUDIO.h5)")


def _contact_states_heard(names: tuple[str, ...], mapping: dict[str, str], path: Path) -> list[str]:
    """Map the contact states an audio model was trained on (``off``, ``air``: not map
    labels, so fuse would refuse them) as the audio classes they imply would map; say so."""
    from lmaps.mapping.labels import LabelTable
    from lmaps.sensing.fusion import AUDIO_TO_MAP
    from lmaps.sensing.vocabulary import CONTACT_TO_AUDIO

    table = LabelTable.default().names
    added = {n: AUDIO_TO_MAP[CONTACT_TO_AUDIO[n]] for n in names
             if n not in mapping and n not in table and n in CONTACT_TO_AUDIO}
    mapping.update(added)
    if not added:
        return []
    rules = ", ".join(f"{n} -> {CONTACT_TO_AUDIO[n]} -> {t}" for n, t in added.items())
    return [f"{path}: the audio model was trained on contact-state labels; fused as the audio "
            f"classes they imply ({rules}); retrain it (lmaps classify audio train) to learn those classes"]


def fuse_timelines(options: FuseOptions, reporter: Reporter = NO_REPORT, *, block: int | None = None
                   ) -> FuseResult:
    """Fuse a force and an audio timeline into one contact-state timeline on the map's labels.

    Both are read in blocks of ``block`` results (default: the reader's 65,536) and the
    fused one is written as it is made: memory holds a few blocks, whatever their length;
    the result equals :func:`lmaps.sensing.fusion.fuse` on the whole timelines."""
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.timeline_file import BLOCK_ROWS, open_timeline_writer, read_timeline_info, timeline_blocks
    from lmaps.mapping.labels import LabelTable
    from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, fuse_blocks

    o = options
    o.check()
    rows = BLOCK_ROWS if block is None else block
    fm = {**FORCE_TO_MAP, **{m.name: m.to for m in o.maps if m.source == "force"}}
    am = {**AUDIO_TO_MAP, **{m.name: m.to for m in o.maps if m.source == "audio"}}
    with step_scope():
        fi = read_timeline_info(o.force)
        _check_sensor(fi.sensor, o.force, "force", "first")
        ai = read_timeline_info(o.audio)
        _check_sensor(ai.sensor, o.audio, "audio", "second")
        warnings = _contact_states_heard(ai.names, am, o.audio)
        fused = fuse_blocks([timeline_blocks(o.force, rows), timeline_blocks(o.audio, rows)], [fi.names, ai.names],
                            [fm, am], hold_s=o.hold, offsets_s=[o.force_offset, o.audio_offset], smooth=o.smooth)
        params = {"smooth": o.smooth, "hold_s": o.hold, "audio_offset_s": o.audio_offset,
                  "force_offset_s": o.force_offset, "force_map": fm, "audio_map": am}
        names = LabelTable.default().names
        first = next(fused, None)  # the refusals of fuse come before anything is written
        with reporter.task("fusing", None), open_timeline_writer(
                o.output, names, "fused", Provenance.capture(params, [o.force, o.audio], o.command_line())) as w:
            if first is not None:
                w.append(first)
            for tl in fused:
                w.append(tl)
    return FuseResult(timeline=o.output, results=w.length, labels=names,
                      counts=dict(zip(names, w.counts.tolist(), strict=True)), smooth=o.smooth, hold_s=o.hold,
                      audio_offset_s=o.audio_offset, force_offset_s=o.force_offset, force_map=fm, audio_map=am,
                      warnings=tuple(warnings))


@dataclass(frozen=True)
class ScoreTimelineOptions(StepOptions):
    """Options of :func:`score_timeline`: labels : truth HDF5 or CSV of intervals; channel :
    of a truth HDF5 (default by the timeline's sensor, :data:`SCORE_CHANNEL`, when present);
    maps : truth label renamings (default for fused timelines: air=empty); save : write the
    report (JSON) there too."""

    command: ClassVar[tuple[str, ...]] = ("classify", "score")

    timeline: Path = arg(positional=True)
    labels: Path = arg()
    channel: str | None = arg(None)
    maps: tuple[Rename, ...] = arg((), flag="--map", many=True)
    save: Path | None = arg(None)


@dataclass(frozen=True)
class ScoreTimelineResult(EvaluationFields):
    """What ``lmaps classify score --json`` prints: the evaluation at the timeline's times,
    the truth used, results outside every interval (``unlabelled``) and results whose truth
    label is not among the timeline's (``unmatched``)."""

    timeline: Path
    sensor: str
    truth: Path
    channel: str | None
    unlabelled: int
    unmatched: int


def score_timeline(options: ScoreTimelineOptions, reporter: Reporter = NO_REPORT) -> ScoreTimelineResult:
    """Score any timeline (force, audio, fused) against ground-truth intervals at its times."""
    import numpy as np

    from lmaps.formats.labels_file import read_intervals, truth_channels
    from lmaps.formats.timeline_file import read_timeline_info, timeline_blocks
    from lmaps.sensing.fusion import TRUTH_TO_MAP
    from lmaps.sensing.metrics import Evaluation

    o = options
    channel = o.channel
    with step_scope():
        info = read_timeline_info(o.timeline)
        if channel is None and o.labels.suffix.lower() in (".h5", ".hdf5"):
            default = SCORE_CHANNEL.get(info.sensor)
            if default is not None and default in truth_channels(o.labels):
                channel = default
        truth = read_intervals(o.labels, channel)
        where = f" (channel {channel})" if channel else ""
        rename = dict(TRUTH_TO_MAP) if info.sensor == "fused" else {}
        for m in o.maps:
            if m.name not in truth.names:
                raise InputError(f"--map {str(m)!r}: {m.name!r} is not a label of {o.labels}{where}; "
                                 f"its labels: {', '.join(truth.names)}")
            rename[m.name] = m.to
        classes = tuple(info.names[1:])
        lut = np.asarray([classes.index(rename.get(n, n)) if rename.get(n, n) in classes else -1
                          for n in truth.names] + [-1], dtype=np.int64)
        # block by block: a long recording's timeline is not held whole (the counts add up)
        ev = Evaluation.from_predictions(np.zeros(0, np.int64), np.zeros(0, np.int64), classes)
        unlabelled = unmatched = 0
        for tl in timeline_blocks(o.timeline):
            raw = truth.codes_at(tl.t_ns)
            y = lut[raw]
            ok = y >= 0
            ev = ev + Evaluation.from_predictions(y[ok], tl.codes[ok].astype(np.int64) - 1, classes)
            unlabelled += int((raw < 0).sum())
            unmatched += int(((raw >= 0) & ~ok).sum())
        if int(ev.support.sum()) == 0:
            raise ClassifierError(f"no result of {o.timeline} falls in a labelled interval of {o.labels}"
                                  f"{where} with a label of the timeline ({', '.join(classes)}); "
                                  "nothing to score")
        result = ScoreTimelineResult(
            **report_fields(ev.report()), timeline=o.timeline, sensor=info.sensor, truth=o.labels,
            channel=channel, unlabelled=unlabelled, unmatched=unmatched)
        if o.save is not None:
            save_report(o.save, result.to_json())
    return result
