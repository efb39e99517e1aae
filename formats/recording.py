"""One entry point for every recording: ``open_recording(path)`` picks the reader.

The kind is judged by content first (magic bytes), then by suffix: MCAP (``\\x89MCAP``),
ROS 1 bag (``#ROSBAG V2.0``), a rosbag2 folder (``metadata.yaml``), WAV/FLAC (``RIFF``/
``RF64``/``fLaC``) and CSV (text with a header row). Every recording can

- ``summary()``: topics/streams, types, counts, rates, duration, gaps, frame ids (inspect);
- ``candidates()``: which streams (force, pose, tf, audio, labels) it could feed;

and :mod:`lmaps.formats.ingest` turns chosen candidates into a :class:`Session`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lmaps.errors import FormatError

if TYPE_CHECKING:
    from lmaps.formats.csv_conventions import CsvConventions
    from lmaps.types import ForceLog, PoseLog

KNOWN_ENCODINGS = ("cdr", "ros1", "json")


@dataclass(frozen=True)
class TopicSummary:
    """One topic (or CSV/WAV stream). Rates are from log times, in Hz: (min, median, max)."""

    topic: str
    msgtype: str
    encoding: str
    kind: str | None
    count: int
    start_ns: int | None = None
    end_ns: int | None = None
    rate_hz: tuple[float, float, float] | None = None
    gaps: int = 0
    max_gap_s: float = 0.0
    frame_ids: tuple[str, ...] = ()
    note: str = ""


@dataclass(frozen=True)
class RecordingSummary:
    path: str
    format: str
    topics: tuple[TopicSummary, ...]
    problems: tuple[str, ...] = ()
    start_ns: int | None = None
    end_ns: int | None = None
    length_ns: int | None = None  # the length when start and end are unknown (audio, no t0)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0 if self.length_ns is None else self.length_ns * 1e-9
        return (self.end_ns - self.start_ns) * 1e-9

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["duration_s"] = self.duration_s
        return d


def time_stats(t: np.ndarray, gap_factor: float = 5.0) -> dict[str, Any]:
    """Rates (min, median, max in Hz) and gaps (intervals over ``gap_factor`` x median)."""
    if t.size == 0:
        return {}
    t = np.sort(t)
    out: dict[str, Any] = {"start_ns": int(t[0]), "end_ns": int(t[-1])}
    dt = np.diff(t)
    dt = dt[dt > 0]
    if dt.size:
        med = float(np.median(dt))
        out["rate_hz"] = (1e9 / float(dt.max()), 1e9 / med, 1e9 / float(dt.min()))
        big = dt[dt > gap_factor * med]
        out["gaps"] = int(big.size)
        out["max_gap_s"] = float(big.max()) * 1e-9 if big.size else 0.0
    return out


@dataclass
class Candidate:
    kind: str  # force, pose, tf, audio, labels
    name: str  # topic, or the file for CSV/WAV streams
    recording: Recording
    detail: str = ""

    def label(self) -> str:
        where = f" in {self.recording.path}" if self.name != str(self.recording.path) else ""
        return f"{self.name}{where}{f' ({self.detail})' if self.detail else ''}"


class Recording:
    """Base of the three reader families."""

    format = "?"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.warnings: list[str] = []

    def summary(self) -> RecordingSummary:
        raise NotImplementedError

    def candidates(self) -> list[Candidate]:
        raise NotImplementedError

    def close(self) -> None:
        """Release open files (rosbags readers keep theirs open)."""

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RosRecording(Recording):
    """An MCAP file, rosbag2 folder or ROS 1 bag."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        from lmaps.formats.ros_messages import ChannelDecoder, build_stores, classify
        from lmaps.formats.ros_reader import open_source

        self.source = open_source(path)
        self.format = self.source.format
        self.stores, self.failed = build_stores(self.source.channels)
        self.kinds: dict[str, str | None] = {}
        self.decoders: dict[str, ChannelDecoder] = {}
        for ch in self.source.channels:
            if ch.encoding not in KNOWN_ENCODINGS:
                self.failed.setdefault(ch.topic, f"unknown message encoding {ch.encoding!r}")
            if ch.topic in self.failed:
                self.warnings.append(f"{path}: skipped topic {ch.topic} ({ch.msgtype or '?'}): "
                                     f"{self.failed[ch.topic]}")
                self.kinds[ch.topic] = None
                continue
            self.kinds[ch.topic] = classify(ch, self.stores[ch.topic])
            self.decoders[ch.topic] = ChannelDecoder(ch, self.stores[ch.topic])

    def close(self) -> None:
        close = getattr(self.source, "close", None)
        if close is not None:
            close()

    def candidates(self) -> list[Candidate]:
        out = []
        for ch in self.source.channels:
            kind = self.kinds.get(ch.topic)
            if kind in ("force", "pose", "tf", "audio", "label"):
                out.append(Candidate("labels" if kind == "label" else kind, ch.topic, self,
                                     f"{ch.msgtype}, {ch.count} msgs"))
        return out

    def use_stream_reader(self) -> bool:
        """Switch from rosbags to the salvaging MCAP stream reader, if this is MCAP."""
        from lmaps.formats.ros_reader import stream_fallback

        alt = stream_fallback(self.source)
        if alt is None:
            return False
        self.source = alt
        return True

    def summary(self, sample: int = 50) -> RecordingSummary:
        from lmaps.formats.ros_streams import _get_any, _has

        chans = self.source.channels
        while True:
            times: dict[str, list[int]] = {c.topic: [] for c in chans}
            samples: dict[str, list[Any]] = {c.topic: [] for c in chans}
            try:
                for topic, t, raw in self.source.messages([c.topic for c in chans]):
                    times[topic].append(t)
                    if topic in self.decoders and len(samples[topic]) < sample:
                        samples[topic].append(raw)
                break
            except FormatError:
                if not self.use_stream_reader():
                    raise
        topics = []
        for ch in chans:
            frames: list[str] = []
            note = self.failed.get(ch.topic, "")
            for raw in samples[ch.topic]:
                try:
                    msg = self.decoders[ch.topic].decode(raw)
                except Exception as err:  # report, never crash, in a summary
                    note = f"cannot decode: {type(err).__name__}: {err}"[:200]
                    break
                names = []
                if _has(msg, "transforms"):
                    names = [f"{_get_any(tr, 'header.frame_id')}->{_get_any(tr, 'child_frame_id')}"
                             for tr in _get_any(msg, "transforms")]
                elif _has(msg, "header"):
                    names = [str(_get_any(msg, "header.frame_id"))]
                    if _has(msg, "child_frame_id"):
                        names[0] += f"->{_get_any(msg, 'child_frame_id')}"
                frames.extend(n for n in names if n not in frames)
            stamps = np.asarray(times[ch.topic], dtype=np.int64)
            topics.append(TopicSummary(ch.topic, ch.msgtype, ch.encoding, self.kinds.get(ch.topic),
                                       int(stamps.size), frame_ids=tuple(frames), note=note,
                                       **time_stats(stamps)))
        starts = [x.start_ns for x in topics if x.start_ns is not None]
        ends = [x.end_ns for x in topics if x.end_ns is not None]
        return RecordingSummary(str(self.path), self.format, tuple(topics),
                                tuple(self.source.problems),
                                min(starts) if starts else None, max(ends) if ends else None)


class _Stamps:
    """A CSV stream's time stamps, block by block (``inspect`` needs no values)."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []

    def append(self, log: ForceLog | PoseLog) -> None:
        self.blocks.append(log.t_ns)

    def times(self) -> np.ndarray:
        return np.concatenate(self.blocks) if self.blocks else np.zeros(0, np.int64)


class CsvRecording(Recording):
    """A CSV log; ``conventions`` say how its columns read (names, units, orientation) and
    ``start_ns`` is the first time of a fixed-rate file."""

    format = "csv"

    def __init__(self, path: Path, columns: dict[str, str] | None = None, *,
                 conventions: CsvConventions | None = None, start_ns: int | None = None) -> None:
        super().__init__(path)
        from lmaps.formats.csv_conventions import CsvConventions
        from lmaps.formats.csv_log import read_header

        if conventions is None:
            conventions = CsvConventions(tuple((columns or {}).items()))
        self.conventions = conventions
        self.columns = conventions.mapping
        self.start_ns = start_ns
        self.header = read_header(path, conventions=conventions)

    def candidates(self) -> list[Candidate]:
        return [Candidate(s, str(self.path), self, "CSV") for s in self.header.streams()]

    def summary(self) -> RecordingSummary:
        from lmaps.formats.csv_log import stream_csv

        stamps = {k: _Stamps() for k in ("force", "pose")}  # the times alone, not the values
        got = stream_csv(self.path, dict(stamps), conventions=self.conventions, start_ns=self.start_ns)
        self.warnings.extend(got.warnings)
        topics = []
        for kind in got.sources:
            t = stamps[kind].times()
            topics.append(TopicSummary(kind, "csv columns", "csv", kind, int(t.size),
                                       note=", ".join(self.header.names), **time_stats(t)))
        starts = [x.start_ns for x in topics if x.start_ns is not None]
        ends = [x.end_ns for x in topics if x.end_ns is not None]
        return RecordingSummary(str(self.path), "csv", tuple(topics), (),
                                min(starts) if starts else None, max(ends) if ends else None)


class AudioRecording(Recording):
    def __init__(self, path: Path) -> None:
        super().__init__(path)
        from lmaps.formats.audio_file import audio_info

        self.info = audio_info(path)
        self.format = self.info.format.lower()

    def candidates(self) -> list[Candidate]:
        return [Candidate("audio", str(self.path), self,
                          f"{self.info.channels} ch, {self.info.sample_rate} Hz")]

    def summary(self) -> RecordingSummary:
        from lmaps.formats.audio_file import check_end, start_time

        i = self.info
        check_end(i)  # a truncated file is refused here as ingest refuses it
        t0, how = start_time(self.path)
        end = None if t0 is None else t0 + (i.frames * 1_000_000_000) // i.sample_rate
        rate = float(i.sample_rate)
        topic = TopicSummary(self.path.name, f"{i.format} {i.subtype}", "pcm", "audio", i.frames,
                             t0, end, (rate, rate, rate), frame_ids=(),
                             note=f"{i.channels} channel(s), {i.duration_s:.3f} s, t0 from {how}")
        return RecordingSummary(str(self.path), self.format, (topic,), (), t0, end,
                                length_ns=(i.frames * 1_000_000_000) // i.sample_rate)


def sniff(path: Path) -> str:
    """``ros``, ``audio``, ``tracker`` or ``csv``, by content first and suffix second."""
    from lmaps.formats.tracker_recording import sniff_tracker

    if path.is_dir():
        return "ros"
    with path.open("rb") as fh:
        head = fh.read(4096)
    if head.startswith((b"\x89MCAP", b"#ROSBAG")):
        return "ros"
    if sniff_tracker(path, head):
        return "tracker"
    head = head[:16]
    if head[:4] in (b"RIFF", b"RF64", b"fLaC") or head[:4] == b"OggS":
        return "audio"
    suffix = path.suffix.lower()
    if suffix in (".mcap", ".bag", ".db3"):
        if not head:
            raise FormatError(f"{path}: empty file, not a recording")
        return "ros"  # the reader reports the bad content
    if suffix in (".wav", ".flac", ".wave"):
        return "audio"
    if suffix in (".csv", ".txt", ".tsv") or (head and all(32 <= b < 127 or b in (9, 10, 13)
                                                          for b in head)):
        return "csv"
    raise FormatError(f"{path}: not a recording lmaps reads (MCAP, rosbag2 folder, ROS 1 bag, "
                      "CSV, WAV or FLAC, an NDI tracker CSV or a PLUS sequence metafile)")


def open_recording(
    path: str | Path,
    *,
    columns: dict[str, str] | None = None,
    csv: CsvConventions | None = None,
    start_ns: int | None = None,
) -> Recording:
    """Open any supported recording; raises FormatError naming the file and the problem.

    ``csv`` (or the plain ``columns`` mapping) says how a CSV file's columns read; ``start_ns``
    is the first time of a fixed-rate CSV (``--rate``) or of an NDI tracker export, whose
    frames are counted at the CSV conventions' rate (60 Hz when none is given).
    """
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file or folder")
    kind = sniff(path)
    if kind == "ros":
        return RosRecording(path)
    if kind == "audio":
        return AudioRecording(path)
    if kind == "tracker":
        from lmaps.formats.tracker_recording import TrackerRecording

        return TrackerRecording(path, csv.rate_hz if csv is not None else None, start_ns)
    return CsvRecording(path, columns, conventions=csv, start_ns=start_ns)


@dataclass
class Opened:
    """Several opened recordings and their combined candidates."""

    recordings: list[Recording] = field(default_factory=list)

    def candidates(self, kind: str) -> list[Candidate]:
        return [c for r in self.recordings for c in r.candidates() if c.kind == kind]
