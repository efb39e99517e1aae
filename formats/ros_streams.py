"""Turning chosen topics of a ROS recording into lmaps logs, in one streaming pass.

Raw payloads are buffered per topic in blocks of ``BLOCK`` messages and decoded block by
block (the numpy fast path where the layout allows), so memory holds one block of raw bytes
plus the decoded columns; or, given the session file's columns (``lmaps ingest``), each
block is checked, converted and written as it is decoded (:class:`_NumericStream`), so
memory holds one block. Positions are converted from the recording's length unit (ROS:
metres) to millimetres. Audio messages are converted as they are read and handed to an
:class:`~lmaps.formats.session.AudioSink` (in memory, or the session file being written), so
an audio topic costs one message, not the track (messages that arrive before the AudioInfo
they need wait for it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._tidy import TidyStream, tidy
from lmaps.formats.ros_messages import (
    _POSE,
    _WRENCH,
    ChannelDecoder,
    stamp_columns,
    stamps_ns,
)
from lmaps.formats.ros_reader import Channel, Source, one_line
from lmaps.formats.session import AudioBuffer, AudioSink, LogColumns
from lmaps.formats.tf_tree import TfTree
from lmaps.transforms import normalise_quaternions
from lmaps.types import AudioLog, ForceLog, LabelLog, PoseLog

BLOCK = 65_536
_SCALE = {"m": 1000.0, "mm": 1.0}
_PCM = {"S16LE": "<i2", "S32LE": "<i4", "F32LE": "<f4", "U8": "u1", "S8": "i1",
        "S24LE": None}
_FULL = {"<i2": 32768.0, "<i4": 2.0**31, "<f4": 1.0, "u1": 128.0, "i1": 128.0,
         "float32": 1.0, "int32": 2.0**31, "int16": 32768.0, "int8": 128.0, "uint8": 128.0}


@dataclass(frozen=True)
class RosSelection:
    """Which topics feed which stream, and how to read them."""

    force: str | None = None
    pose: str | None = None
    tf: tuple[str, str] | None = None
    tf_topics: tuple[str, ...] = ()
    audio: str | None = None
    audio_info: str | None = None
    labels: str | None = None
    time: str = "header"  # or "log"
    length_unit: str = "m"
    audio_channel: int | None = None
    drop_nonfinite: bool = False
    strict_time: bool = True


@dataclass
class RosStreams:
    force: ForceLog | None = None
    pose: PoseLog | None = None
    audio: AudioLog | None = None
    labels: LabelLog | None = None
    sources: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    #: (sample rate, t0_ns) of an audio track given to the caller's sink (``audio`` is None)
    audio_written: tuple[int, int] | None = None
    #: samples of the force / pose streams written to the caller's columns (their logs None)
    written: dict[str, int] = field(default_factory=dict)


class _Numeric:
    """Accumulates (t, columns) blocks of a force or pose topic."""

    def __init__(self, dec: ChannelDecoder, kind: str, time: str) -> None:
        self.dec, self.kind, self.time = dec, kind, time
        self.t: list[np.ndarray] = []
        self.lt: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.names: list[str] | None = None
        self.frame_id = ""
        self.child_frame_id = ""
        self.stream: _NumericStream | None = None  # set: blocks go to the session file

    def push(self, t: np.ndarray, lt: np.ndarray, v: np.ndarray) -> None:
        """One block of stamps, log times and values: kept, or converted and written."""
        if self.stream is not None:
            self.stream.push(t, lt, v)
            return
        self.t.append(t)
        self.lt.append(lt)
        self.v.append(v)

    def restart(self) -> None:
        """Forget every block (a reader starting over)."""
        self.t, self.lt, self.v = [], [], []
        self.names = None
        self.mcap_fast_messages = 0
        if self.stream is not None:
            self.stream.restart()

    def _resolve(self, raw: bytes | memoryview) -> list[str]:
        sample = self.dec.decode(raw)
        if self.kind == "force":
            path = self.dec.resolve(sample, _WRENCH, ("force", "torque"))
            if path is None:
                raise InputError(f"topic {self.dec.channel.topic}: no Wrench in the message")
            pre = f"{path}." if path else ""
            cols = [f"{pre}{a}.{c}" for a in ("force", "torque") for c in "xyz"]
        else:
            path = self.dec.resolve(sample, _POSE, ("position", "orientation"))
            if path is None:
                path = self.dec.resolve(sample, _POSE, ("translation", "rotation"))
            if path is None:
                raise InputError(f"topic {self.dec.channel.topic}: no Pose or Transform")
            pre = f"{path}." if path else ""
            sub = _get_any(sample, path)
            tr, rot = (("translation", "rotation") if _has(sub, "translation")
                       else ("position", "orientation"))
            cols = [f"{pre}{tr}.{c}" for c in "xyz"] + [f"{pre}{rot}.{c}" for c in "xyzw"]
            if _has(sample, "child_frame_id"):
                self.child_frame_id = str(_get_any(sample, "child_frame_id"))
        header = self.dec.header_path(sample)
        if header is not None:
            self.frame_id = str(_get_any(sample, f"{header}.frame_id" if header else "frame_id"))
        self.has_header = header is not None
        return cols + stamp_columns(header)

    def add(self, log_t: list[int], raws: list[bytes | memoryview]) -> None:
        if self.names is None:
            self.names = self._resolve(raws[0])
        cols = self.dec.columns(raws, self.names)
        n_val = 6 if self.kind == "force" else 7
        if self.time == "header" and self.has_header:
            t = stamps_ns(cols[:, n_val:n_val + 2])
        else:
            t = np.asarray(log_t, dtype=np.int64)
        self.push(t, np.asarray(log_t, dtype=np.int64), cols[:, :n_val])


class _NumericStream:
    """A force or pose topic tidied, converted and written block by block into the session
    file's columns: the numbers, warnings and refusals of doing it to the whole stream
    (stamps all zero: log times, decided once a non-zero stamp or the end is seen)."""

    def __init__(self, acc: _Numeric, sink: LogColumns, what: str, sel: RosSelection) -> None:
        self.acc, self.sink, self.what = acc, sink, what
        self.scale = _SCALE[sel.length_unit]
        self.drop = sel.drop_nonfinite
        self.header = sel.time == "header"
        self.restart()

    def restart(self) -> None:
        self.sink.restart()
        self.tidy = TidyStream(self.what, self.drop)
        self.zeros: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # blocks while every stamp is 0
        self.stamped = False
        self.bad_quat: tuple[int, float] | None = None

    def push(self, t: np.ndarray, lt: np.ndarray, v: np.ndarray) -> None:
        if self.header and self.acc.has_header and not self.stamped:
            self.zeros.append((t, lt, v))
            if not t.any():
                return
            self.stamped = True
            held, self.zeros = self.zeros, []
            for t0, _, v0 in held:
                self._write(t0, v0)
            return
        self._write(t, v)

    def _write(self, t: np.ndarray, v: np.ndarray) -> None:
        finite = self.tidy.check(t, v)
        if self.tidy.refused or self.bad_quat is not None:
            return
        t, v = self.tidy.emit(t, v, finite)
        if not t.size:
            return
        if self.acc.kind == "force":
            self.sink.append(ForceLog(t, v[:, :3].copy(), v[:, 3:].copy()))
            return
        q = np.asarray(v[:, 3:], dtype=np.float64)
        norm = np.linalg.norm(q, axis=1)
        bad = np.flatnonzero(~(np.abs(norm - 1.0) <= 1e-2))
        if bad.size:  # normalise_quaternions' refusal, numbered over the whole stream
            self.bad_quat = (self.sink.count + int(bad[0]), float(norm[bad[0]]))
            return
        self.sink.append(PoseLog(t, v[:, :3] * self.scale, normalise_quaternions(q)))

    def finish(self, warnings: list[str]) -> int:
        """The checks of the whole stream, once it is read; the samples written."""
        if self.zeros:  # every stamp was zero
            warnings.append(f"{self.what}: header stamps are all zero; using log times")
            held, self.zeros = self.zeros, []
            for _, lt, v in held:
                self._write(lt, v)
        self.tidy.finish(warnings)
        if self.bad_quat is not None:
            i, n = self.bad_quat
            raise InputError(f"{self.what}: quaternion {i} has norm {n:.6g}; expected a unit quaternion "
                             "in x, y, z, w order")
        return self.sink.count


def _has(obj: Any, name: str) -> bool:
    return name in obj if isinstance(obj, dict) else hasattr(obj, name)


def _get_any(obj: Any, path: str) -> Any:
    for part in path.split(".") if path else ():
        obj = obj[part] if isinstance(obj, dict) else getattr(obj, part)
    return obj


def _stamp(msg: Any, log_t: int, time: str) -> int:
    if time == "header" and _has(msg, "header"):
        st = _get_any(msg, "header.stamp")
        sec = _get_any(st, "sec")
        nsec: Any = st.get("nanosec", st.get("nsec", 0)) if isinstance(st, dict) else st.nanosec
        return int(sec) * 1_000_000_000 + int(nsec)
    return int(log_t)


def read_streams(
    source: Source,
    decoders: dict[str, ChannelDecoder],
    sel: RosSelection,
    advance: Callable[[int], None] = lambda n: None,
    audio_sink: AudioSink | None = None,
    log_columns: dict[str, LogColumns] | None = None,
) -> RosStreams:
    """Read the selected topics of ``source`` in one pass. The audio track goes to
    ``audio_sink`` (emptied first: a re-read starts over) when one is given, and the result
    then holds its rate and start (``audio_written``) instead of the samples; likewise the
    force and pose topics to ``log_columns`` (by stream; time order strict), block by block
    as they are read (``written``: their sample counts; their logs None)."""
    out = RosStreams()
    where = str(source.path)
    if audio_sink is not None:
        audio_sink.restart()
    audio = _AudioTopic(f"{where} topic {sel.audio}", sel, audio_sink or AudioBuffer()) if sel.audio else None
    numeric: dict[str, _Numeric] = {}
    if sel.force:
        numeric[sel.force] = _Numeric(decoders[sel.force], "force", sel.time)
    if sel.pose:
        numeric[sel.pose] = _Numeric(decoders[sel.pose], "pose", sel.time)
    for topic, acc in numeric.items():
        if log_columns is not None and acc.kind in log_columns:
            if not sel.strict_time:
                raise ValueError("streams are written as they are read in strict time order only")
            acc.stream = _NumericStream(acc, log_columns[acc.kind], f"{where} topic {topic}", sel)
    tf = TfTree() if sel.tf else None
    labels: list[tuple[int, str]] = []
    topics = {t for t in (*numeric, sel.audio, sel.audio_info, sel.labels) if t}
    if tf is not None:
        topics.update(sel.tf_topics)
    buf: dict[str, tuple[list[int], list[bytes | memoryview]]] = {t: ([], []) for t in numeric}

    def flush(topic: str) -> None:
        lt, raws = buf[topic]
        if raws:
            numeric[topic].add(lt, raws)
            advance(len(raws))
            buf[topic] = ([], [])

    try:
        if numeric:  # fixed-layout topics of a bare MCAP file: the chunk reader, if it can
            from lmaps.formats.mcap_fast import read_numeric

            topics -= read_numeric(source, numeric, advance)
        for topic, log_t, raw in source.messages(topics) if topics else ():
            if topic in numeric:
                b = buf[topic]
                b[0].append(log_t)
                b[1].append(raw)
                if len(b[1]) >= BLOCK:
                    flush(topic)
                continue
            msg = decoders[topic].decode(raw)
            advance(1)
            if tf is not None and topic in sel.tf_topics:
                static = "static" in topic
                for tr in _get_any(msg, "transforms"):
                    v, r = _get_any(tr, "transform.translation"), _get_any(tr, "transform.rotation")
                    tf.add(str(_get_any(tr, "header.frame_id")), str(_get_any(tr, "child_frame_id")),
                           _stamp(tr, log_t, sel.time),
                           tuple(float(_get_any(v, c)) for c in "xyz"),  # type: ignore[arg-type]
                           tuple(float(_get_any(r, c)) for c in "xyzw"),  # type: ignore[arg-type]
                           static)
            if audio is not None and topic == sel.audio:
                audio.add(_stamp(msg, log_t, sel.time), msg)
            elif audio is not None and topic == sel.audio_info:
                audio.add_info(msg)
            elif topic == sel.labels:
                labels.append((_stamp(msg, log_t, sel.time), str(_get_any(msg, "data"))))
        for topic in numeric:
            flush(topic)
    except (InputError, FormatError) as err:
        raise type(err)(f"{where}: {err}") from err
    except Exception as err:  # rosbags' deserialisers raise plain errors on bad payloads
        raise FormatError(f"{where}: cannot decode messages ({type(err).__name__}: {one_line(err)})") \
            from err

    scale = _SCALE[sel.length_unit]
    for topic, acc in numeric.items():
        ch = decoders[topic].channel
        what = f"{where} topic {topic}"
        if acc.stream is not None:  # written as it was read: the checks of the whole stream
            count = acc.stream.finish(out.warnings)
            timing = "header stamps" if sel.time == "header" and acc.has_header else "log times"
            desc = f"{where} topic {topic} ({ch.msgtype}, {ch.encoding}, {timing})"
            out.stats[topic] = {"fast_blocks": acc.dec.fast_blocks,
                                "slow_messages": acc.dec.slow_messages,
                                "mcap_fast_messages": getattr(acc, "mcap_fast_messages", 0)}
            if acc.kind == "force":
                acc.stream.sink.finish(desc, acc.frame_id or "sensor")
            else:
                desc += _unit_note(sel.length_unit)
                acc.stream.sink.finish(desc, acc.frame_id or "base", acc.child_frame_id or "flange")
            out.written[acc.kind] = count
            out.sources[acc.kind] = desc
            continue
        t = _join(acc.t, np.zeros(0, np.int64))
        v = _join(acc.v, np.zeros((0, 7 if acc.kind == "pose" else 6)))
        if t.size and sel.time == "header" and acc.has_header and not t.any():
            out.warnings.append(f"{what}: header stamps are all zero; using log times")
            t = _join(acc.lt, t)
        acc.t, acc.lt, acc.v = [], [], []  # the blocks are joined: let them go
        t, v = tidy(what, t, v, out.warnings, drop_nonfinite=sel.drop_nonfinite,
                    strict_time=sel.strict_time)
        timing = "header stamps" if sel.time == "header" and acc.has_header else "log times"
        desc = f"{where} topic {topic} ({ch.msgtype}, {ch.encoding}, {timing})"
        out.stats[topic] = {"fast_blocks": acc.dec.fast_blocks,
                            "slow_messages": acc.dec.slow_messages,
                            "mcap_fast_messages": getattr(acc, "mcap_fast_messages", 0)}
        if acc.kind == "force":
            out.force = ForceLog(t, v[:, :3].copy(), v[:, 3:].copy(), frame_id=acc.frame_id or "sensor")
            out.sources["force"] = desc
        else:
            q = _quats(v[:, 3:], what)
            out.pose = PoseLog(t, v[:, :3] * scale, q, frame_id=acc.frame_id or "base",
                               child_frame_id=acc.child_frame_id or "flange")
            out.sources["pose"] = desc + _unit_note(sel.length_unit)
    if tf is not None and sel.tf:
        out.warnings.extend(f"{where}: {c}" for c in tf.conflicts)
        try:
            t, p, q = tf.lookup(*sel.tf)
        except InputError as err:
            raise InputError(f"{where}: {err}") from err
        t, v = tidy(f"{where} tf {sel.tf[0]}->{sel.tf[1]}", t, np.hstack([p, q]), out.warnings,
                    drop_nonfinite=sel.drop_nonfinite, strict_time=sel.strict_time)
        out.pose = PoseLog(t, v[:, :3] * scale, _quats(v[:, 3:], where), frame_id=sel.tf[0],
                           child_frame_id=sel.tf[1])
        out.sources["pose"] = (f"{where} tf {sel.tf[0]} -> {sel.tf[1]} from "
                               f"{', '.join(sel.tf_topics)}" + _unit_note(sel.length_unit))
    if audio is not None and sel.audio:
        rate, t0 = audio.finish(out.warnings)
        if audio_sink is None:
            assert isinstance(audio.sink, AudioBuffer)
            out.audio = audio.sink.log(rate, t0)
        else:
            out.audio_written = (rate, t0)
        ch = decoders[sel.audio].channel
        out.sources["audio"] = f"{where} topic {sel.audio} ({ch.msgtype}, {ch.encoding})"
    if sel.labels:
        t = np.array([x[0] for x in labels], dtype=np.int64)
        names: list[str] = []
        for _, s in labels:
            if s not in names:
                names.append(s)
        codes = np.array([names.index(s) for _, s in labels], dtype=np.int16)
        if t.size > 1 and np.any(np.diff(t) < 0):
            if sel.strict_time:
                i = int(np.flatnonzero(np.diff(t) < 0)[0])
                raise InputError(f"{where} topic {sel.labels}: label stamps go backwards at message {i + 1}; "
                                 "pass --sort-time to sort them")
            order = np.argsort(t, kind="stable")
            t, codes = t[order], codes[order]
            out.warnings.append(f"{where} topic {sel.labels}: label stamps sorted by time")
        out.labels = LabelLog(t, codes, tuple(names))
        out.sources["labels"] = f"{where} topic {sel.labels} (std_msgs String)"
    return out


def _join(parts: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
    """The blocks as one array (a single block as it is: no copy of a whole stream)."""
    if not parts:
        return empty
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _unit_note(unit: str) -> str:
    return ", positions converted m -> mm (x1000)" if unit == "m" else ", positions in mm"


def _quats(q: np.ndarray, what: str) -> np.ndarray:
    try:
        return normalise_quaternions(q)
    except InputError as err:
        raise InputError(f"{what}: {err}") from err


class _AudioTopic:
    """An audio topic converted message by message into a sink: the numbers, checks and
    warnings of converting the whole track at once. Messages that need an AudioInfo before
    one has been read wait for it (in order); ``finish`` converts any still waiting."""

    def __init__(self, what: str, sel: RosSelection, sink: AudioSink) -> None:
        self.what, self.sel, self.sink = what, sel, sink
        self.info: list[Any] = []
        self.pending: list[Any] = []
        self.first_t: int | None = None
        self.last_t = 0
        self.rate = self.channels = 0
        self.carry = np.zeros(0, np.float32)  # interleaved samples short of a whole frame
        self.last_block = 0  # samples (all channels) of the last message holding any
        self.finite = True

    def add(self, t_ns: int, msg: Any) -> None:
        if self.first_t is None:
            self.first_t = t_ns
        self.last_t = t_ns
        if self.pending or (not self.info and self._needs_info(msg)):
            self.pending.append(msg)
        else:
            self._convert(msg)

    def add_info(self, msg: Any) -> None:
        self.info.append(msg)
        if len(self.info) == 1:
            self._drain()

    def _drain(self) -> None:
        waiting, self.pending = self.pending, []
        for msg in waiting:
            self._convert(msg)

    @staticmethod
    def _holder(msg: Any) -> tuple[Any, Any]:
        holder = _get_any(msg, "audio") if _has(msg, "audio") else msg
        inline = None
        if _has(holder, "audio_data"):
            inline = _get_any(holder, "info") if _has(holder, "info") else None
            holder = _get_any(holder, "audio_data")
        return holder, inline

    def _needs_info(self, msg: Any) -> bool:
        holder, inline = self._holder(msg)
        return _has(holder, "data") or inline is None

    def _convert(self, msg: Any) -> None:
        what, info = self.what, self.info
        holder, inline = self._holder(msg)
        if _has(holder, "data"):  # classic layout: bytes described by an AudioInfo topic
            if not info:
                raise InputError(f"{what}: raw audio bytes without an AudioInfo topic "
                                 f"(looked for {self.sel.audio_info or 'none found'})")
            fmt = str(_get_any(info[0], "sample_format")).upper()
            coding = str(_get_any(info[0], "coding_format")).lower()
            if coding not in ("wave", "raw", "pcm", ""):
                raise InputError(f"{what}: coding format {coding!r} is not raw PCM")
            dt = _PCM.get(fmt)
            if dt is None:
                raise InputError(f"{what}: unsupported sample format {fmt!r}")
            self.rate = int(_get_any(info[0], "sample_rate"))
            self.channels = int(_get_any(info[0], "channels"))
            data = np.frombuffer(bytes(np.asarray(_get_any(holder, "data"), np.uint8)), dt)
            scale = _FULL[dt]
        else:  # the fork's typed arrays
            arrays = [(k, np.asarray(_get_any(holder, f"{k}_data")))
                      for k in ("float32", "int32", "int16", "int8", "uint8")
                      if _has(holder, f"{k}_data")]
            full = [(k, a) for k, a in arrays if a.size]
            if not arrays:
                raise InputError(f"{what}: no audio data field in the message")
            if not full:
                return
            k, data = full[0]
            scale = _FULL[k]
            if inline is not None:
                self.rate, self.channels = int(_get_any(inline, "rate")), int(_get_any(inline, "channels"))
            elif info:
                self.rate = int(_get_any(info[0], "sample_rate"))
                self.channels = int(_get_any(info[0], "channels"))
        x = data.astype(np.float32)
        if data.dtype == np.uint8:
            x -= 128.0
        x = x / np.float32(scale)
        self.last_block = x.size
        channels = max(self.channels, 1)
        if channels > 1:
            if self.rate <= 0:
                raise InputError(f"{what}: no sample rate (no AudioInfo and no inline info)")
            if self.sel.audio_channel is None:
                raise InputError(f"{what}: {channels} audio channels; choose one with "
                                 "--audio-channel K (0-based)")
            if self.carry.size:
                x = np.concatenate([self.carry, x])
            whole = x.size // channels * channels
            self.carry = x[whole:].copy()
            x = x[:whole].reshape(-1, channels)[:, self.sel.audio_channel].copy()
        self.finite = self.finite and bool(np.isfinite(x).all())
        self.sink.append(x)

    def finish(self, warnings: list[str]) -> tuple[int, int]:
        """(sample rate, t0_ns) once every message is read; the checks of the whole track."""
        what = self.what
        if self.first_t is None:
            raise InputError(f"{what}: no audio messages")
        self._drain()
        if self.rate <= 0:
            raise InputError(f"{what}: no sample rate (no AudioInfo and no inline info)")
        channels = max(self.channels, 1)
        if channels > 1 and self.sel.audio_channel is None:
            raise InputError(f"{what}: {channels} audio channels; choose one with "
                             "--audio-channel K (0-based)")
        if self.carry.size:
            raise InputError(f"{what}: the samples are not a whole number of {channels}-channel frames")
        span = (self.last_t - self.first_t) * 1e-9
        counted = (self.sink.count - self.last_block // channels) / self.rate
        if span > 0 and abs(span - counted) > 0.05:
            warnings.append(f"{what}: message stamps span {span:.3f} s but the samples before the "
                            f"last message last {counted:.3f} s (dropped messages?)")
        if not self.finite:
            raise InputError(f"{what}: NaN or inf in audio samples")
        return self.rate, int(self.first_t)


def tf_topics(channels: tuple[Channel, ...], kinds: dict[str, str | None]) -> tuple[str, ...]:
    return tuple(c.topic for c in channels if kinds.get(c.topic) == "tf")
