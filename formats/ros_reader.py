"""Raw message sources: MCAP files, rosbag2 folders and ROS 1 bags, as (topic, time, bytes).

Two container readers sit behind one small interface:

- ``McapSource`` (the ``mcap`` library, streaming the file record by record): bare ``.mcap``
  files and the ``.mcap`` files of a rosbag2 folder that rosbags cannot open. It reads any
  profile and message encoding (``cdr``, ``ros1``, ``json``), and on a truncated or damaged
  file it keeps what precedes the damage (skipping a corrupt chunk when the stream around it
  is intact) and says what was lost in ``problems``.
- ``RosbagsSource`` (``rosbags``): rosbag2 folders (``metadata.yaml``; MCAP or SQLite
  storage, any compression mode) and ROS 1 ``.bag`` files.

Decoding is :mod:`lmaps.formats.ros_messages`' job; these classes only hand out bytes.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lmaps.errors import FormatError


def one_line(err: object, limit: int = 300) -> str:
    """An exception's text on one line (YAML and SQLite errors span several), shortened."""
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def normalise_type(name: str) -> str:
    """``geometry_msgs/WrenchStamped`` (ROS 1) -> ``geometry_msgs/msg/WrenchStamped``."""
    parts = [p for p in name.strip().split("/") if p]
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return "/".join(parts)


@dataclass(frozen=True)
class Channel:
    """One topic of a recording.

    encoding : ``cdr`` (ROS 2), ``ros1`` or ``json``
    msgdef_format : ``msg``, ``idl`` or ``""`` (no definition in the file)
    count : number of messages, or -1 when the container does not say without a scan
    """

    topic: str
    msgtype: str
    encoding: str
    msgdef: str
    msgdef_format: str
    count: int = -1


RawMessage = tuple[str, int, "bytes | memoryview"]  # topic, log time (ns), payload
MAGIC = b"\x89MCAP0\r\n"


def _parse_record(op: int, body: bytes) -> Any:
    """One MCAP record from its body (None for an opcode lmaps does not use); raises on a
    body that does not parse, or one with bytes left over that the record does not explain."""
    import io

    from mcap import records as r
    from mcap.data_stream import ReadDataStream

    kinds: dict[int, Any] = {0x01: r.Header, 0x02: r.Footer, 0x03: r.Schema, 0x04: r.Channel,
                             0x06: r.Chunk, 0x0F: r.DataEnd, 0x0B: r.Statistics}
    if op == 0x05:
        return r.Message.read(ReadDataStream(io.BytesIO(body)), len(body))
    kind = kinds.get(op)
    if kind is None:
        return None  # indexes, metadata, attachments: the stream reader does not need them
    stream = ReadDataStream(io.BytesIO(body))
    return kind.read(stream)


def summary_crc_ok(path: Path) -> bool:
    """False when the footer's summary CRC is set and does not match the summary section (a
    damaged summary: topic names, types or counts read from it could be wrong)."""
    import zlib

    size = path.stat().st_size
    tail = 9 + 20 + len(MAGIC)  # footer record, closing magic
    if size < len(MAGIC) + tail:
        return False
    with path.open("rb") as fh:
        fh.seek(size - tail)
        foot = fh.read(tail)
        if foot[0] != 0x02 or foot[-len(MAGIC):] != MAGIC:
            return False
        start = int.from_bytes(foot[9:17], "little")
        crc = int.from_bytes(foot[25:29], "little")
        if crc == 0:
            return start == 0 or len(MAGIC) <= start <= size - tail
        if not len(MAGIC) <= start <= size - tail:
            return False
        fh.seek(start)
        data = fh.read(size - tail - start + 9 + 16)  # summary records, footer up to its CRC
        return zlib.crc32(data) == crc


class McapSource:
    """An MCAP file read as a stream of records (no reliance on the summary section)."""

    def __init__(self, paths: list[Path], label: Path | None = None) -> None:
        self.paths = paths
        self.path = label or paths[0]
        self.problems: list[str] = []
        self.format = "mcap"
        self.channels: tuple[Channel, ...] = ()
        self._scan_channels()

    def _records(self, path: Path, problems: list[str] | None) -> Iterator[Any]:
        """Every record of one file; chunks broken up, damage noted in ``problems``.

        Records are framed here (opcode u8, length u64, body), each body checked to lie inside
        the file before it is read and parsed by the ``mcap`` library on its own: a truncated
        or damaged record stops the scan with one problem naming its byte offset, whatever
        the parser would have raised (struct.error, UnicodeDecodeError, ...).
        """
        from mcap.records import Chunk, DataEnd, Footer
        from mcap.stream_reader import breakup_chunk

        def note(text: str) -> None:
            if problems is not None:
                problems.append(f"{path}: {text}")

        size = path.stat().st_size
        pos = len(MAGIC)
        data_end = False
        n_chunk = 0
        with path.open("rb") as fh:
            fh.seek(pos)
            while True:
                lost = ("no message was lost (the damage is past the data section)" if data_end
                        else "messages from there on are lost")
                head = fh.read(9)
                if len(head) < 9:
                    what = "ends" if not head else "ends inside a record header"
                    note(f"truncated: the file {what} at byte {size} before the footer; {lost}")
                    return
                op, length = head[0], int.from_bytes(head[1:], "little")
                if length > size - pos - 9:
                    note(f"truncated or damaged: the record at byte {pos} (opcode 0x{op:02x}, "
                         f"{length} bytes) runs past the end of the file ({size} bytes); {lost}")
                    return
                body = fh.read(length)
                try:
                    record = _parse_record(op, body)
                except Exception as err:  # any parser error on a body of the stated length
                    note(f"damaged: the record at byte {pos} (opcode 0x{op:02x}) cannot be parsed "
                         f"({type(err).__name__}: {one_line(err)}); {lost}")
                    return
                pos += 9 + length
                if isinstance(record, Chunk):
                    n_chunk += 1
                    try:
                        inner = list(breakup_chunk(record, validate_crc=True))
                    except Exception as err:  # corrupt compression or CRC: skip this chunk
                        note(f"chunk {n_chunk} is corrupt ({type(err).__name__}: "
                             f"{one_line(err)}); its messages ({record.message_start_time} .. "
                             f"{record.message_end_time} ns) are lost")
                        continue
                    yield from inner
                    continue
                if isinstance(record, DataEnd):
                    data_end = True
                if record is not None and not data_end:  # the summary repeats the data's
                    yield record                           # channels: the data's are used
                if isinstance(record, Footer):
                    tail = fh.read(len(MAGIC) + 1)
                    if tail != MAGIC:
                        what = ("truncated: the closing magic bytes are cut off" if
                                MAGIC.startswith(tail) else
                                "damaged: no closing magic bytes after the footer")
                        note(f"{what} (byte {pos}); no message was lost")
                    return

    def _summary(self, path: Path) -> Any:
        """The file's summary section (schemas, channels, counts), or None if unusable: then
        the records are scanned (a summary that fails its CRC is noted as a problem)."""
        from mcap.reader import make_reader

        try:
            if not summary_crc_ok(path):
                if self._has_footer(path):
                    self.problems.append(f"{path}: damaged: the summary section fails its CRC; "
                                         "every record was scanned instead")
                return None
            with path.open("rb") as fh:
                summary = make_reader(fh).get_summary()
        except Exception:  # a damaged footer or summary: fall back to a scan
            return None
        if summary is None or summary.statistics is None:
            return None
        return summary

    @staticmethod
    def _has_footer(path: Path) -> bool:
        size = path.stat().st_size
        with path.open("rb") as fh:
            fh.seek(max(0, size - 37))
            tail = fh.read(37)
        return len(tail) == 37 and tail[0] == 0x02 and tail[-8:] == MAGIC

    def _scan_channels(self) -> None:
        """Schemas and channels, with message counts from the summary or from a scan."""
        from mcap.records import Channel as McChannel
        from mcap.records import Message, Schema

        for p in self.paths:
            if not p.is_file():
                raise FormatError(f"{p}: no such file")
            if p.stat().st_size == 0:
                raise FormatError(f"{p}: empty file, not an MCAP recording")
            with p.open("rb") as fh:
                if fh.read(8) != MAGIC:
                    raise FormatError(f"{p}: not an MCAP file (bad magic bytes)")
        schemas: dict[tuple[int, int], Any] = {}
        chans: dict[tuple[int, int], Any] = {}
        counts: dict[tuple[int, int], int] = {}
        for i, p in enumerate(self.paths):
            summary = self._summary(p)
            if summary is not None:
                schemas.update({(i, k): v for k, v in summary.schemas.items()})
                chans.update({(i, k): v for k, v in summary.channels.items()})
                counts.update({(i, k): v for k, v in
                               summary.statistics.channel_message_counts.items()})
                continue
            for rec in self._records(p, self.problems):
                if isinstance(rec, Message):
                    key = (i, rec.channel_id)
                    counts[key] = counts.get(key, 0) + 1
                elif isinstance(rec, Schema):
                    schemas[(i, rec.id)] = rec
                elif isinstance(rec, McChannel):
                    chans[(i, rec.id)] = rec
        if not chans and self.problems:  # nothing before the damage: a refusal, not a summary
            raise FormatError(f"{self.problems[-1]}, and no topic was read before it")
        by_topic: dict[str, Channel] = {}
        for key, c in chans.items():
            s = schemas.get((key[0], c.schema_id))
            enc = s.encoding if s is not None else ""
            fmt = {"ros2msg": "msg", "ros1msg": "msg", "ros2idl": "idl", "omgidl": "idl"}.get(
                enc, "")
            data = s.data.decode(errors="replace") if s is not None else ""
            prev = by_topic.get(c.topic)
            n = counts.get(key, 0) + (prev.count if prev else 0)
            by_topic[c.topic] = Channel(
                topic=c.topic,
                msgtype=normalise_type(s.name) if s is not None and s.name else "",
                encoding=c.message_encoding.lower(),
                msgdef=data,
                msgdef_format=fmt,
                count=n,
            )
        self.channels = tuple(by_topic.values())

    def messages(self, topics: Collection[str]) -> Iterator[RawMessage]:
        """Messages of the given topics in file order; damage is not reported twice."""
        from mcap.records import Channel as McChannel
        from mcap.records import Message

        wanted = set(topics)
        for p in self.paths:
            ids: dict[int, str] = {}
            problems: list[str] = []
            for rec in self._records(p, problems):
                if isinstance(rec, Message):
                    topic = ids.get(rec.channel_id)
                    if topic is not None:
                        yield topic, rec.log_time, rec.data
                elif isinstance(rec, McChannel) and rec.topic in wanted:
                    ids[rec.id] = rec.topic
            self.problems.extend(x for x in problems if x not in self.problems)


class RosbagsSource:
    """A rosbag2 folder or ROS 1 bag, through rosbags' readers."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.problems: list[str] = []
        self.format = ("rosbag1" if path.suffix == ".bag" else
                       "mcap" if path.suffix == ".mcap" else "rosbag2")
        self._reader = self._open()
        self.channels = tuple(
            Channel(
                topic=c.topic,
                msgtype=normalise_type(c.msgtype),
                encoding="ros1" if self.format == "rosbag1" else "cdr",
                msgdef=c.msgdef.data,
                msgdef_format={1: "msg", 2: "idl"}.get(c.msgdef.format.value, ""),
                count=c.msgcount,
            )
            for c in self._reader.connections
        )

    def _open(self) -> Any:
        from rosbags.rosbag1 import Reader as Reader1
        from rosbags.rosbag1 import ReaderError as Error1
        from rosbags.rosbag2 import Reader as Reader2
        from rosbags.rosbag2 import ReaderError as Error2

        if self.path.is_file() and self.path.stat().st_size == 0:
            raise FormatError(f"{self.path}: empty file, not a recording")
        try:
            if self.path.is_file() and self.format != "rosbag1":
                with self.path.open("rb") as fh:
                    if fh.read(8) != b"\x89MCAP0\r\n":
                        raise FormatError(f"{self.path}: not an MCAP file (bad magic bytes)")
            reader = Reader1(self.path) if self.format == "rosbag1" else Reader2(self.path)
            reader.open()
        except (Error1, Error2, KeyError, ValueError, OSError) as err:
            raise FormatError(f"{self.path}: cannot read {self.format} ({one_line(err)})") from err
        except Exception as err:  # rosbags raises a few bare exceptions on damaged files
            raise FormatError(f"{self.path}: cannot read {self.format} "
                              f"({type(err).__name__}: {one_line(err)})") from err
        return reader

    def messages(self, topics: Collection[str]) -> Iterator[RawMessage]:
        conns = [c for c in self._reader.connections if c.topic in set(topics)]
        if not conns:
            return
        try:
            for conn, t, data in self._reader.messages(connections=conns):
                yield conn.topic, t, data
        except Exception as err:
            raise FormatError(f"{self.path}: damaged recording while reading messages "
                              f"({type(err).__name__}: {one_line(err)})") from err

    def close(self) -> None:
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()


Source = McapSource | RosbagsSource


def open_source(path: Path) -> Source:
    """Pick the container reader for a path (``.mcap`` file, rosbag2 folder, ``.bag``)."""
    if path.is_dir():
        meta = path / "metadata.yaml"
        if not meta.is_file():
            raise FormatError(f"{path}: a folder without metadata.yaml is not a rosbag2 bag")
        try:
            damaged = [p for p in _folder_mcaps(path, meta) if not summary_crc_ok(p)]
            if damaged:  # rosbags would trust a damaged summary (or fail on a missing one)
                raise FormatError(f"{damaged[0]}: no intact summary section")
            return RosbagsSource(path)
        except FormatError as err:
            mcaps = _folder_mcaps(path, meta)
            if not mcaps:
                raise
            source = McapSource(mcaps, label=path)
            source.format = "rosbag2"
            source.problems.insert(0, f"{path}: rosbags could not open it ({err}); "
                                      "read its MCAP files directly")
            return source
    if path.suffix == ".bag":
        return RosbagsSource(path)
    if path.is_file() and not summary_crc_ok(path):  # truncated, or a damaged summary
        return McapSource([path])
    try:  # rosbags reads ROS 2 MCAP fastest; the stream reader handles everything else
        return RosbagsSource(path)
    except FormatError:
        return McapSource([path])


def stream_fallback(source: Source) -> Source | None:
    """A McapSource for a recording that rosbags opened but failed to read to the end."""
    if not isinstance(source, RosbagsSource) or source.format == "rosbag1":
        return None
    path = source.path
    mcaps = _folder_mcaps(path, path / "metadata.yaml") if path.is_dir() else [path]
    if not mcaps or any(p.suffix != ".mcap" for p in mcaps):
        return None
    source.close()
    out = McapSource(mcaps, label=path)
    out.format = source.format
    return out


def _folder_mcaps(folder: Path, meta: Path) -> list[Path]:
    """The MCAP files a rosbag2 metadata.yaml lists (or all, if it cannot be parsed)."""
    try:
        from ruamel.yaml import YAML

        doc = YAML(typ="safe").load(meta.read_text())
        info = doc["rosbag2_bagfile_information"]
        names = [folder / n for n in info.get("relative_file_paths", [])]
        return [p for p in names if p.suffix == ".mcap" and p.is_file()]
    except Exception:
        return sorted(folder.glob("*.mcap"))


def decode_json(payload: bytes | memoryview) -> Any:
    return json.loads(bytes(payload))
