"""CSV force and pose logs with a header row.

Default column names (override with ``columns={"fx": "Force_X", "x": "#9", ...}``, on the
command line ``--columns fx=Force_X,t=time,x=#9``; ``#N`` is the 0-based column index):

- time: ``t`` (seconds, or ``--time-unit ms|us|ns``; decimal text parsed exactly) or ``t_ns``
  integer ns; or none with ``--rate HZ`` (t = i / rate from 0 or ``--start``);
- position: ``x, y, z`` in millimetres (``length_unit="m"`` for metres);
- orientation (:mod:`lmaps.formats.csv_pose`): ``qx, qy, qz, qw``; KUKA ``a, b, c``;
  a rotation vector ``rx, ry, rz``; or a 4x4 matrix ``m00 ... m33`` (row-major, or
  ``--matrix-order column``; translation in the length unit);
- blocks of consecutive columns: ``p=FIRST`` (x, y, z), ``q=FIRST`` (quaternion in
  ``--quat-order``), ``m=FIRST`` (16 matrix values in ``--matrix-order``);
- force: ``fx, fy, fz`` in newtons; torque: ``tx, ty, tz`` in newton-metres.

A file may hold force, pose or both. Delimiters ``,``, ``;`` and tab are recognised.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError, InputError
from lmaps.formats._tidy import TidyStream, tidy
from lmaps.formats.csv_conventions import (
    BLOCKS,
    CANONICAL,
    EULER,
    FORCE,
    MATRIX,
    POSITION,
    QUAT,
    ROTVEC,
    TORQUE,
    CsvConventions,
    format_columns,
    parse_columns,
)
from lmaps.formats.csv_lines import Rows, row_blocks
from lmaps.formats.csv_pose import from_euler_kuka, from_matrices, from_quaternions, from_rotvecs
from lmaps.formats.csv_time import decimal_to_ns, rate_times, seconds_to_ns, slow_rate_hint
from lmaps.types import ForceLog, PoseLog

__all__ = ["CANONICAL", "CsvHeader", "CsvRead", "LogSink", "parse_columns", "read_csv", "read_header",
           "seconds_to_ns", "stream_csv"]

_SCALE = {"mm": 1.0, "m": 1000.0}
_GROUPS = {"quat": QUAT, "euler": EULER, "rotvec": ROTVEC, "matrix": MATRIX}
_GROUP_TEXT = {"quat": "qx, qy, qz, qw (quaternion)", "euler": "a, b, c (KUKA Euler)",
               "rotvec": "rx, ry, rz (rotation vector)", "matrix": "m00..m33 (4x4 matrix)"}
_QUAT_BLOCK = {"xyzw": QUAT, "wxyz": ("qw", "qx", "qy", "qz")}


@dataclass(frozen=True)
class CsvHeader:
    """The header row of a CSV file and how canonical names resolve to its columns."""

    path: Path
    names: tuple[str, ...]
    delimiter: str
    mapping: dict[str, str] = field(default_factory=dict)
    conventions: CsvConventions = CsvConventions()

    def _ref(self, key: str, ref: str) -> int:
        """Column index of a reference (header name or ``#N``)."""
        if ref.startswith("#") and ref[1:].isdigit():
            i = int(ref[1:])
            if i >= len(self.names):
                raise FormatError(f"{self.path}: --columns {key}={ref}: column index out of range; "
                                  f"the file has {len(self.names)} columns (#0..#{len(self.names) - 1})")
            return i
        hits = [i for i, n in enumerate(self.names) if n == ref]
        if len(hits) > 1:
            where = ", ".join(f"#{i}" for i in hits)
            raise FormatError(f"{self.path}: column name {ref!r} appears {len(hits)} times in the "
                              f"header ({where}); map the one you mean by 0-based index, e.g. "
                              f"--columns {key}=#{hits[0]}")
        if not hits:
            raise FormatError(f"{self.path}: --columns names columns not in the file: {key}={ref}; "
                              f"the header has {', '.join(self.names)}")
        return hits[0]

    def _block(self, canonical: str) -> int | None:
        for block, members in (("p", POSITION), ("q", _QUAT_BLOCK[self.conventions.quat_order]),
                               ("m", MATRIX)):
            if canonical in members and block in self.mapping:
                first = self._ref(block, self.mapping[block])
                if first + BLOCKS[block] > len(self.names):
                    raise FormatError(
                        f"{self.path}: --columns {block}={self.mapping[block]}: the block needs "
                        f"{BLOCKS[block]} columns from #{first}, the file has {len(self.names)}")
                return first + members.index(canonical)
        return None

    def col(self, canonical: str, strict: bool = True) -> int | None:
        """Column index of a canonical name, or None. ``strict=False`` answers -1 for a default
        name that the header repeats (present, but to be mapped by index)."""
        if canonical in self.mapping:
            return self._ref(canonical, self.mapping[canonical])
        block = self._block(canonical)
        if block is not None:
            return block
        n = self.names.count(canonical)
        if n > 1 and not strict:
            return -1
        return self._ref(canonical, canonical) if n else None

    def has(self, group: tuple[str, ...]) -> bool:
        return all(self.col(c, strict=False) is not None for c in group)

    def _mapped(self, group: tuple[str, ...]) -> bool:
        blocks = {"p": POSITION, "q": QUAT, "m": MATRIX}
        return any(c in self.mapping for c in group) or any(
            b in self.mapping and set(g) & set(group) for b, g in blocks.items())

    def no_streams(self) -> str:
        """Why the file offers no stream (for a header without force or pose columns)."""
        return (f"{self.path}: no force (fx, fy, fz) or pose (x, y, z with an orientation, or "
                f"m00..m33) columns; the header has {', '.join(self.names)}; map them with "
                "--columns")

    def streams(self) -> list[str]:
        """The streams the file offers: force if fx, fy, fz are there; pose if x, y, z or a
        whole matrix are there, or pose columns were mapped (then read_csv says what is
        missing)."""
        out = []
        if self.has(FORCE):
            out.append("force")
        if self.has(POSITION) or self.has(MATRIX) or self._mapped(POSITION + QUAT + EULER + ROTVEC + MATRIX):
            out.append("pose")
        return out


def _incomplete_torque(h: CsvHeader) -> None:
    """Refuse a header naming some torque columns but not all three (or one twice): reading
    it as 'no torque' would store zeros for the torque the file holds."""
    for c in TORQUE:
        h.col(c)  # strict: a repeated name that is used is refused, naming its indices
    missing = [c for c in TORQUE if h.col(c) is None]
    raise FormatError(f"{h.path}: torque columns incomplete: no {', '.join(missing)} (the header has "
                      f"{', '.join(h.names)}); give tx, ty, tz or none of them")


def read_header(path: str | Path, columns: dict[str, str] | None = None,
                conventions: CsvConventions | None = None) -> CsvHeader:
    """The header of a CSV file; ``conventions`` (or the plain ``columns`` mapping) say how
    to read it. Refuses mapped names or indices that are not in the file."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    conv = conventions if conventions is not None else CsvConventions(tuple((columns or {}).items()))
    conv.check()
    try:  # utf-8-sig: the byte-order mark spreadsheets write is not part of the first name
        with path.open(encoding="utf-8-sig", newline="") as fh:
            first = fh.readline()
    except UnicodeDecodeError as err:
        raise FormatError(f"{path}: not UTF-8 text (byte {err.start}); save the CSV as UTF-8"
                          ) from None
    if not first.strip():
        raise FormatError(f"{path}: empty CSV file (no header row)")
    delimiter = max(",;\t", key=first.count)
    names = tuple(n.strip() for n in next(csv.reader([first], delimiter=delimiter)))
    while names and not names[-1]:  # a trailing delimiter names no column (rows may end so too)
        names = names[:-1]
    mapping = conv.mapping
    missing = [f"{k}={v}" for k, v in mapping.items()
               if not (v.startswith("#") and v[1:].isdigit()) and v not in names]
    if missing:
        raise FormatError(f"{path}: --columns names columns not in the file: "
                          f"{', '.join(missing)}; the header has {', '.join(names)}")
    h = CsvHeader(path, names, delimiter, mapping, conv)
    for key in mapping:
        if key in BLOCKS:
            h._block({"p": "x", "q": "qx", "m": "m00"}[key])
        else:
            h.col(key)
    return h


def _load(header: CsvHeader, rows: Rows, idx: list[int], dtype: type) -> np.ndarray:
    uniq, inverse = np.unique(np.asarray(idx, dtype=np.int64), return_inverse=True)
    if not rows.lines:
        return np.zeros((0, len(idx)), dtype=dtype)
    try:
        got: np.ndarray = np.loadtxt(rows.lines, delimiter=header.delimiter, quotechar='"',
                                     usecols=[int(i) for i in uniq], dtype=dtype, ndmin=2,
                                     comments=None)
    except ValueError as err:
        raise FormatError(f"{header.path}: {_cell_error(header, rows, str(err))}") from None
    return got[:, inverse.ravel()]


def _cell_error(h: CsvHeader, rows: Rows, message: str) -> str:
    """numpy's "could not convert string 'x' to float64 at row R, column C" in file lines."""
    import re

    m = re.search(r"string '(.*)' to \w+ at row (\d+), column (\d+)", message)
    if m is None:
        return f"non-numeric cell ({message})"  # numpy's wording changed: its own message
    cell, row, col = m.group(1), int(m.group(2)), int(m.group(3))
    name = h.names[col - 1] if 0 < col <= len(h.names) else f"#{col - 1}"
    hint = " (a decimal comma? write 1.5, not 1,5)" if "," in cell else ""
    what = "empty" if not cell.strip() else f"{cell!r}, not a number"
    return f"non-numeric cell on line {int(rows.line_no[row])}, column {name!r}: {what}{hint}"


@dataclass(frozen=True)
class _PoseLayout:
    kind: str  # quat, euler, rotvec, matrix, none
    cols: list[int]
    text: str


def _missing(h: CsvHeader, group: tuple[str, ...]) -> list[str]:
    return [c for c in group if h.col(c, strict=False) is None]


def _pose_layout(h: CsvHeader) -> _PoseLayout:
    """Which columns make the pose and how; refuses a pose without orientation (or without
    position), naming what is missing."""
    conv = h.conventions
    kind = conv.orientation
    header = ", ".join(h.names)
    for c in POSITION + QUAT + EULER + ROTVEC + MATRIX:
        h.col(c)  # a repeated header name is refused here, naming its indices
    if kind == "auto":
        complete = [k for k, g in _GROUPS.items() if h.has(g)]
        if len(complete) > 1:
            raise InputError(f"{h.path}: several orientations in the columns: "
                             f"{'; '.join(_GROUP_TEXT[k] for k in complete)}; choose one with "
                             f"--orientation {'|'.join(complete)}")
        if not complete:
            partial = [k for k, g in _GROUPS.items() if len(_missing(h, g)) < len(g)]
            if partial and partial[0] != "matrix":
                k = partial[0]
                raise InputError(f"{h.path}: orientation columns {_GROUP_TEXT[k]} are incomplete: "
                                 f"{', '.join(_missing(h, _GROUPS[k]))} missing; the header has "
                                 f"{header}; map them with --columns")
            miss = _missing(h, POSITION)
            what = (f"pose columns {', '.join(c for c in POSITION if c not in miss)} have no "
                    "orientation" if len(miss) < 3 else "no pose columns")
            raise InputError(
                f"{h.path}: {what}: none of qx, qy, qz, qw (quaternion), a, b, c (KUKA A, B, C), "
                f"rx, ry, rz (rotation vector) or m00..m33 (4x4 matrix) are in the header "
                f"({header}); map them with --columns (e.g. qx=NAME, q=#4, m=#1), or pass "
                "--orientation none for a position-only log (identity orientation)")
        kind = complete[0]
    if kind != "none":
        miss = _missing(h, _GROUPS[kind])
        if miss:
            raise InputError(f"{h.path}: --orientation {kind}: columns {', '.join(miss)} missing "
                             f"({_GROUP_TEXT[kind]}); the header has {header}; map them with --columns")
    if kind != "matrix":
        miss = _missing(h, POSITION)
        if miss:
            raise InputError(f"{h.path}: pose position columns {', '.join(miss)} missing; the "
                             f"header has {header}; map them with --columns (e.g. x=NAME or p=#1)")
    group = POSITION + (() if kind in ("none", "matrix") else _GROUPS[kind])
    if kind == "matrix":
        group = MATRIX
    cols = [h.col(c) for c in group]
    angle = conv.angle_unit or ("deg" if kind == "euler" else "rad")
    text = {
        "quat": "x y z qx qy qz qw",
        "euler": f"x y z + KUKA A B C in {angle} (R = Rz(A) Ry(B) Rx(C))",
        "rotvec": f"x y z + rotation vector rx ry rz in {angle}",
        "matrix": ("4x4 matrix m00..m33" if conv.matrix_order == "row"
                   else "4x4 matrix, 16 values column-major"),
        "none": "x y z, no orientation (identity, --orientation none)",
    }[kind]
    return _PoseLayout(kind, [int(c) for c in cols if c is not None], text)


def _time_source(h: CsvHeader, start_ns: int | None) -> str:
    """How the file gives its times (refusing a file without, or with two ways)."""
    conv = h.conventions
    t_col, tns_col = h.col("t"), h.col("t_ns")
    if conv.rate_hz is not None:
        if t_col is not None or tns_col is not None:
            name = h.names[t_col if t_col is not None else tns_col or 0]
            raise InputError(f"{h.path}: --rate is for files without a time column, and this one "
                             f"has {name!r}; drop --rate (or map the time with --columns)")
        start = f" from {start_ns} ns" if start_ns else ""
        return f"rate {conv.rate_hz:g} Hz{start}"
    if t_col is not None:
        return f"t ({conv.time_unit or 's'})"
    if tns_col is not None:
        if conv.time_unit not in (None, "ns"):
            raise InputError(f"{h.path}: --time-unit {conv.time_unit} is for the 't' column; the "
                             f"time here is {h.names[tns_col]!r} (t_ns, integer ns): map it as "
                             f"--columns t={h.names[tns_col]} to read it in {conv.time_unit}")
        return "t_ns"
    raise FormatError(f"{h.path}: no time column 't' (s) or 't_ns'; the header has "
                      f"{', '.join(h.names)}; map one with --columns t=NAME (and --time-unit), "
                      "or give --rate HZ for a fixed-rate log")


def _times(h: CsvHeader, rows: Rows, first: int, start_ns: int | None) -> NDArray[np.int64]:
    """Time stamps of a block whose first row is the file's row ``first`` (0-based)."""
    conv = h.conventions
    if conv.rate_hz is not None:
        return rate_times(len(rows.lines), conv.rate_hz, start_ns, first=first)
    t_col = h.col("t")
    if t_col is not None:
        where = f"{h.path}: time column {h.names[t_col]!r}"
        return decimal_to_ns(_load(h, rows, [t_col], str)[:, 0], conv.time_unit or "s", where,
                             rows.line_no)
    return _load(h, rows, [int(h.col("t_ns") or 0)], np.int64)[:, 0]


def _pose(h: CsvHeader, layout: _PoseLayout, v: NDArray[np.float64], line_no: NDArray[np.int64]
          ) -> NDArray[np.float64]:
    """(N, 7) positions in mm and quaternions x, y, z, w from the layout's values."""
    conv = h.conventions
    scale = _SCALE[conv.length_unit]
    where = str(h.path)
    if layout.kind == "matrix":
        p, q = from_matrices(v, conv.matrix_order, where, line_no)
        return np.hstack([p * scale, q])
    p = v[:, :3] * scale
    degrees = (conv.angle_unit or ("deg" if layout.kind == "euler" else "rad")) == "deg"
    if layout.kind == "quat":
        q = from_quaternions(v[:, 3:], where, line_no=line_no)
    elif layout.kind == "euler":
        q = from_euler_kuka(v[:, 3:], degrees, where, line_no)
    elif layout.kind == "rotvec":
        q = from_rotvecs(v[:, 3:], degrees, where, line_no)
    else:
        q = np.tile([0.0, 0.0, 0.0, 1.0], (v.shape[0], 1))
    return np.hstack([p, q])


class LogSink(Protocol):
    """Where :func:`stream_csv` puts a stream's samples, block by block (a session's
    columns, or memory)."""

    def append(self, log: ForceLog | PoseLog) -> None: ...


class _Memory:
    """A stream's blocks kept in memory, joined into one log by :meth:`log`."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.blocks: list[ForceLog | PoseLog] = []

    def append(self, log: ForceLog | PoseLog) -> None:
        self.blocks.append(log)

    def log(self) -> ForceLog | PoseLog:
        b = self.blocks
        t = np.concatenate([x.t_ns for x in b]) if b else np.zeros(0, np.int64)
        if self.kind == "force":
            f = [x for x in b if isinstance(x, ForceLog)]
            return ForceLog(t, _stack([x.force for x in f], 3), _stack([x.torque for x in f], 3))
        p = [x for x in b if isinstance(x, PoseLog)]
        return PoseLog(t, _stack([x.position for x in p], 3), _stack([x.orientation for x in p], 4))


def _stack(parts: list[NDArray[np.float64]], width: int) -> NDArray[np.float64]:
    return np.concatenate(parts) if parts else np.zeros((0, width))


@dataclass
class _Stream:
    """One stream of the file (force or pose) as it is read."""

    kind: str
    what: str
    cols: slice  # its columns among the values read
    tidy: TidyStream
    sink: LogSink
    held: list[tuple[NDArray[np.int64], NDArray[np.float64]]] = field(default_factory=list)
    lo: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.inf))
    hi: NDArray[np.float64] = field(default_factory=lambda: np.full(3, -np.inf))
    count: int = 0

    def put(self, t: NDArray[np.int64], v: NDArray[np.float64]) -> None:
        """Tidied rows (force: force and torque; pose: position and quaternion)."""
        if not t.size:
            return
        self.count += t.size
        if self.kind == "force":
            self.sink.append(ForceLog(t, v[:, :3].copy(), v[:, 3:].copy()))
            return
        self.lo, self.hi = np.minimum(self.lo, v[:, :3].min(0)), np.maximum(self.hi, v[:, :3].max(0))
        self.sink.append(PoseLog(t, v[:, :3].copy(), v[:, 3:].copy()))


@dataclass(frozen=True)
class CsvRead:
    """What :func:`stream_csv` read: each stream's source text and samples, and warnings."""

    sources: dict[str, str]
    counts: dict[str, int]
    warnings: list[str]


def stream_csv(
    path: str | Path,
    sinks: dict[str, LogSink],
    *,
    conventions: CsvConventions,
    drop_nonfinite: bool = False,
    strict_time: bool = True,
    start_ns: int | None = None,
    block_bytes: int | None = None,
) -> CsvRead:
    """The force and/or pose logs of a CSV file (those ``sinks`` names) into the sinks, in
    blocks of about ``block_bytes`` of text (default
    :data:`lmaps.formats.csv_lines.BLOCK_BYTES`): memory bounded by the block, not the file.

    The samples, sources and warnings are those of reading the whole file at once, and so
    is every refusal on a file with one problem; on a file with several, the first one in
    file order is named (a NaN or time going backwards after all lines are read, with the
    counts of the whole file). One thing is judged on the first block alone: the hint that
    the time column may be in ms (from its median interval). With ``strict_time`` off
    (``--sort-time``) the streams are held and sorted in memory at the end.
    """
    h = read_header(path, conventions=conventions)
    conv = h.conventions
    warnings: list[str] = []
    kinds = [s for s in h.streams() if s in sinks]
    if not kinds:
        raise FormatError(h.no_streams())
    layout = _pose_layout(h) if "pose" in kinds else None
    t_desc = _time_source(h, start_ns)
    has_torque = "force" in kinds and h.has(TORQUE)
    if "force" in kinds and not has_torque and any(c in h.names or c in conv.mapping for c in TORQUE):
        _incomplete_torque(h)
    cols: list[int] = []
    if "force" in kinds:
        cols += [int(h.col(c) or 0) for c in FORCE + (TORQUE if has_torque else ())]
    n_force = len(cols)
    if layout is not None:
        cols += layout.cols
    streams = [_Stream(k, f"{h.path} {k}", slice(0, n_force) if k == "force" else slice(n_force, None),
                       TidyStream(f"{h.path} {k}", drop_nonfinite, lines=True, strict_time=strict_time),
                       sinks[k]) for k in kinds]
    rows_read = 0
    hint: str | None = None
    for rows in row_blocks(h.path, len(h.names), h.delimiter, block_bytes):
        t = _times(h, rows, rows_read, start_ns)
        values = _load(h, rows, cols, np.float64)
        if not rows_read and conv.time_unit is None and conv.rate_hz is None and h.col("t") is not None:
            hint = slow_rate_hint(t, "s", f"{h.path}: time column {h.names[h.col('t') or 0]!r}")
        rows_read += t.size
        raws = [values[:, s.cols] for s in streams]
        finite = [s.tidy.check(t, raw, rows.line_no) for s, raw in zip(streams, raws, strict=True)]
        if any(s.tidy.refused for s in streams):
            continue  # the refusal is raised once every line is counted
        for s, raw, ok in zip(streams, raws, finite, strict=True):
            if s.kind == "force":
                v = raw if has_torque else np.hstack([raw, np.zeros_like(raw)])
            else:
                assert layout is not None
                v = _pose(h, layout, raw, rows.line_no)
            if strict_time:
                s.put(*s.tidy.emit(t, v, ok))
            else:
                s.held.append((t, v))
    if not rows_read:
        raise FormatError(f"{h.path}: no data rows")
    if hint:
        warnings.append(hint)
    mapped = f", columns {format_columns(conv.columns)}" if conv.columns else ""
    sources: dict[str, str] = {}
    for s in streams:
        if s.kind == "force" and not has_torque:
            warnings.append(f"{h.path}: no torque columns (tx, ty, tz); torque set to zero")
        s.tidy.finish(warnings if strict_time else [])  # its refusal; sorted: tidy() warns
        if s.held:  # --sort-time: the whole stream, sorted
            t = np.concatenate([x[0] for x in s.held])
            v = np.concatenate([x[1] for x in s.held])
            s.held.clear()
            s.put(*tidy(s.what, t, v, warnings, drop_nonfinite=drop_nonfinite, strict_time=False))
        if s.kind == "force":
            sources["force"] = (f"{h.path} (CSV, time {t_desc}{'' if has_torque else ', no torque'}"
                                f"{mapped})")
            continue
        assert layout is not None
        unit = conv.length_unit
        if unit == "mm" and s.count > 10 and float(np.max(s.hi - s.lo)) < 2.0:
            warnings.append(f"{h.path}: positions span under 2 mm; if they are metres pass "
                            "--length-unit m")
        sources["pose"] = (f"{h.path} (CSV, {layout.text}, time {t_desc}, positions in "
                           f"{unit}{' -> mm x1000' if unit == 'm' else ''}{mapped})")
    return CsvRead(sources, {s.kind: s.count for s in streams}, warnings)


def read_csv(
    path: str | Path,
    *,
    columns: dict[str, str] | None = None,
    length_unit: str = "mm",
    drop_nonfinite: bool = False,
    strict_time: bool = True,
    want: tuple[str, ...] = ("force", "pose"),
    conventions: CsvConventions | None = None,
    start_ns: int | None = None,
    block_bytes: int | None = None,
) -> tuple[ForceLog | None, PoseLog | None, dict[str, str], list[str]]:
    """Force and/or pose logs of a CSV file, in memory; (force, pose, sources, warnings).

    ``conventions`` gives every CSV option; without it ``columns`` and ``length_unit`` are
    used with the defaults. ``start_ns`` is the first time of a fixed-rate (``--rate``) file.
    :func:`stream_csv` reads it (into a session's columns, for long logs).
    """
    if conventions is None:
        conventions = CsvConventions(tuple((columns or {}).items()), length_unit=length_unit)
    mem = {k: _Memory(k) for k in want}
    got = stream_csv(path, dict(mem), conventions=conventions, drop_nonfinite=drop_nonfinite,
                     strict_time=strict_time, start_ns=start_ns, block_bytes=block_bytes)
    force = mem["force"].log() if "force" in got.sources else None
    pose = mem["pose"].log() if "pose" in got.sources else None
    assert force is None or isinstance(force, ForceLog)
    assert pose is None or isinstance(pose, PoseLog)
    return force, pose, got.sources, got.warnings
