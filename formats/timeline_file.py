"""The classification timeline file: one result per feature vector, with its label table.

Layout (format ``timeline``, version 1)::

    /                 attrs: lmaps_format="timeline", lmaps_format_version, provenance,
                             sensor ("force" | "audio" | "fused")
    /timeline/t_ns    (N,) int64 ns
    /timeline/label   (N,) int16 codes into names   attrs names: JSON list, names[0]="unknown"
    /timeline/score   (N,) float32 (posterior, vote share; NaN where none)
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import check_format, open_h5, read_array, read_attr, read_provenance, stamp_format
from lmaps.formats.provenance import Provenance
from lmaps.sensing.timeline import Timeline

KIND = "timeline"
VERSION = 1
SENSORS = ("force", "audio", "fused")
#: results per block of :func:`timeline_blocks` (65,536: minutes of a timeline, under 1 MB)
BLOCK_ROWS = 1 << 16


@dataclass(frozen=True)
class TimelineFile:
    """A timeline with the sensor that made it (force, audio or fused) and its provenance."""

    timeline: Timeline
    sensor: str
    provenance: Provenance


def write_timeline(path: str | Path, tl: Timeline, sensor: str, provenance: Provenance) -> None:
    """Write a timeline file atomically."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs["sensor"] = sensor
        g = f.create_group("timeline")
        kw: dict[str, Any] = {"compression": "gzip", "shuffle": True} if len(tl) > 64 else {}
        g.create_dataset("t_ns", data=tl.t_ns, **kw).attrs["units"] = "ns"
        ds = g.create_dataset("label", data=tl.codes, **kw)
        ds.attrs["units"] = "code"
        ds.attrs["names"] = json.dumps(list(tl.names))
        g.attrs["names"] = json.dumps(list(tl.names))
        g.create_dataset("score", data=tl.score, **kw).attrs["units"] = "1"


def _group(f: Any, path: Path) -> tuple[Any, list[str]]:
    """The checked /timeline group and its label names."""
    check_format(f, path, KIND, VERSION)
    if "timeline" not in f:
        raise FormatError(f"{path}: timeline file without a /timeline group")
    g = f["timeline"]
    names = read_attr(g, "names", path, "timeline", "json")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise FormatError(f"{path}: timeline attribute 'names' is not a JSON list of label names")
    return g, names


def read_timeline(path: str | Path) -> TimelineFile:
    path = Path(path)
    with open_h5(path) as f:
        g, names = _group(f, path)
        t_ns = read_array(g, "t_ns", path, "timeline", "int", (None,), np.int64)
        n = t_ns.size
        try:
            tl = Timeline(t_ns, read_array(g, "label", path, "timeline", "int", (n,), np.int16),
                          read_array(g, "score", path, "timeline", "float", (n,), np.float32), tuple(names))
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
        sensor = read_attr(f, "sensor", path, "timeline", "str")
        if sensor not in SENSORS:
            raise FormatError(f"{path}: timeline of an unknown sensor {sensor!r}; expected one of {SENSORS}")
        return TimelineFile(tl, sensor, read_provenance(f, path))


@dataclass(frozen=True)
class TimelineInfo:
    """A timeline file without its results: length : how many; names : the label table."""

    length: int
    names: tuple[str, ...]
    sensor: str
    provenance: Provenance


def _header(f: Any, path: Path) -> tuple[Any, TimelineInfo]:
    """The checks of :func:`read_timeline` that need no results (the datasets' kinds and
    shapes, the names, the sensor, the provenance), in its order."""
    import h5py

    g, names = _group(f, path)
    n = None
    for name, kind in (("t_ns", "iu"), ("label", "iu"), ("score", "fiu")):
        full = f"/timeline/{name}"
        if name not in g:
            raise FormatError(f"{path}: timeline has no dataset '{full}'")
        ds = g[name]
        if not isinstance(ds, h5py.Dataset):
            raise FormatError(f"{path}: timeline: '{full}' is a group, not a dataset")
        if ds.dtype.kind not in kind:
            raise FormatError(f"{path}: timeline: '{full}' holds {ds.dtype} values; expected "
                              f"{'integers' if kind == 'iu' else 'numbers'}")
        want = "(N,)" if n is None else f"({n},)"
        if len(ds.shape) != 1 or (n is not None and ds.shape[0] != n):
            raise FormatError(f"{path}: timeline: '{full}' has shape {ds.shape}; expected {want}")
        n = int(ds.shape[0]) if n is None else n
    assert n is not None
    sensor = read_attr(f, "sensor", path, "timeline", "str")
    if sensor not in SENSORS:
        raise FormatError(f"{path}: timeline of an unknown sensor {sensor!r}; expected one of {SENSORS}")
    return g, TimelineInfo(n, tuple(names), sensor, read_provenance(f, path))


def read_timeline_info(path: str | Path) -> TimelineInfo:
    """Length, label table, sensor and provenance of a timeline file, without its results."""
    path = Path(path)
    with open_h5(path) as f:
        return _header(f, path)[1]


def _cast(values: Any, path: Path, name: str, dtype: Any) -> Any:
    want = np.dtype(dtype)
    if want.kind in "iu" and values.size:
        info = np.iinfo(want)
        if values.min() < info.min or values.max() > info.max:
            raise FormatError(f"{path}: timeline: '/timeline/{name}' holds values outside the range of {want}")
    return values.astype(want)


def timeline_blocks(path: str | Path, block: int = BLOCK_ROWS) -> Iterator[Timeline]:
    """The timeline of a file as Timelines of at most ``block`` results, each checked as
    :func:`read_timeline` checks the whole (codes in the table, times not going backwards,
    across blocks too). A consumer that stops early has not had the rest checked."""
    if block < 1:
        raise ValueError(f"block must be at least 1, got {block}")
    path = Path(path)
    with open_h5(path) as f:
        g, info = _header(f, path)
        prev: int | None = None
        for lo in range(0, info.length, block):
            hi = min(info.length, lo + block)
            try:
                cols = [np.asarray(g[k][lo:hi]) for k in ("t_ns", "label", "score")]
            except (OSError, ValueError, TypeError) as err:
                why = str(err).splitlines()[0] if str(err) else type(err).__name__
                raise FormatError(f"{path}: cannot read /timeline ({why})") from err
            t = _cast(cols[0], path, "t_ns", np.int64)
            try:
                if prev is not None and t.size and t[0] < prev:
                    raise InputError("timeline: time stamps go backwards")
                tl = Timeline(t, _cast(cols[1], path, "label", np.int16), cols[2].astype(np.float32), info.names)
            except InputError as err:
                raise FormatError(f"{path}: {err}") from err
            prev = int(t[-1])
            yield tl


class TimelineWriter:
    """A timeline file written in blocks (:meth:`append`); what :func:`write_timeline` writes
    for the whole timeline: the same arrays, attributes and (for 64 results or fewer, kept
    in memory until the end) the same uncompressed layout."""

    #: rows per HDF5 chunk of a long timeline
    CHUNK_ROWS = 1 << 15

    def __init__(self, f: Any, names: tuple[str, ...]) -> None:
        self._f, self._names = f, names
        self._small: list[Timeline] = []
        self._g: Any = None
        self.length = 0
        self.counts = np.zeros(len(names), np.int64)

    def append(self, tl: Timeline) -> None:
        if tl.names != self._names:
            raise InputError(f"timeline block with the label table {list(tl.names)}, expected {list(self._names)}")
        self.length += len(tl)
        self.counts += np.bincount(tl.codes, minlength=len(self._names))
        if self._g is None:
            self._small.append(tl)
            if sum(len(x) for x in self._small) > 64:
                self._open(compressed=True)
                small, self._small = self._small, []
                for x in small:
                    self._extend(x)
        else:
            self._extend(tl)

    def _open(self, compressed: bool) -> Any:
        g = self._f.create_group("timeline")
        kw: dict[str, Any] = {}
        if compressed:
            kw = {"compression": "gzip", "shuffle": True, "chunks": (self.CHUNK_ROWS,), "maxshape": (None,)}
        n = 0 if compressed else sum(len(x) for x in self._small)
        g.create_dataset("t_ns", shape=(n,), dtype=np.int64, **kw).attrs["units"] = "ns"
        ds = g.create_dataset("label", shape=(n,), dtype=np.int16, **kw)
        ds.attrs["units"] = "code"
        ds.attrs["names"] = json.dumps(list(self._names))
        g.attrs["names"] = json.dumps(list(self._names))
        g.create_dataset("score", shape=(n,), dtype=np.float32, **kw).attrs["units"] = "1"
        self._g = g
        return g

    def _extend(self, tl: Timeline) -> None:
        n = self._g["t_ns"].shape[0]
        for name, arr in (("t_ns", tl.t_ns), ("label", tl.codes), ("score", tl.score)):
            ds = self._g[name]
            ds.resize(n + arr.size, axis=0)
            ds[n:] = arr

    def _close(self) -> None:
        if self._g is None:
            small = self._small
            g = self._open(compressed=False)
            lo = 0
            for x in small:
                for name, arr in (("t_ns", x.t_ns), ("label", x.codes), ("score", x.score)):
                    if arr.size:
                        g[name][lo:lo + arr.size] = arr
                lo += len(x)


@contextmanager
def open_timeline_writer(path: str | Path, names: tuple[str, ...], sensor: str,
                         provenance: Provenance) -> Iterator[TimelineWriter]:
    """A :class:`TimelineWriter` on ``path``: the file appears (atomically) when the ``with``
    block ends without an error."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs["sensor"] = sensor
        w = TimelineWriter(f, names)
        yield w
        w._close()
