"""Tool paths from files.

- :func:`read_path` (``lmaps simulate --path-file``): CSV with a header (columns x, y, z in mm)
  or .npy (N, 3) mm.
- :func:`read_milling_path` (``lmaps navigate skip``): a milling plan as a CSV of tool-centre
  positions, one point a line: ``x,y,z`` (mm) or ``t,x,y,z`` (t in s, non-decreasing; checked
  and kept, the times of a plan come from its feed speed). The header line (``x,y,z``,
  ``t,x,y,z``, columns in any order, names in any case) is optional; ``#`` starts a comment
  (whole lines or the rest of a line); blank lines are skipped. Refusals are one line naming
  the file and the 1-based file line: a missing or non-text file (:class:`FormatError`), a
  non-numeric cell, a line with another number of cells than the first, NaN or inf, times
  going backwards, fewer than 2 points (:class:`InputError`).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError, InputError


def read_path(path: str | Path) -> NDArray[np.float64]:
    """(N, 3) tool-centre positions in mm."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if path.suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise FormatError(f"{path}: not a readable .npy array ({err})") from err
    else:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise FormatError(f"{path}: empty file") from None
            missing = [c for c in ("x", "y", "z") if c not in header]
            if missing:
                raise FormatError(f"{path}: path CSV needs columns x, y, z (mm); missing {missing}")
            cols = [header.index(c) for c in ("x", "y", "z")]
            try:
                arr = np.array([[float(row[c]) for c in cols] for row in reader if row], dtype=float)
            except (ValueError, IndexError) as err:
                raise FormatError(f"{path}: bad number in path CSV ({err})") from err
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise FormatError(f"{path}: a path is (N, 3) positions in mm, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        row = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
        raise FormatError(f"{path}: non-finite position in row {row}")
    return arr


@dataclass(frozen=True, eq=False)
class MillingPath:
    """A milling plan read by :func:`read_milling_path`. points_mm : (N, 3) tool centres (mm);
    line_no : (N,) the 1-based file line of each point; t_s : (N,) the t column, or None."""

    points_mm: NDArray[np.float64]
    line_no: NDArray[np.int64]
    t_s: NDArray[np.float64] | None = None


_XYZ = ("x", "y", "z")


def _number(cell: str) -> float | None:
    try:
        return float(cell)
    except ValueError:
        return None


def _header(path: Path, line: int, cells: list[str]) -> list[int] | None:
    """Column indices of t (or -1), x, y, z for a header line; None for a data line."""
    values = [_number(c) for c in cells]
    if all(v is not None for v in values):
        return None
    names = [c.lower() for c in cells]
    if any(v is not None for v in values) or sorted(names) not in (sorted(_XYZ), sorted(("t", *_XYZ))):
        bad = next((c for c, v in zip(cells, values, strict=True) if v is None), cells[0])
        if any(v is not None for v in values):
            raise InputError(f"{path}: line {line}: {bad!r} is not a number (a milling path is x,y,z or t,x,y,z in mm)")
        raise InputError(
            f"{path}: line {line}: header {','.join(cells)!r}: a milling path's columns are x,y,z or t,x,y,z (mm, s)"
        )
    return [names.index("t") if "t" in names else -1, *(names.index(c) for c in _XYZ)]


def read_milling_path(path: str | Path) -> MillingPath:
    """A milling plan from a CSV of tool-centre positions (see the module notes)."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file")
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, not a path CSV")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a text CSV file (give x,y,z lines in mm, or a session file)") from None
    if "\0" in text:
        raise FormatError(f"{path}: not a text CSV file (give x,y,z lines in mm, or a session file)")
    cols: list[int] | None = None
    width = 0
    rows: list[list[float]] = []
    lines: list[int] = []
    for k, raw in enumerate(text.splitlines(), start=1):
        body = raw.split("#", 1)[0].strip()
        if not body:
            continue
        cells = [c.strip() for c in body.split(",")]
        if cells and cells[-1] == "" and len(cells) > 1:  # a trailing delimiter
            cells.pop()
        if not width:
            if len(cells) not in (3, 4):
                raise InputError(
                    f"{path}: line {k} has {len(cells)} cells; a milling path is x,y,z or t,x,y,z (mm, s) a line"
                )
            width = len(cells)
            cols = _header(path, k, cells)
            if cols is not None:
                continue
            cols = [0, 1, 2, 3] if width == 4 else [-1, 0, 1, 2]
        if len(cells) != width:
            hint = " (a decimal comma? write 1.5, not 1,5)" if len(cells) > width else ""
            raise InputError(f"{path}: line {k} has {len(cells)} cells, the first line {width}{hint}")
        values = [_number(c) for c in cells]
        bad = next((i for i, v in enumerate(values) if v is None), None)
        if bad is not None:
            what = "an empty cell" if not cells[bad] else f"{cells[bad]!r} is not a number"
            raise InputError(f"{path}: line {k}: {what}")
        finite = [float(v) for v in values if v is not None]
        if not all(math.isfinite(v) for v in finite):
            raise InputError(f"{path}: line {k}: {body!r} holds NaN or inf; a milling path is finite mm")
        assert cols is not None
        rows.append([finite[c] if c >= 0 else 0.0 for c in cols])
        lines.append(k)
    if len(rows) < 2:
        n = len(rows)
        raise InputError(
            f"{path}: {n} point{'' if n == 1 else 's'}; a milling path needs at least 2 (x,y,z in mm, one a line)"
        )
    arr = np.asarray(rows, dtype=np.float64)
    line_no = np.asarray(lines, dtype=np.int64)
    t = arr[:, 0].copy() if cols is not None and cols[0] >= 0 else None
    if t is not None:
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size:
            i = int(back[0]) + 1
            raise InputError(
                f"{path}: line {int(line_no[i])}: t = {float(t[i])!r} s goes back from {float(t[i - 1])!r} s "
                f"(line {int(line_no[i - 1])}); the t column must not decrease"
            )
    return MillingPath(np.ascontiguousarray(arr[:, 1:]), line_no, t)
