"""The HDF5 session: one time-aligned, self-describing file of recorded streams.

Layout (format ``session``, version 1)::

    /                 attrs: lmaps_format="session", lmaps_format_version, provenance
    /force/t_ns       (N,) int64 ns          /force/force (N, 3) N   /force/torque (N, 3) N*m
    /pose/t_ns        (N,) int64 ns          /pose/position (N, 3) mm
    /pose/orientation (N, 4) unit quaternion x, y, z, w
    /audio/samples    (N,) float32 (full scale 1.0), attrs sample_rate (Hz), t0_ns
    /labels/t_ns      (N,) int64 ns          /labels/label (N,) int16, attrs names (list)

Each group carries ``units``, ``frame_id`` and ``source`` attributes. Every group is
optional; readers ask for the streams they need and get a clear error if one is missing.

Datasets are chunked (about ``CHUNK_BYTES`` per chunk), gzip + shuffle compressed and
resizable along their first axis: :class:`SessionWriter` appends each stream block by block
as a reader delivers it (``lmaps ingest`` writes the audio track and the force and pose topics
this way, so its memory does not grow with the recording), and :func:`write_session` writes
whole logs through it; both give the same datasets (values, dtypes, shapes, attributes).
Files written before the datasets were chunked this way (contiguous empty datasets, h5py's
own chunk shapes) read the same: readers do not depend on the storage layout, and the format
version is unchanged (1).

:func:`audio_track` opens a session's audio without loading it: an :class:`AudioTrack` reads
the samples in blocks (the audio classifier and ``lmaps session plot`` use it).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import check_format, open_h5, read_array, read_attr, stamp_format
from lmaps.formats.provenance import Provenance
from lmaps.types import AudioLog, ForceLog, LabelLog, PoseLog

KIND = "session"
VERSION = 1
_COMPRESS: dict[str, Any] = {"compression": "gzip", "shuffle": True}


@dataclass(frozen=True)
class Session:
    """The streams of one recording; any of them may be absent."""

    force: ForceLog | None = None
    pose: PoseLog | None = None
    audio: AudioLog | None = None
    labels: LabelLog | None = None
    sources: tuple[tuple[str, str], ...] = ()  # (stream, description of its source)

    def require(self, stream: str, path: str | Path = "session") -> Any:
        value = getattr(self, stream)
        if value is None:
            raise FormatError(f"{path}: session has no '{stream}' stream")
        return value


#: target bytes of one HDF5 chunk (and of one write): 256 KiB, 65,536 audio samples
CHUNK_BYTES = 1 << 18
#: samples per block when an :class:`AudioTrack` is read (about 6 s at 44.1 kHz, 1 MiB)
AUDIO_BLOCK = 1 << 18


def chunk_rows(row_shape: tuple[int, ...], dtype: Any, chunk_bytes: int = CHUNK_BYTES) -> int:
    """Rows per chunk of a dataset of rows of ``row_shape`` and ``dtype``: a power of two,
    about ``chunk_bytes`` (at least 1)."""
    row = int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    rows = max(1, chunk_bytes // max(row, 1))
    return int(1 << (rows.bit_length() - 1))


class _Column:
    """One resizable, chunked, compressed dataset filled by appending rows; rows are buffered
    to whole chunks, so every chunk is compressed once."""

    def __init__(self, g: Any, name: str, row_shape: tuple[int, ...], dtype: Any, units: str,
                 chunk_bytes: int) -> None:
        self.rows = chunk_rows(row_shape, dtype, chunk_bytes)
        self.dtype = np.dtype(dtype)
        self.row_shape = row_shape
        self.ds = g.create_dataset(name, shape=(0, *row_shape), maxshape=(None, *row_shape), dtype=self.dtype,
                                   chunks=(self.rows, *row_shape), **_COMPRESS)
        self.ds.attrs["units"] = units
        self._pending: list[np.ndarray] = []
        self._held = 0
        self.count = 0

    def append(self, data: np.ndarray) -> None:
        x = np.asarray(data)
        if x.shape[1:] != self.row_shape:
            raise ValueError(f"{self.ds.name}: rows of shape {x.shape[1:]}, expected {self.row_shape}")
        if not x.shape[0]:
            return
        self._pending.append(x.astype(self.dtype, copy=False))
        self._held += x.shape[0]
        self.count += x.shape[0]
        if self._held >= self.rows:
            self._flush(whole_chunks=True)

    def _flush(self, whole_chunks: bool) -> None:
        if not self._held:
            return
        x = self._pending[0] if len(self._pending) == 1 else np.concatenate(self._pending)
        n = (x.shape[0] // self.rows) * self.rows if whole_chunks else x.shape[0]
        if n:
            at = self.ds.shape[0]
            self.ds.resize(at + n, axis=0)
            self.ds[at:at + n] = x[:n]
        rest = x[n:]
        self._pending = [rest.copy()] if rest.shape[0] else []
        self._held = rest.shape[0]

    def close(self) -> None:
        self._flush(whole_chunks=False)

    def clear(self) -> None:
        self._pending, self._held, self.count = [], 0, 0
        self.ds.resize(0, axis=0)


class AudioSink(Protocol):
    """Where a reader puts an audio track block by block: :class:`AudioBuffer` (in memory)
    or :meth:`SessionWriter.audio` (the session file)."""

    @property
    def count(self) -> int:
        """Samples appended so far."""

    def append(self, samples: np.ndarray) -> None:
        """Add mono float32 samples (full scale 1.0) at the end of the track."""

    def restart(self) -> None:
        """Forget every sample appended (a reader starting over)."""


class AudioBuffer:
    """An :class:`AudioSink` in memory: :meth:`log` is the track as one AudioLog."""

    def __init__(self) -> None:
        self.parts: list[np.ndarray] = []
        self.count = 0

    def append(self, samples: np.ndarray) -> None:
        x = np.asarray(samples, dtype=np.float32)
        if x.size:
            self.parts.append(x)
            self.count += x.size

    def restart(self) -> None:
        self.parts, self.count = [], 0

    def samples(self) -> np.ndarray:
        if not self.parts:
            return np.zeros(0, np.float32)
        return self.parts[0] if len(self.parts) == 1 else np.concatenate(self.parts)

    def log(self, sample_rate: int, t0_ns: int) -> AudioLog:
        return AudioLog(self.samples(), sample_rate, int(t0_ns))


class _AudioColumn:
    """The session's ``/audio`` group as an :class:`AudioSink`; its attributes are set by
    :meth:`finish` (the rate and start are known once the reader has seen the stream)."""

    def __init__(self, g: Any, chunk_bytes: int, dtype: Any = np.float32) -> None:
        self.group = g
        self.column = _Column(g, "samples", (), dtype, "full scale", chunk_bytes)

    @property
    def count(self) -> int:
        return self.column.count

    def append(self, samples: np.ndarray) -> None:
        self.column.append(np.asarray(samples).reshape(-1))

    def restart(self) -> None:
        self.column.clear()

    def finish(self, sample_rate: int, t0_ns: int, source: str) -> None:
        self.column.close()
        self.group.attrs.update(sample_rate=int(sample_rate), t0_ns=int(t0_ns), source=source)


# (dataset, log field, values per row (0: a scalar int64 time), units) of the streams written in blocks
_LOG_SPEC: dict[str, tuple[tuple[str, str, int, str], ...]] = {
    "force": (("t_ns", "t_ns", 0, "ns"), ("force", "force", 3, "N"), ("torque", "torque", 3, "N*m")),
    "pose": (("t_ns", "t_ns", 0, "ns"), ("position", "position", 3, "mm"),
             ("orientation", "orientation", 4, "quaternion xyzw")),
}


class LogColumns:
    """The session's ``/force`` or ``/pose`` group filled block by block: :meth:`append`
    takes a ForceLog or PoseLog of the next samples; :meth:`finish` sets the group's
    attributes (frame ids and source are known once the reader has seen the stream)."""

    def __init__(self, g: Any, kind: str, chunk_bytes: int) -> None:
        self.group, self.kind = g, kind
        self.columns = [(field, _Column(g, name, (width,) if width else (), np.int64 if not width else np.float64,
                                        units, chunk_bytes)) for name, field, width, units in _LOG_SPEC[kind]]

    @property
    def count(self) -> int:
        return self.columns[0][1].count

    def append(self, log: ForceLog | PoseLog) -> None:
        for field, col in self.columns:
            col.append(getattr(log, field))

    def restart(self) -> None:
        for _, col in self.columns:
            col.clear()

    def finish(self, source: str, frame_id: str, child_frame_id: str | None = None) -> None:
        for _, col in self.columns:
            col.close()
        if self.kind == "force":
            self.group.attrs.update(frame_id=frame_id, source=source)
        else:
            self.group.attrs.update(frame_id=frame_id, child_frame_id=child_frame_id or "", source=source)


class SessionWriter:
    """A session file written stream by stream, each stream block by block, atomically (the
    file appears at ``path`` when the ``with`` block ends without an error; an error leaves
    nothing). ``chunk_bytes`` sets the chunk size (tests use tiny chunks)::

        with SessionWriter(path, provenance) as w:
            sink = w.audio()
            for block in blocks:
                sink.append(block)
            sink.finish(44100, t0_ns, "mic.flac")
            w.write_force(force_log, "ft.csv")
    """

    def __init__(self, path: str | Path, provenance: Provenance, *, chunk_bytes: int = CHUNK_BYTES) -> None:
        self.path = Path(path)
        self.provenance = provenance
        self.chunk_bytes = chunk_bytes
        self._stack = contextlib.ExitStack()
        self._file: Any = None
        self._audio: _AudioColumn | None = None
        self._logs: list[LogColumns] = []

    def __enter__(self) -> SessionWriter:
        with contextlib.ExitStack() as stack:
            tmp = stack.enter_context(atomic_path(self.path))
            self._file = stack.enter_context(open_h5(tmp, "w"))
            stamp_format(self._file, KIND, VERSION)
            self._file.attrs.update(self.provenance.to_attrs())
            self._stack = stack.pop_all()
        return self

    def __exit__(self, kind: Any, err: BaseException | None, tb: Any) -> None:
        if err is None and self._audio is not None:
            self._audio.column.close()
        self._stack.__exit__(kind, err, tb)

    def _group(self, name: str) -> Any:
        if name in self._file:
            raise ValueError(f"session stream {name!r} written twice")
        return self._file.create_group(name)

    def _columns(self, g: Any, columns: tuple[tuple[str, np.ndarray, str], ...]) -> None:
        cols = [(_Column(g, name, x.shape[1:], x.dtype, units, self.chunk_bytes), x) for name, x, units in columns]
        for col, x in cols:  # appended in chunk-sized pieces: no second copy of the stream
            for i in range(0, x.shape[0], col.rows):
                col.append(x[i:i + col.rows])
            col.close()

    def log_columns(self, kind: str) -> LogColumns:
        """The ``/force`` or ``/pose`` group, to append blocks of samples to (once each)."""
        cols = LogColumns(self._group(kind), kind, self.chunk_bytes)
        self._logs.append(cols)
        return cols

    def audio(self, dtype: Any = np.float32) -> _AudioColumn:
        """The ``/audio`` group, to append samples to (once per session)."""
        self._audio = _AudioColumn(self._group("audio"), self.chunk_bytes, dtype)
        return self._audio

    def write_audio(self, log: AudioLog, source: str = "") -> None:
        sink = self.audio(log.samples.dtype)
        sink.append(log.samples)
        sink.finish(log.sample_rate, log.t0_ns, source)

    def write_force(self, log: ForceLog, source: str = "") -> None:
        g = self._group("force")
        g.attrs.update(frame_id=log.frame_id, source=source)
        self._columns(g, (("t_ns", log.t_ns, "ns"), ("force", log.force, "N"), ("torque", log.torque, "N*m")))

    def write_pose(self, log: PoseLog, source: str = "") -> None:
        g = self._group("pose")
        g.attrs.update(frame_id=log.frame_id, child_frame_id=log.child_frame_id, source=source)
        self._columns(g, (("t_ns", log.t_ns, "ns"), ("position", log.position, "mm"),
                          ("orientation", log.orientation, "quaternion xyzw")))

    def write_labels(self, log: LabelLog, source: str = "") -> None:
        g = self._group("labels")
        g.attrs.update(names=json.dumps(list(log.names)))
        g.attrs["source"] = source
        self._columns(g, (("t_ns", log.t_ns, "ns"), ("label", log.codes, "code")))


def write_session(path: str | Path, session: Session, provenance: Provenance, *,
                  chunk_bytes: int = CHUNK_BYTES) -> None:
    """Write a session file atomically (whole logs; :class:`SessionWriter` for blocks)."""
    sources = dict(session.sources)
    with SessionWriter(path, provenance, chunk_bytes=chunk_bytes) as w:
        if session.force is not None:
            w.write_force(session.force, sources.get("force", ""))
        if session.pose is not None:
            w.write_pose(session.pose, sources.get("pose", ""))
        if session.audio is not None:
            w.write_audio(session.audio, sources.get("audio", ""))
        if session.labels is not None:
            w.write_labels(session.labels, sources.get("labels", ""))


_UNITS = {("force", "force"): "N", ("force", "torque"): "N*m", ("pose", "position"): "mm"}


def _attr(g: Any, name: str, path: Path, kind: str) -> Any:
    if name not in g.attrs:
        raise FormatError(f"{path}: session group '{g.name}' lacks the attribute '{name}'; re-run lmaps ingest")
    return read_attr(g, name, path, "session", kind)


# (dataset, expected kind, shape, dtype) per stream: every dataset checked before it is used
_LAYOUT: dict[str, tuple[tuple[str, str, tuple[int | None, ...], Any], ...]] = {
    "force": (("t_ns", "int", (None,), np.int64), ("force", "float", (None, 3), np.float64),
              ("torque", "float", (None, 3), np.float64)),
    "pose": (("t_ns", "int", (None,), np.int64), ("position", "float", (None, 3), np.float64),
             ("orientation", "float", (None, 4), np.float64)),
    "audio": (("samples", "float", (None,), np.float32),),
    "labels": (("t_ns", "int", (None,), np.int64), ("label", "int", (None,), np.int16)),
}


def _read(g: Any, name: str, path: Path) -> np.ndarray:
    if name not in g:
        raise FormatError(f"{path}: session group '{g.name}' has no dataset '{name}'")
    want = _UNITS.get((g.name.strip("/"), name))
    units = g[name].attrs.get("units", want)
    units = units.decode() if isinstance(units, bytes) else units
    if want is not None and units != want:
        raise FormatError(f"{path}: {g.name}/{name} is in {units!r}; lmaps sessions hold {want} (re-ingest the "
                          "recording, giving its units)")
    _, kind, shape, dtype = next(x for x in _LAYOUT[g.name.strip("/")] if x[0] == name)
    return np.asarray(read_array(g, name, path, "session", kind, shape, dtype))


def _text(g: Any, name: str, default: str, path: Path) -> str:
    return str(read_attr(g, name, path, "session", "str", default))


def _names(g: Any, path: Path) -> tuple[str, ...]:
    names = _attr(g, "names", path, "json")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise FormatError(f"{path}: session group '{g.name}' attribute 'names' is not a JSON list of names")
    return tuple(names)


STREAMS = ("force", "pose", "audio", "labels")


def read_session(path: str | Path, streams: tuple[str, ...] = STREAMS) -> Session:
    """Read a session file written by :func:`write_session`: only the ``streams`` named
    (a command that needs no audio neither reads nor checks the audio group)."""
    path = Path(path)
    unknown = set(streams) - set(STREAMS)
    if unknown:
        raise ValueError(f"unknown session streams {sorted(unknown)}; streams are {STREAMS}")
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        sources: list[tuple[str, str]] = []
        force = pose = audio = labels = None
        try:
            if "force" in streams and "force" in f:
                g = f["force"]
                force = ForceLog(
                    _read(g, "t_ns", path),
                    _read(g, "force", path),
                    _read(g, "torque", path),
                    frame_id=_text(g, "frame_id", "sensor", path),
                )
            if "pose" in streams and "pose" in f:
                g = f["pose"]
                pose = PoseLog(
                    _read(g, "t_ns", path),
                    _read(g, "position", path),
                    _read(g, "orientation", path),
                    frame_id=_text(g, "frame_id", "base", path),
                    child_frame_id=_text(g, "child_frame_id", "flange", path),
                )
            if "audio" in streams and "audio" in f:
                g = f["audio"]
                audio = AudioLog(
                    _read(g, "samples", path),
                    sample_rate=_attr(g, "sample_rate", path, "int"),
                    # without its start time the audio would be placed at the clock's 0
                    t0_ns=_attr(g, "t0_ns", path, "int"),
                )
            if "labels" in streams and "labels" in f:
                g = f["labels"]
                labels = LabelLog(
                    _read(g, "t_ns", path),
                    _read(g, "label", path),
                    names=_names(g, path),
                )
            for stream in ("force", "pose", "audio", "labels"):
                if stream in streams and stream in f:
                    sources.append((stream, _text(f[stream], "source", "", path)))
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
    return Session(force, pose, audio, labels, tuple(sources))


@dataclass(frozen=True)
class AudioTrack:
    """A session's audio track, read block by block from the file (nothing held in memory).

    It has what the audio features need of a track (``sample_rate``, ``t0_ns``, ``n_samples``,
    :meth:`blocks`), so the audio classifier and the session plot take it in place of an
    :class:`~lmaps.types.AudioLog`; :meth:`read` loads it whole.
    """

    path: Path
    sample_rate: int
    t0_ns: int
    n_samples: int

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate

    def blocks(self, block: int = AUDIO_BLOCK, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
        """float32 samples ``start .. stop`` in blocks of ``block`` (the last one shorter)."""
        if block < 1:
            raise ValueError(f"block must be at least 1 sample, got {block}")
        stop = self.n_samples if stop is None else min(stop, self.n_samples)
        with open_h5(self.path) as f:
            ds = f["audio"]["samples"]
            for i in range(max(0, start), stop, block):
                try:
                    x = np.asarray(ds[i:min(i + block, stop)])
                except (OSError, ValueError, TypeError) as err:  # a damaged chunk or filter
                    why = str(err).splitlines()[0] if str(err) else type(err).__name__
                    raise FormatError(f"{self.path}: cannot read /audio/samples ({why})") from err
                yield x.astype(np.float32, copy=False)

    def read(self) -> AudioLog:
        """The whole track in memory."""
        parts = list(self.blocks())
        samples = np.concatenate(parts) if parts else np.zeros(0, np.float32)
        return AudioLog(samples, self.sample_rate, self.t0_ns)


def audio_track(path: str | Path) -> AudioTrack | None:
    """The session's audio track, checked as :func:`read_session` checks it (format, dataset
    kind and shape, attributes), without reading its samples; None when it has none."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        if "audio" not in f:
            return None
        g = f["audio"]
        if "samples" not in g:
            raise FormatError(f"{path}: session group '{g.name}' has no dataset 'samples'")
        ds = g["samples"]
        import h5py

        if not isinstance(ds, h5py.Dataset):
            raise FormatError(f"{path}: session: '/audio/samples' is a group, not a dataset")
        if ds.dtype.kind not in "fiu":
            raise FormatError(f"{path}: session: '/audio/samples' holds {ds.dtype} values; expected numbers")
        if len(ds.shape) != 1:
            raise FormatError(f"{path}: session: '/audio/samples' has shape {ds.shape}; expected (N,)")
        try:
            rate = _attr(g, "sample_rate", path, "int")
            t0 = _attr(g, "t0_ns", path, "int")
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
        n = int(ds.shape[0])
    if rate <= 0:
        raise FormatError(f"{path}: audio: sample rate must be positive, got {rate}")
    return AudioTrack(path, int(rate), int(t0), n)
