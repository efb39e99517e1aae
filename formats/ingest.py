"""Ingest: choose a source for each stream across recordings, read it, build a Session.

Choice per stream (force, pose, audio, labels): the topic or file named by the option; else
the only candidate; else none when there is no candidate; several candidates are an error
that lists them. A pose can instead come from the tf tree (``tf=(parent, child)``).

:func:`ingest` returns the session in memory; :func:`ingest_to` writes it to a session file
as it reads, the audio track block by block (WAV/FLAC files in blocks of ``audio_block``
frames, audio topics message by message) and the force and pose topics of ROS recordings
chunk by chunk, so its memory does not grow with the recording's length (a pose from the
tf tree, CSV logs and label topics are still read whole); both give the same session.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lmaps.errors import FormatError, InputError
from lmaps.formats.audio_file import BLOCK as AUDIO_BLOCK
from lmaps.formats.csv_conventions import CsvConventions, CsvFile
from lmaps.formats.recording import (
    AudioRecording,
    Candidate,
    CsvRecording,
    Opened,
    Recording,
    RosRecording,
    open_recording,
)
from lmaps.formats.session import CHUNK_BYTES, LogColumns, Session, SessionWriter
from lmaps.formats.tracker_recording import TrackerRecording
from lmaps.types import ForceLog, PoseLog

if TYPE_CHECKING:
    from lmaps.formats.provenance import Provenance

STREAMS = ("force", "pose", "audio", "labels")
_OPTION = {"force": "--force-topic", "pose": "--pose-topic", "audio": "--audio",
           "labels": "--labels"}


@dataclass(frozen=True)
class IngestOptions:
    """What to read from the inputs (the reading half of ``lmaps ingest``).

    CSV inputs are read with ``csv_files``' conventions for their file, else with ``csv``,
    else with ``columns`` and ``length_unit`` (the older spelling of the same). ``start_ns``
    is the audio start and the first time of fixed-rate CSV files.
    """

    force_topic: str | None = None
    pose_topic: str | None = None
    tf: tuple[str, str] | None = None
    audio: str | None = None
    labels: str | None = None
    skip: tuple[str, ...] = ()
    time: str = "header"
    length_unit: str = "mm"  # CSV positions
    ros_length_unit: str = "m"  # ROS positions
    columns: dict[str, str] = field(default_factory=dict)
    start_ns: int | None = None
    audio_channel: int | None = None
    allow_partial: bool = False
    drop_nonfinite: bool = False
    strict_time: bool = True
    csv: CsvConventions | None = None
    csv_files: tuple[CsvFile, ...] = ()
    tool: str | None = None  # a tracker file's tool (name, port, ROM) as the pose

    def csv_for(self, path: str | Path) -> CsvConventions:
        """The CSV conventions of one input."""
        p = Path(path).resolve()
        for f in self.csv_files:
            if f.path.resolve() == p:
                return f.conventions
        if self.csv is not None:
            return self.csv
        return CsvConventions(tuple(self.columns.items()), length_unit=self.length_unit)

    def named(self, kind: str) -> str | None:
        return {"force": self.force_topic, "pose": self.pose_topic, "audio": self.audio,
                "labels": self.labels}[kind]


@dataclass
class IngestResult:
    session: Session
    warnings: list[str]
    chosen: dict[str, str]
    stats: dict[str, Any]
    #: samples of the streams written to the session file as they were read (those streams
    #: are None in ``session``: they are in the file)
    written: dict[str, int] = field(default_factory=dict)

    def counts(self) -> dict[str, int]:
        s = self.session
        out = {}
        if s.force is not None:
            out["force"] = int(s.force.t_ns.size)
        if s.pose is not None:
            out["pose"] = int(s.pose.t_ns.size)
        if s.audio is not None:
            out["audio"] = int(s.audio.samples.size)
        if s.labels is not None:
            out["labels"] = int(s.labels.t_ns.size)
        out.update(self.written)
        return {k: out[k] for k in STREAMS if k in out}


def _matches(c: Candidate, name: str) -> bool:
    return name in (c.name, c.name.lstrip("/"), Path(c.name).name) or c.name == f"/{name}"


def choose(opened: Opened, kind: str, opts: IngestOptions) -> Candidate | None:
    cands = opened.candidates(kind)
    if kind == "pose" and opts.tool is not None:
        return _tracker_tool(opened, opts.tool)
    name = opts.named(kind)
    if name is not None:
        hit = [c for c in cands if _matches(c, name)]
        if not hit:
            other = [f"{c.name} ({c.kind})" for r in opened.recordings for c in r.candidates()
                     if _matches(c, name)]
            topics = _all_topics(opened)
            if other:
                raise InputError(f"{_OPTION[kind]} {name}: that is a {other[0]} stream, not "
                                 f"{kind}; {kind} candidates: {_list(cands)}")
            raise InputError(f"{_OPTION[kind]} {name}: no such topic or file in the inputs; "
                             f"topics: {topics or 'none'}")
        return hit[0]
    if kind in opts.skip or (kind == "pose" and opts.tf is not None):
        return None
    if len(cands) > 1:
        if kind == "pose" and all(isinstance(c.recording, TrackerRecording) for c in cands):
            raise InputError(f"several tracked tools: {_list(cands)}; choose one with --tool NAME, or give "
                             "the tool in a reference's frame with --tf REFERENCE:TOOL")
        raise InputError(f"several {kind} candidates: {_list(cands)}; choose one with "
                         f"{_OPTION[kind]} NAME (or --skip {kind})")
    return cands[0] if cands else None


def _tracker_tool(opened: Opened, tool: str) -> Candidate:
    """The pose candidate of ``--tool``: a tool of the (one) tracker file in the inputs."""
    trackers = [r for r in opened.recordings if isinstance(r, TrackerRecording)]
    if not trackers:
        raise InputError(f"--tool {tool}: no tracker file (NDI CSV, PLUS metafile) in the inputs")
    if len(trackers) > 1:
        raise InputError(f"--tool {tool}: several tracker files ({', '.join(str(r.path) for r in trackers)}); "
                         "ingest one at a time")
    track = trackers[0].file.tool(tool)  # refuses an unknown name, listing the tools
    return next(c for c in trackers[0].candidates() if c.name == track.name)


def _tf_source(opened: Opened, tf: tuple[str, str]) -> Recording:
    """Where ``--tf PARENT:CHILD`` is looked up: a tracker file naming both tools, else the
    recording with a TFMessage topic."""
    trackers = [r for r in opened.recordings if isinstance(r, TrackerRecording)]
    ros = [r for r in opened.recordings if isinstance(r, RosRecording) and any(k == "tf" for k in r.kinds.values())]
    for r in trackers:
        names = {n for t in r.file.tools for n in (t.name, *t.aliases)}
        if (tf[0] in names and tf[1] in names) or not ros:
            return r  # a name it lacks is refused there, with its tools listed
    if not ros:
        raise InputError(f"--tf {tf[0]}:{tf[1]}: no TFMessage topic and no tracker file in the inputs")
    return ros[0]


def _list(cands: list[Candidate]) -> str:
    return "; ".join(c.label() for c in cands) or "none"


def _all_topics(opened: Opened) -> str:
    out: list[str] = []
    for r in opened.recordings:
        if isinstance(r, RosRecording):
            out.extend(f"{c.topic} ({c.msgtype})" for c in r.source.channels)
    return ", ".join(out)


def _audio_info_topic(rec: RosRecording, audio: str) -> str | None:
    infos = [t for t, k in rec.kinds.items() if k == "audio_info"]
    if len(infos) <= 1:
        return infos[0] if infos else None

    def shared(t: str) -> int:
        n = 0
        while n < min(len(t), len(audio)) and t[n] == audio[n]:
            n += 1
        return n

    return max(infos, key=shared)


def ingest(
    inputs: list[str | Path],
    opts: IngestOptions,
    advance: Callable[[int], None] = lambda n: None,
    on_total: Callable[[int], None] = lambda n: None,
) -> IngestResult:
    """Open every input, choose the streams, read them; nothing is written here."""
    return _open_and_ingest(inputs, opts, advance, on_total, None, AUDIO_BLOCK)


def ingest_to(
    path: str | Path,
    inputs: list[str | Path],
    opts: IngestOptions,
    provenance: Callable[[dict[str, str]], Provenance],
    advance: Callable[[int], None] = lambda n: None,
    on_total: Callable[[int], None] = lambda n: None,
    *,
    audio_block: int = AUDIO_BLOCK,
    chunk_bytes: int = CHUNK_BYTES,
) -> IngestResult:
    """:func:`ingest` into the session file ``path`` (written atomically: a refusal leaves
    nothing): the audio track and the force and pose topics of ROS recordings written block
    by block as they are read (those streams are None in the result's ``session``;
    ``written`` counts their samples; with ``strict_time`` off, force and pose are sorted
    in memory first). ``provenance(chosen)`` gives the file's provenance once the sources
    are chosen (before anything is read)."""

    def writer(chosen: dict[str, str]) -> SessionWriter:
        return SessionWriter(path, provenance(chosen), chunk_bytes=chunk_bytes)

    return _open_and_ingest(inputs, opts, advance, on_total, writer, audio_block)


def _open_and_ingest(
    inputs: list[str | Path],
    opts: IngestOptions,
    advance: Callable[[int], None],
    on_total: Callable[[int], None],
    writer: Callable[[dict[str, str]], SessionWriter] | None,
    audio_block: int,
) -> IngestResult:
    if not inputs:
        raise InputError("no input recordings given")
    if opts.tf is not None and opts.pose_topic is not None:
        raise InputError("give the pose as --pose-topic or as --tf PARENT:CHILD, not both")
    opened = Opened([])
    try:
        for p in inputs:
            opened.recordings.append(open_recording(p, csv=opts.csv_for(p), start_ns=opts.start_ns))
        return _ingest(inputs, opened, opts, advance, on_total, writer, audio_block)
    finally:
        for r in opened.recordings:
            r.close()


def _ingest(
    inputs: list[str | Path],
    opened: Opened,
    opts: IngestOptions,
    advance: Callable[[int], None],
    on_total: Callable[[int], None],
    writer: Callable[[dict[str, str]], SessionWriter] | None = None,
    audio_block: int = AUDIO_BLOCK,
) -> IngestResult:
    warnings = [w for r in opened.recordings for w in r.warnings]
    warnings += [f"{r.header.no_streams()}; the file is left out" for r in opened.recordings
                 if isinstance(r, CsvRecording) and not r.candidates()]
    if opts.tool is not None and (opts.tf is not None or opts.pose_topic is not None):
        raise InputError("give the pose as --tool, --pose-topic or --tf PARENT:CHILD, one of them")
    chosen = {k: choose(opened, k, opts) for k in STREAMS}
    tf_rec: Recording | None = None
    if opts.tf is not None:
        tf_rec = _tf_source(opened, opts.tf)
    elif chosen["pose"] is None and "pose" not in opts.skip:
        for r in opened.recordings:
            if isinstance(r, RosRecording) and any(k == "tf" for k in r.kinds.values()):
                warnings.append(f"{r.path}: no pose topic; to take the pose from tf pass "
                                "--tf PARENT:CHILD (see lmaps inspect for the frames)")
    empty = [r for r in opened.recordings if isinstance(r, CsvRecording) and not r.candidates()]
    if not any(chosen.values()) and tf_rec is None:
        if empty:  # say why, as inspect does
            raise FormatError(empty[0].header.no_streams())
        raise InputError("nothing to ingest: no force, pose, audio or label stream found in "
                         f"{', '.join(str(p) for p in inputs)}")

    names = {k: c.label() for k, c in chosen.items() if c is not None}
    if opts.tf is not None:
        assert tf_rec is not None
        names["pose"] = (f"tf {opts.tf[0]} -> {opts.tf[1]}" if isinstance(tf_rec, RosRecording)
                         else f"{tf_rec.path}: {opts.tf[1]} in {opts.tf[0]}'s frame")
    if writer is None:
        return _read(opened, opts, chosen, names, tf_rec, warnings, advance, on_total, None, audio_block)
    with writer(names) as out:  # the session file, written as the inputs are read
        return _read(opened, opts, chosen, names, tf_rec, warnings, advance, on_total, out, audio_block)


def _read(
    opened: Opened,
    opts: IngestOptions,
    chosen: dict[str, Candidate | None],
    names: dict[str, str],
    tf_rec: Recording | None,
    warnings: list[str],
    advance: Callable[[int], None],
    on_total: Callable[[int], None],
    out: SessionWriter | None,
    audio_block: int,
) -> IngestResult:
    from lmaps.formats.audio_file import read_audio, stream_audio
    from lmaps.formats.csv_log import read_csv, stream_csv
    from lmaps.formats.ros_streams import RosSelection, read_streams

    streams: dict[str, Any] = {}
    sources: dict[str, str] = {}
    stats: dict[str, Any] = {}
    written: dict[str, int] = {}
    total = 0
    for rec in opened.recordings:
        if isinstance(rec, RosRecording):
            mine = {k: c.name for k, c in chosen.items() if c is not None and c.recording is rec}
            if not mine and rec is not tf_rec:
                continue
            topics = rec.kinds
            tf_topics = tuple(t for t, k in topics.items() if k == "tf") if rec is tf_rec else ()
            total += sum(c.count for c in rec.source.channels
                         if c.topic in mine.values() or c.topic in tf_topics)
    on_total(total)
    for rec in opened.recordings:
        if isinstance(rec, RosRecording):
            mine = {k: c.name for k, c in chosen.items() if c is not None and c.recording is rec}
            if not mine and rec is not tf_rec:
                continue
            for topic in mine.values():
                ch = next(c for c in rec.source.channels if c.topic == topic)
                if ch.topic not in rec.decoders:
                    raise FormatError(f"{rec.path}: topic {topic} cannot be decoded "
                                      f"({rec.failed.get(topic, '')})")
            sel = RosSelection(
                force=mine.get("force"), pose=mine.get("pose"),
                tf=opts.tf if rec is tf_rec else None,
                tf_topics=tuple(t for t, k in rec.kinds.items() if k == "tf"),
                audio=mine.get("audio"),
                audio_info=_audio_info_topic(rec, mine["audio"]) if "audio" in mine else None,
                labels=mine.get("labels"), time=opts.time, length_unit=opts.ros_length_unit,
                audio_channel=opts.audio_channel, drop_nonfinite=opts.drop_nonfinite,
                strict_time=opts.strict_time)
            sink = out.audio() if out is not None and "audio" in mine else None
            columns: dict[str, LogColumns] | None = None
            if out is not None and opts.strict_time:  # --sort-time: sorted in memory first
                columns = {k: out.log_columns(k) for k in ("force", "pose") if k in mine}
            try:
                got = read_streams(rec.source, rec.decoders, sel, advance, sink, columns)
            except FormatError:  # rosbags stopped at damage: re-read with the stream reader
                if not rec.use_stream_reader():
                    raise
                got = read_streams(rec.source, rec.decoders, sel, advance, sink, columns)
            if sink is not None and got.audio_written is not None:
                sink.finish(*got.audio_written, got.sources["audio"])
                written["audio"], sources["audio"] = sink.count, got.sources["audio"]
            for k, n in got.written.items():
                written[k], sources[k] = n, got.sources[k]
            if rec.source.problems:
                if not opts.allow_partial:
                    raise FormatError(f"{rec.source.problems[0]}; pass --allow-partial to "
                                      "ingest what could be read")
                warnings.extend(rec.source.problems)
            warnings.extend(got.warnings)
            stats.update(got.stats)
            for k in STREAMS:
                if getattr(got, k) is not None:
                    streams[k] = getattr(got, k)
                    sources[k] = got.sources[k]
        elif isinstance(rec, TrackerRecording):
            c = chosen["pose"]
            if rec is not tf_rec and (c is None or c.recording is not rec):
                continue
            tracked, notes, desc = rec.pose(c.name if c is not None and c.recording is rec else None,
                                            opts.tf if rec is tf_rec else None)
            streams["pose"], sources["pose"] = tracked, desc
            warnings.extend(notes)
        elif isinstance(rec, CsvRecording):
            want = tuple(k for k, c in chosen.items() if c is not None and c.recording is rec)
            if not want:
                continue
            if out is not None:  # into the session's columns, a block of lines at a time
                cols = {k: out.log_columns(k) for k in want}
                got_csv = stream_csv(rec.path, dict(cols), conventions=opts.csv_for(rec.path),
                                  start_ns=opts.start_ns, drop_nonfinite=opts.drop_nonfinite,
                                  strict_time=opts.strict_time)
                warnings.extend(got_csv.warnings)
                for k, col in cols.items():
                    col.finish(got_csv.sources[k], ForceLog.frame_id if k == "force" else PoseLog.frame_id,
                               None if k == "force" else PoseLog.child_frame_id)
                    written[k], sources[k] = col.count, got_csv.sources[k]
                continue
            force, pose, srcs, warns = read_csv(
                rec.path, conventions=opts.csv_for(rec.path), start_ns=opts.start_ns,
                drop_nonfinite=opts.drop_nonfinite, strict_time=opts.strict_time, want=want)
            warnings.extend(warns)
            for k, log in (("force", force), ("pose", pose)):
                if log is not None:
                    streams[k], sources[k] = log, srcs[k]
        elif isinstance(rec, AudioRecording):
            c = chosen["audio"]
            if c is None or c.recording is not rec:
                continue
            alone = len(opened.recordings) == 1
            if out is None:
                audio, desc = read_audio(rec.path, start_ns=opts.start_ns, channel=opts.audio_channel,
                                         require_start=not alone, block=audio_block)
                streams["audio"] = audio
            else:
                sink = out.audio()
                rate, t0, desc = stream_audio(rec.path, sink, start_ns=opts.start_ns, channel=opts.audio_channel,
                                              require_start=not alone, block=audio_block)
                sink.finish(rate, t0, desc)
                written["audio"] = sink.count
            if "t0 = 0" in desc:
                warnings.append(f"{rec.path}: no start time found; t0 = 0 (pass --start)")
            sources["audio"] = desc
    session = Session(
        force=streams.get("force"), pose=streams.get("pose"), audio=streams.get("audio"),
        labels=streams.get("labels"), sources=tuple(sources.items()))
    if out is not None:  # the audio is in the file already; the other streams go now
        for kind, write in (("force", out.write_force), ("pose", out.write_pose), ("labels", out.write_labels)):
            log = streams.get(kind)
            if log is not None:
                write(log, sources[kind])
    return IngestResult(session, warnings, names, stats, written)


def recordings_of(inputs: list[str | Path], columns: dict[str, str] | None = None
                  ) -> list[Recording]:
    return [open_recording(p, columns=columns) for p in inputs]
