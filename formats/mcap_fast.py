"""A fast MCAP reader for fixed-layout ROS 2 messages: chunk by chunk, numba record scan.

rosbags and the ``mcap`` library parse MCAP records in pure Python (~3x10^5 records/s on
the development machine); for fixed-layout messages (``WrenchStamped``, ``PoseStamped``,
...) that is most of an ingest. This module reads a bare ``.mcap`` file's summary (chunk
indexes, channels, statistics) through the ``mcap`` library and then, chunk by chunk:

1. reads the chunk record, checks its header against the chunk index, decompresses it
   (``zstd`` through ``zstandard``, ``lz4`` through ``lz4.frame``, or none) and checks the
   CRC when the writer set one;
2. walks the decompressed records with a numba kernel (opcode u8, length u64 LE, body) and
   collects channel id, log time, payload offset and length of every Message record of the
   wanted channels into preallocated arrays;
3. per wanted channel, gathers the payloads (all of one length) into an (n, size) byte
   matrix, checks the bytes that must be constant (CDR header, string fields such as
   ``frame_id``) against the layout's sample, and views the matrix as the numpy structured
   layout of :func:`lmaps.formats.ros_messages.compute_layout` to copy the named fields out.

Memory is the output columns (sized from the summary's message counts) plus one chunk; or,
with ``on_rows`` (``lmaps ingest`` writing the session as it reads), one chunk: each chunk's
rows are handed over as they are decoded instead of being kept.

Correctness first: anything this reader does not handle exactly as the existing path would
is left to the existing path, either for one topic or for the whole file (see
:func:`read_numeric`); the numbers, time stamps and order are the same either way (tested).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from lmaps.formats.ros_messages import Layout

#: Switch for the whole fast path (tests and the benchmark turn it off to compare).
ENABLED = True
MAGIC = b"\x89MCAP0\r\n"
_OP_CHUNK = 0x06
_OP_MESSAGE = 0x05
_MESSAGE_HEAD = 22  # channel_id u16, sequence u32, log_time u64, publish_time u64

#: Rows of one topic from one chunk, handed over as they are decoded: (topic, field names,
#: (m, k) float64 columns, (m,) int64 log times).
OnRows = Callable[[str, list[str], np.ndarray, np.ndarray], None]

# A column spec: given one payload of the topic, the layout and the field names to read
# (in the order of the output columns), or None if the topic has no usable fixed layout.
Prepare = Callable[[bytes], "tuple[Layout, list[str]] | None"]


class FastPathError(Exception):
    """The file (or one chunk of it) is not something the fast path reads exactly."""


# -- numba kernels ----------------------------------------------------------------------------

@njit(cache=True)
def _u64(buf: np.ndarray, p: int) -> np.uint64:  # pragma: no cover - compiled
    v = np.uint64(0)
    for k in range(8):
        v |= np.uint64(buf[p + k]) << np.uint64(8 * k)
    return v


@njit(cache=True)
def scan_records(buf: np.ndarray, want: np.ndarray, chan: np.ndarray, logt: np.ndarray,
                 off: np.ndarray, length: np.ndarray) -> int:  # pragma: no cover - compiled
    """Walk the records of a decompressed chunk; return how many wanted messages were found.

    buf : uint8 records; want : bool per channel id (65536). Outputs (capacity at least
    ``buf.size // 31 + 1``): chan uint16, logt int64 (the u64 reinterpreted, as rosbags
    does), off int64 (payload start in buf), length int64 (payload bytes).
    Returns -1 if a record overruns the chunk or a message record is too short.
    """
    end = buf.size
    pos = 0
    n = 0
    while pos < end:
        if end - pos < 9:
            return -1
        op = buf[pos]
        rec_len = _u64(buf, pos + 1)
        body = pos + 9
        if rec_len > np.uint64(end - body):
            return -1
        size = int(rec_len)
        if op == 5:
            if size < 22:
                return -1
            cid = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
            if want[cid]:
                chan[n] = cid
                logt[n] = np.int64(_u64(buf, body + 6))
                off[n] = body + 22
                length[n] = size - 22
                n += 1
        pos = body + size
    return n


@njit(cache=True)
def gather_checked(buf: np.ndarray, off: np.ndarray, size: int, const_pos: np.ndarray,
                   const_ref: np.ndarray, out: np.ndarray) -> bool:  # pragma: no cover
    """Copy payloads ``buf[off[i]:off[i]+size]`` into rows of ``out`` (n, size); False as soon
    as a byte at ``const_pos`` differs from ``const_ref`` (another frame id, say)."""
    for i in range(off.size):
        o = off[i]
        for k in range(const_pos.size):
            if buf[o + const_pos[k]] != const_ref[k]:
                return False
        for k in range(size):
            out[i, k] = buf[o + k]
    return True


# -- the file -----------------------------------------------------------------------------

@dataclass
class _Topic:
    """One wanted topic while the chunks are read."""

    cid: int
    count: int
    prepare: Prepare
    layout: Layout | None = None
    names: list[str] = field(default_factory=list)
    const_pos: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    const_ref: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    cols: np.ndarray | None = None
    log_t: np.ndarray | None = None
    filled: int = 0
    chunks: int = 0
    failed: str = ""
    last_log_t: int | None = None


@dataclass
class FixedColumns:
    """The named fields of one topic's messages: (N, k) float64 and (N,) int64 log times."""

    names: list[str]
    cols: np.ndarray
    log_t: np.ndarray
    chunks: int


@dataclass
class FastResult:
    """What :func:`read_fixed` read: columns of the topics it handled, why others were not."""

    topics: dict[str, FixedColumns]
    skipped: dict[str, str]


def _decompress(compression: str, data: memoryview, size: int) -> Any:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise FastPathError(f"chunk compression {compression!r}")


class FastMcap:
    """A bare MCAP file opened through its summary section (raises :class:`FastPathError`)."""

    def __init__(self, path: Path) -> None:
        from mcap.reader import make_reader

        self.path = path
        try:
            with path.open("rb") as fh:
                if fh.read(8) != MAGIC:
                    raise FastPathError("not an MCAP file")
                fh.seek(0)
                summary = make_reader(fh).get_summary()
        except FastPathError:
            raise
        except Exception as err:  # a damaged footer or summary: the stream reader's job
            raise FastPathError(f"summary unreadable ({type(err).__name__})") from err
        if summary is None or summary.statistics is None or not summary.chunk_indexes:
            raise FastPathError("no summary with statistics and chunk indexes")
        self.summary = summary
        self.counts: dict[int, int] = dict(summary.statistics.channel_message_counts)
        self.by_topic: dict[str, list[int]] = {}
        for cid, ch in summary.channels.items():
            self.by_topic.setdefault(ch.topic, []).append(cid)

    def channel_of(self, topic: str) -> tuple[int | None, str]:
        """The one CDR channel id of a topic, or None and why not."""
        ids = self.by_topic.get(topic, [])
        if len(ids) != 1:
            return None, f"{len(ids)} channels carry the topic"
        ch = self.summary.channels[ids[0]]
        schema = self.summary.schemas.get(ch.schema_id)
        if ch.message_encoding.lower() != "cdr" or schema is None or \
                schema.encoding not in ("ros2msg", "ros2idl"):
            return None, "not a ROS 2 CDR channel"
        return ids[0], ""

    def read_fixed(self, specs: Mapping[str, Prepare], order: str = "file",
                   advance: Callable[[int], None] = lambda n: None,
                   verify_all: bool = False, on_rows: OnRows | None = None) -> FastResult:
        """Columns of the given topics; ``order`` ``file`` (record order) or ``log``
        (stable by log time, as rosbags yields them). Raises :class:`FastPathError` when the
        file as a whole cannot be read exactly (damage, unindexed messages, odd chunk
        headers). ``verify_all`` also checks the framing of every top-level record and every
        chunk (decompression, CRC), as the stream reader would see them, not only the chunks
        that hold the wanted topics.

        ``on_rows``: each chunk's rows of a topic are handed to it as they are decoded and
        not kept (the result's columns are then empty). Order ``log`` then needs the log
        times in order across the chunks (else a :class:`FastPathError`: the rows handed over
        so far are to be dropped, as are those of a topic the result leaves out)."""
        topics: dict[str, _Topic] = {}
        skipped: dict[str, str] = {}
        for name, prepare in specs.items():
            cid, why = self.channel_of(name)
            if cid is None:
                skipped[name] = why
                continue
            topics[name] = _Topic(cid, self.counts.get(cid, 0), prepare)
        chunks = sorted(self.summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        if verify_all:
            self._check_framing(chunks)
        name_of = {t.cid: n for n, t in topics.items()}
        want = np.zeros(65536, dtype=np.bool_)
        cap = 0
        chan = logt = off = length = np.zeros(0, np.int64)
        with self.path.open("rb") as fh:
            for ci in chunks:
                active = {n: t for n, t in topics.items() if not t.failed}
                live = [t for t in active.values() if t.cid in ci.message_index_offsets]
                if not live:
                    if verify_all:  # the stream reader reports damage in any chunk
                        self._chunk(fh, ci)
                    continue  # rosbags skips such chunks (it goes by the message index)
                raw = self._chunk(fh, ci)
                buf = np.frombuffer(raw, dtype=np.uint8)
                need = buf.size // (9 + _MESSAGE_HEAD) + 1
                if need > cap:
                    cap = max(need, 2 * cap)
                    chan = np.empty(cap, np.int64)
                    logt = np.empty(cap, np.int64)
                    off = np.empty(cap, np.int64)
                    length = np.empty(cap, np.int64)
                want[:] = False
                for t in active.values():
                    want[t.cid] = True
                n = scan_records(buf, want, chan, logt, off, length)
                if n < 0:
                    raise FastPathError(f"chunk at byte {ci.chunk_start_offset}: bad record lengths")
                lt_all = logt[:n]
                if n and (lt_all.min() < ci.message_start_time or lt_all.max() > ci.message_end_time
                          or lt_all.min() < 0):
                    raise FastPathError("message log times outside their chunk's time range")
                ch_all = chan[:n]
                done = 0
                for t in active.values():
                    sel = np.flatnonzero(ch_all == t.cid)
                    if sel.size and t.cid not in ci.message_index_offsets:
                        raise FastPathError("messages missing from the chunk's message index")
                    if sel.size:
                        self._decode(t, buf, sel, off, length, lt_all, on_rows, order, name_of[t.cid])
                        done += sel.size
                if done:
                    advance(done)
        for name, t in topics.items():
            if not t.failed and t.filled != t.count:
                raise FastPathError(f"topic {name}: {t.filled} of {t.count} messages are in indexed "
                               "chunks")  # messages outside chunks, or a stale summary
        out: dict[str, FixedColumns] = {}
        for name, t in topics.items():
            if t.failed:
                skipped[name] = t.failed
                continue
            if on_rows is not None:
                if t.layout is not None:
                    out[name] = FixedColumns(t.names, np.zeros((0, len(t.names))), np.zeros(0, np.int64), t.chunks)
                continue
            if t.cols is None or t.log_t is None:  # a topic without messages
                continue
            cols, lt = t.cols, t.log_t
            if order == "log" and lt.size > 1 and bool(np.any(lt[1:] < lt[:-1])):
                perm = np.argsort(lt, kind="stable")
                cols, lt = cols[perm], lt[perm]
            out[name] = FixedColumns(t.names, cols, lt, t.chunks)
        return FastResult(out, skipped)

    def _check_framing(self, chunks: list[Any]) -> None:
        """Walk the top-level records from the magic to the footer: every length must land
        on the next record, each chunk where the index says, and nothing past the footer."""
        size = self.path.stat().st_size
        starts = {c.chunk_start_offset: c.chunk_length for c in chunks}
        seen = 0
        pos = 8
        with self.path.open("rb") as fh:
            while True:
                fh.seek(pos)
                head = fh.read(9)
                if len(head) != 9:
                    raise FastPathError("records run past the end of the file")
                op, n = head[0], int.from_bytes(head[1:], "little")
                if op == _OP_CHUNK:
                    if starts.get(pos) != 9 + n:
                        raise FastPathError(f"chunk at byte {pos} is not in the chunk index")
                    seen += 1
                pos += 9 + n
                if op == 0x02:  # footer: then the closing magic
                    fh.seek(pos)
                    if fh.read(8) != MAGIC or pos + 8 != size:
                        raise FastPathError("bad footer or trailing bytes")
                    break
                if pos > size:
                    raise FastPathError("a record runs past the end of the file")
        if seen != len(chunks):
            raise FastPathError("the chunk index lists chunks the file does not hold")

    def _chunk(self, fh: Any, ci: Any) -> Any:
        """The decompressed records of one chunk, checked against its index and CRC."""
        fh.seek(ci.chunk_start_offset)
        rec = fh.read(ci.chunk_length)
        if len(rec) != ci.chunk_length or rec[0] != _OP_CHUNK or \
                int.from_bytes(rec[1:9], "little") != ci.chunk_length - 9:
            raise FastPathError(f"chunk at byte {ci.chunk_start_offset}: record does not match index")
        view = memoryview(rec)
        usize = int.from_bytes(rec[25:33], "little")
        crc = int.from_bytes(rec[33:37], "little")
        clen = int.from_bytes(rec[37:41], "little")
        comp = bytes(rec[41:41 + clen]).decode(errors="replace")
        p = 41 + clen
        rlen = int.from_bytes(rec[p:p + 8], "little")
        p += 8
        if comp != ci.compression or usize != ci.uncompressed_size or \
                rlen != ci.compressed_size or p + rlen > len(rec):
            raise FastPathError(f"chunk at byte {ci.chunk_start_offset}: header does not match index")
        try:
            raw = _decompress(comp, view[p:p + rlen], usize)
        except FastPathError:
            raise
        except Exception as err:  # corrupt compressed data
            raise FastPathError(f"chunk at byte {ci.chunk_start_offset}: {type(err).__name__}") from err
        if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
            raise FastPathError(f"chunk at byte {ci.chunk_start_offset}: size or CRC mismatch")
        return raw

    @staticmethod
    def _decode(t: _Topic, buf: np.ndarray, sel: np.ndarray, off: np.ndarray,
                length: np.ndarray, lt_all: np.ndarray, on_rows: OnRows | None = None,
                order: str = "file", name: str = "") -> None:
        o, ln = off[sel], length[sel]
        if t.layout is None:
            sample = bytes(buf[o[0]:o[0] + ln[0]])
            got = t.prepare(sample)
            if got is None:
                t.failed = "no fixed layout"
                return
            t.layout, t.names = got
            pos = np.concatenate([np.arange(s, e, dtype=np.int64) for s, e in t.layout.constant]
                                 or [np.zeros(0, np.int64)])
            t.const_pos = pos
            t.const_ref = np.frombuffer(t.layout.sample, np.uint8)[pos].copy()
            if on_rows is None:
                t.cols = np.empty((t.count, len(t.names)), dtype=np.float64)
                t.log_t = np.empty(t.count, dtype=np.int64)
        layout = t.layout
        m = sel.size
        if t.filled + m > t.count:
            raise FastPathError("more messages than the summary counts")
        if np.any(ln != layout.size):
            t.failed = "message lengths vary"
            return
        mat = np.empty((m, layout.size), dtype=np.uint8)
        if not gather_checked(buf, o, layout.size, t.const_pos, t.const_ref, mat):
            t.failed = "string fields (frame_id) or CDR header vary"
            return
        block = mat.reshape(-1).view(layout.dtype)
        if on_rows is not None:
            lt = lt_all[sel]
            if order == "log" and ((t.last_log_t is not None and lt[0] < t.last_log_t)
                                   or bool(np.any(lt[1:] < lt[:-1]))):
                raise FastPathError("log times out of order across chunks")
            t.last_log_t = int(lt[-1])
            rows = np.empty((m, len(t.names)), dtype=np.float64)
            for j, field_name in enumerate(t.names):
                rows[:, j] = block[field_name]
            t.filled += m
            t.chunks += 1
            on_rows(name, t.names, rows, lt.copy())
            return
        assert t.cols is not None and t.log_t is not None
        dst = t.cols[t.filled:t.filled + m]
        for j, field_name in enumerate(t.names):
            dst[:, j] = block[field_name]
        t.log_t[t.filled:t.filled + m] = lt_all[sel]
        t.filled += m
        t.chunks += 1


def _eligible(source: Any) -> tuple[Path, str] | None:
    """(file, order) when ``source`` reads one bare MCAP file, else None."""
    from lmaps.formats.ros_reader import McapSource, RosbagsSource

    if isinstance(source, McapSource) and len(source.paths) == 1:
        return source.paths[0], "file"  # the stream reader yields record order
    if isinstance(source, RosbagsSource) and source.format == "mcap" and source.path.is_file():
        return source.path, "log"  # rosbags yields chunks merged by log time
    return None


def read_numeric(source: Any, numeric: Mapping[str, Any],
                 advance: Callable[[int], None] = lambda n: None) -> set[str]:
    """Fill ``ros_streams._Numeric`` accumulators of a bare MCAP file; the topics done.

    Each accumulator gets exactly what its ``add`` would have collected from the existing
    reader. Topics not returned are left untouched for the existing reader: those with
    another encoding, several channels, no fixed layout, varying lengths or string bytes.
    Nothing is returned (the existing reader does it all) if the file has no usable summary,
    a chunk is damaged or does not match its index, or messages lie outside indexed chunks.
    """
    where = _eligible(source) if ENABLED else None
    if where is None or not numeric:
        return set()
    path, order = where

    def spec(acc: Any) -> Prepare:
        def prepare(sample: bytes) -> tuple[Layout, list[str]] | None:
            names = acc._resolve(sample)
            layout = acc.dec._checked_layout(sample, names)
            return None if layout is None else (layout, names)
        return prepare

    specs = {topic: spec(acc) for topic, acc in numeric.items()
             if acc.dec.channel.encoding == "cdr" and not acc.dec.json}
    if not specs:
        return set()
    from lmaps.formats.ros_messages import stamps_ns

    streaming = [topic for topic in specs if getattr(numeric[topic], "stream", None) is not None]
    if streaming:  # rows go to the session file as each chunk is decoded
        def on_rows(topic: str, names: list[str], cols: np.ndarray, log_t: np.ndarray) -> None:
            acc = numeric[topic]
            acc.names = names
            n_val = 6 if acc.kind == "force" else 7
            t = stamps_ns(cols[:, n_val:n_val + 2]) if acc.time == "header" and acc.has_header else log_t
            acc.push(t, log_t, cols[:, :n_val])
            acc.mcap_fast_messages = getattr(acc, "mcap_fast_messages", 0) + int(log_t.size)

        try:
            res = FastMcap(path).read_fixed({t: specs[t] for t in streaming}, order, advance,
                                            verify_all=order == "file", on_rows=on_rows)
        except FastPathError:
            res = FastResult({}, {})
        for topic in streaming:  # left to the existing reader: start over there
            if topic not in res.topics:
                numeric[topic].restart()
        if set(streaming) != set(specs):
            rest = {t: a for t, a in numeric.items() if t in specs and t not in streaming}
            return set(res.topics) | _read_kept(path, order, specs, rest, advance)
        return set(res.topics)
    return _read_kept(path, order, specs, numeric, advance)


def _read_kept(path: Path, order: str, specs: Mapping[str, Prepare], numeric: Mapping[str, Any],
               advance: Callable[[int], None]) -> set[str]:
    """:func:`read_numeric` keeping the columns (filled into the accumulators at the end)."""
    from lmaps.formats.ros_messages import stamps_ns

    specs = {t: p for t, p in specs.items() if t in numeric}
    if not specs:
        return set()
    try:
        res = FastMcap(path).read_fixed(specs, order, advance, verify_all=order == "file")
    except FastPathError:
        return set()

    for topic, fc in res.topics.items():
        acc = numeric[topic]
        acc.names = fc.names
        n_val = 6 if acc.kind == "force" else 7
        if acc.time == "header" and acc.has_header:
            t = stamps_ns(fc.cols[:, n_val:n_val + 2])
        else:
            t = fc.log_t
        acc.t, acc.lt, acc.v = [t], [fc.log_t], [fc.cols[:, :n_val]]
        acc.mcap_fast_messages = int(fc.log_t.size)
    return set(res.topics)


def fast_topics(path: Path, specs: Mapping[str, Prepare], order: str = "file") -> FastResult:
    """:meth:`FastMcap.read_fixed` on a path (for scripts and the benchmark)."""
    return FastMcap(path).read_fixed(specs, order)


__all__ = [
    "ENABLED",
    "FastMcap",
    "FastPathError",
    "FastResult",
    "FixedColumns",
    "fast_topics",
    "read_numeric",
]
