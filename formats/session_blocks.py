"""Reading a session's force and pose streams in blocks: memory independent of the duration.

:func:`stream_blocks` yields a stream as records of at most ``block`` samples
(:class:`~lmaps.types.PoseLog`, :class:`~lmaps.types.ForceLog`), each checked as
:func:`lmaps.formats.session.read_session` checks the whole stream, with the same messages
and sample numbers counted over the whole stream (a time going backwards across two blocks
included). The checks of the datasets' kinds, shapes, units and lengths come first, before
any block; the values are checked block by block, so with several defects the first one in
time is reported (``read_session`` reports the time defects of a stream before its value
defects). A consumer that stops early has not had the rest checked: drain the iterator.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError
from lmaps.formats._hdf5 import check_format, open_h5, read_attr
from lmaps.formats.session import KIND, VERSION
from lmaps.sensing.features import ForceStream
from lmaps.types import ForceLog, PoseLog

__all__ = ["BLOCK_ROWS", "StreamInfo", "force_stream", "stream_blocks", "stream_info"]

#: samples per block: 65,536 poses are about 4 min at 250 Hz, 4 MB
BLOCK_ROWS = 1 << 16

# dataset, expected kind, trailing shape, units required (None: any), what the record calls it
_LAYOUT: dict[str, tuple[tuple[str, str, tuple[int, ...], str | None, str], ...]] = {
    "force": (("t_ns", "int", (), None, "force"), ("force", "float", (3,), "N", "force"),
              ("torque", "float", (3,), "N*m", "torque")),
    "pose": (("t_ns", "int", (), None, "pose"), ("position", "float", (3,), "mm", "pose position"),
             ("orientation", "float", (4,), None, "pose orientation")),
}
_KINDS = {"int": "iu", "float": "fiu"}
_KIND_NAMES = {"int": "integers", "float": "numbers"}


@dataclass(frozen=True)
class StreamInfo:
    """A stream's length and frames, read without its samples."""

    length: int
    frame_id: str
    child_frame_id: str = ""
    t_last_ns: int | None = None  # the last time stamp (None: no samples)


def _text(g: Any, name: str, default: str, path: Path) -> str:
    return str(read_attr(g, name, path, "session", "str", default))


def _check_datasets(g: Any, stream: str, path: Path) -> int:
    """The checks of ``read_session`` that need no samples; returns the stream's length."""
    import h5py

    n: int | None = None
    for name, kind, trail, units, what in _LAYOUT[stream]:
        full = f"{g.name.rstrip('/')}/{name}"
        if name not in g:
            raise FormatError(f"{path}: session group '{g.name}' has no dataset '{name}'")
        ds = g[name]
        if units is not None:
            found = ds.attrs.get("units", units)
            found = found.decode() if isinstance(found, bytes) else found
            if found != units:
                raise FormatError(f"{path}: {g.name}/{name} is in {found!r}; lmaps sessions hold {units} (re-ingest "
                                  "the recording, giving its units)")
        if not isinstance(ds, h5py.Dataset):
            raise FormatError(f"{path}: session: '{full}' is a group, not a dataset")
        if ds.dtype.kind not in _KINDS[kind]:
            raise FormatError(f"{path}: session: '{full}' holds {ds.dtype} values; expected {_KIND_NAMES[kind]}")
        if len(ds.shape) != 1 + len(trail) or tuple(ds.shape[1:]) != trail:
            want = "(" + ", ".join(["N", *map(str, trail)]) + ("," if not trail else "") + ")"
            raise FormatError(f"{path}: session: '{full}' has shape {ds.shape}; expected {want}")
        if n is None:
            n = int(ds.shape[0])
        elif ds.shape[0] != n:
            raise FormatError(f"{path}: {what}: expected shape ({n}, {trail[0]}), got {ds.shape}")
    assert n is not None
    return n


def stream_info(path: str | Path, stream: str) -> StreamInfo | None:
    """Length and frames of the session's ``force`` or ``pose`` stream (None: no such group),
    its datasets checked as ``read_session`` checks them."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        if stream not in f:
            return None
        g = f[stream]
        n = _check_datasets(g, stream, path)
        last = int(_slice(g, "t_ns", n - 1, n, path)[0]) if n else None
        if stream == "pose":
            info = StreamInfo(n, _text(g, "frame_id", "base", path), _text(g, "child_frame_id", "flange", path),
                              last)
        else:
            info = StreamInfo(n, _text(g, "frame_id", "sensor", path), t_last_ns=last)
        _text(g, "source", "", path)  # read_session reads (and so checks) it too
        return info


def _slice(g: Any, name: str, lo: int, hi: int, path: Path) -> NDArray[Any]:
    full = f"{g.name.rstrip('/')}/{name}"
    try:
        return np.asarray(g[name][lo:hi])
    except (OSError, ValueError, TypeError) as err:  # a damaged chunk or filter
        why = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise FormatError(f"{path}: cannot read {full} ({why})") from err


def _check_block(stream: str, lo: int, t: NDArray[Any], cols: list[NDArray[Any]], prev: int | None,
                 path: Path) -> None:
    """The record checks (:mod:`lmaps.types`) of one block, numbered over the whole stream."""
    if t.dtype.kind == "u" and t.size and t.max() > np.iinfo(np.int64).max:
        raise FormatError(f"{path}: session: '/{stream}/t_ns' holds values outside the range of int64")
    t64 = t.astype(np.int64)
    if prev is not None and t64.size and t64[0] < prev:
        raise FormatError(f"{path}: {stream}: time stamps go backwards at sample {lo} ({prev} ns -> {int(t64[0])} ns)")
    back = np.flatnonzero(np.diff(t64) < 0)
    if back.size:
        i = int(back[0])
        raise FormatError(f"{path}: {stream}: time stamps go backwards at sample {lo + i + 1} "
                          f"({int(t64[i])} ns -> {int(t64[i + 1])} ns)")
    for (_, _, _, _, what), c in zip(_LAYOUT[stream][1:], cols, strict=True):
        finite = np.all(np.isfinite(c), axis=1)
        if not finite.all():
            raise FormatError(f"{path}: {what}: non-finite value (NaN or inf) at sample "
                              f"{lo + int(np.flatnonzero(~finite)[0])}")
    if stream == "pose" and t.size:
        norm = np.linalg.norm(cols[1], axis=1)
        bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-3)
        if bad.size:
            raise FormatError(f"{path}: pose orientation: quaternion {lo + int(bad[0])} has norm "
                              f"{norm[bad[0]]:.6g}, expected a unit quaternion (x, y, z, w)")


def stream_blocks(path: str | Path, stream: str, block: int = BLOCK_ROWS) -> Iterator[Any]:
    """The session's ``force`` (:class:`ForceLog`) or ``pose`` (:class:`PoseLog`) stream in
    blocks of at most ``block`` samples, in file order; a FormatError for a session without
    it or with a defect ``read_session`` would refuse."""
    if block < 1:
        raise ValueError(f"block must be at least 1, got {block}")
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        if stream not in f:
            raise FormatError(f"{path}: session has no '{stream}' stream")
        g = f[stream]
        n = _check_datasets(g, stream, path)
        frame = _text(g, "frame_id", "base" if stream == "pose" else "sensor", path)
        child = _text(g, "child_frame_id", "flange", path) if stream == "pose" else ""
        names = [x[0] for x in _LAYOUT[stream]]
        prev: int | None = None
        for lo in range(0, n, block):
            hi = min(n, lo + block)
            t = _slice(g, names[0], lo, hi, path)
            cols = [_slice(g, name, lo, hi, path).astype(np.float64) for name in names[1:]]
            _check_block(stream, lo, t, cols, prev, path)
            t64 = t.astype(np.int64)
            if t64.size:
                prev = int(t64[-1])
            if stream == "pose":
                yield PoseLog(t64, cols[0], cols[1], frame_id=frame, child_frame_id=child)
            else:
                yield ForceLog(t64, cols[0], cols[1], frame_id=frame)


def force_stream(path: str | Path, block: int = BLOCK_ROWS) -> ForceStream | None:
    """The session's force stream read in blocks of ``block`` samples, from the start at each
    ``blocks()`` (None: no force stream); its datasets checked now, its values as read."""
    info = stream_info(path, "force")
    if info is None:
        return None

    def blocks() -> Iterator[ForceLog]:
        return stream_blocks(path, "force", block)

    return ForceStream(info.length, info.t_last_ns if info.t_last_ns is not None else 0, blocks)
