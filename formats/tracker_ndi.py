"""NDI tracker CSV exports (NDI Track / ToolBox, and the CAPI samples' logs): one row per
frame, one block of columns per tool.

A block starts at a column named for its tool (``Port 1: NDI 8700339 s/n:3A2B...``, or
``ToolInfo`` with the tool's ID and serial number in the rows) and holds, by name: ``Frame``
(or ``Frame#``), ``Face``, ``State`` (or ``TransformStatus``), ``Q0, Qx, Qy, Qz`` (the
rotation, scalar first), ``Tx, Ty, Tz`` (mm), ``Error`` (RMS, mm), the marker count and one
``State, Tx, Ty, Tz`` group per marker (read past, not used). Columns before the first block
(``Tools``, a host time) are ignored. Frames whose state is not ``OK`` (``Missing``,
``Disabled``, ...) are kept as invalid and counted by state. Times are the frame numbers at
the tracker's rate (60 Hz unless given), from the first frame in the file.
"""

from __future__ import annotations

import csv
import io
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError, InputError
from lmaps.formats.tracker import ToolTrack, TrackerFile

__all__ = ["DEFAULT_RATE_HZ", "is_ndi_csv", "read_ndi_csv"]

DEFAULT_RATE_HZ = 60.0
QUAT_TOL = 1e-3  # printed decimals: 4 give |q| within ~1e-4
_START = re.compile(r"^(port\s*\d+\b.*|tool\s*info)$", re.IGNORECASE)
_NAMES = {
    "frame": ("frame", "frame#"), "face": ("face", "face#"), "state": ("state", "transformstatus", "status"),
    "q0": ("q0",), "qx": ("qx",), "qy": ("qy",), "qz": ("qz",), "tx": ("tx",), "ty": ("ty",), "tz": ("tz",),
    "error": ("error",), "port": ("porthandle", "port handle"),
}
_REQUIRED = ("frame", "state", "q0", "qx", "qy", "qz", "tx", "ty", "tz")


def is_ndi_csv(head: str) -> bool:
    """Whether the first line of a text file is an NDI export's header (a tool block)."""
    cells = [c.strip() for c in head.splitlines()[0].split(",")] if head else []
    low = {c.lower() for c in cells}
    return any(_START.match(c) for c in cells) and {"q0", "qx", "tx"} <= low


@dataclass(frozen=True)
class _Block:
    name: str
    start: int
    cols: dict[str, int]


def _blocks(header: list[str], where: str) -> list[_Block]:
    starts = [i for i, c in enumerate(header) if _START.match(c.strip())]
    if not starts:
        raise FormatError(f"{where}: line 1: no tool block (a column 'Port N: ...' or 'ToolInfo')")
    out = []
    for k, s in enumerate(starts):
        end = starts[k + 1] if k + 1 < len(starts) else len(header)
        cols: dict[str, int] = {}
        for i in range(s + 1, end):
            name = header[i].strip().lower()
            for key, spelled in _NAMES.items():
                if name in spelled and key not in cols:
                    cols[key] = i
                    break
        title = header[s].strip()
        missing = [k for k in _REQUIRED if k not in cols]
        if missing:
            has = ", ".join(header[i].strip() for i in range(s + 1, end)) or "nothing"
            raise FormatError(f"{where}: line 1: the block of {title} is cut short: no "
                              f"{', '.join(m.capitalize() for m in missing)} (it has {has})")
        out.append(_Block(title, s, cols))
    return out


def _numbers(cells: NDArray[np.str_], use: NDArray[np.bool_], what: str, where: str,
             lines: NDArray[np.int64]) -> NDArray[np.float64]:
    """Cells -> floats where ``use``, NaN elsewhere; refuses a cell that is not a number."""
    text = np.where(use, np.char.strip(cells), "nan")
    try:
        return text.astype(np.float64)
    except ValueError:
        for i in np.flatnonzero(use):
            try:
                float(text[i])
            except ValueError:
                raise InputError(f"{where}: line {int(lines[i])}: {what} = {str(cells[i])!r} is not a number"
                                 ) from None
        raise


def read_ndi_csv(path: str | Path, rate_hz: float = DEFAULT_RATE_HZ) -> TrackerFile:
    """Every tool of an NDI CSV export (see the module); refuses a cut-short block or row, a
    non-number in a valid frame, a rotation that is not a unit quaternion and frame numbers
    that go backwards, naming the line."""
    path = Path(path)
    where = str(path)
    if not rate_hz > 0:
        raise InputError(f"{where}: the tracker rate must be positive (--rate), got {rate_hz}")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as err:
        raise FormatError(f"{where}: not a text file (byte {err.start} is not UTF-8)") from None
    rows = list(csv.reader(io.StringIO(text)))
    lines = np.arange(1, len(rows) + 1, dtype=np.int64)
    keep = [i for i, r in enumerate(rows) if any(c.strip() for c in r)]
    rows, lines = [rows[i] for i in keep], lines[keep]
    if not rows:
        raise FormatError(f"{where}: empty file")
    blocks = _blocks(rows[0], where)
    body, lines = rows[1:], lines[1:]
    need = max(max(b.cols.values()) for b in blocks) + 1
    short = [i for i, r in enumerate(body) if len(r) < need]
    if short:
        i = short[0]
        raise FormatError(f"{where}: line {int(lines[i])}: the row is cut short ({len(body[i])} of {need} columns)"
                          + (" (the file ends mid-row: truncated?)" if i == len(body) - 1 else ""))
    width = max((len(r) for r in body), default=need)
    cells = np.array([r + [""] * (width - len(r)) for r in body], dtype=str).reshape(len(body), width)
    tools = [_tool(b, cells, lines, where) for b in blocks]
    starts = [int(t[1]) for t in tools if t[1] is not None]
    frame0 = min(starts) if starts else 0
    out = []
    for track, _ in tools:
        t_ns = np.round((track.t_ns - frame0) * (1e9 / rate_hz)).astype(np.int64)
        out.append(ToolTrack(track.name, "tracker", t_ns, track.position, track.orientation, track.valid,
                             track.dropped, track.aliases))
    return TrackerFile(path, "ndi-csv", tuple(out), rate_hz)


def _tool(b: _Block, cells: NDArray[np.str_], lines: NDArray[np.int64], where: str
          ) -> tuple[ToolTrack, int | None]:
    """One block's frames; ``t_ns`` holds the frame numbers here (scaled by the caller)."""
    col = b.cols
    state = np.char.strip(cells[:, col["state"]])
    frame_text = np.char.strip(cells[:, col["frame"]])
    has_frame = frame_text != ""
    ok = (np.char.upper(state) == "OK") & has_frame
    dropped = Counter(str(s) or "(empty)" for s in state[~ok])
    frames = _numbers(frame_text, has_frame, f"{b.name} Frame", where, lines)
    rows = np.flatnonzero(has_frame)  # a frame without a number has no time: left out, counted above
    f = frames[rows]
    back = np.flatnonzero(np.diff(f) < 0)
    if back.size:
        i = rows[back[0] + 1]
        raise InputError(f"{where}: line {int(lines[i])}: {b.name}: the frame number goes backwards "
                         f"({f[back[0]]:.0f} -> {f[back[0] + 1]:.0f})")
    valid = ok[rows]
    v = {k: _numbers(cells[rows, col[k]], valid, f"{b.name} {k.capitalize()}", where, lines[rows])
         for k in ("q0", "qx", "qy", "qz", "tx", "ty", "tz")}
    q = np.column_stack([v["qx"], v["qy"], v["qz"], v["q0"]])
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(valid & ~(np.abs(norm - 1.0) <= QUAT_TOL))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{where}: line {int(lines[rows[i]])}: {b.name}: Q0, Qx, Qy, Qz = "
                         f"({', '.join(f'{x:.6g}' for x in (q[i, 3], *q[i, :3]))}) has norm {norm[i]:.6g}, "
                         f"not a unit quaternion (tolerance {QUAT_TOL:g})")
    q = q / np.where(valid, norm, 1.0)[:, None]
    p = np.column_stack([v["tx"], v["ty"], v["tz"]])
    aliases = _aliases(b, cells, rows)
    name = b.name if b.name.lower().replace(" ", "") != "toolinfo" else (aliases[0] if aliases else b.name)
    track = ToolTrack(name, "tracker", f.astype(np.int64), p, q, valid, tuple(sorted(dropped.items())), aliases)
    return track, int(f[0]) if f.size else None


def _aliases(b: _Block, cells: NDArray[np.str_], rows: NDArray[np.intp]) -> tuple[str, ...]:
    """Other names of a tool: its port number, its ROM / tool ID and the row's tool info."""
    out: list[str] = []
    m = re.match(r"port\s*(\d+)", b.name, re.IGNORECASE)
    if m:
        out += [m.group(1), f"Port {m.group(1)}"]
    rom = re.search(r"NDI\s+(\S+)", b.name)
    if rom:
        out.append(rom.group(1))
    for key in ("port",):
        if key in b.cols and rows.size:
            cell = str(cells[rows[0], b.cols[key]]).strip()
            if cell:
                out += [cell, cell.replace(":", " ").strip()]
    if b.name.lower().replace(" ", "") == "toolinfo" and rows.size:
        info = str(cells[rows[0], b.start]).strip()
        if info:
            out.insert(0, info)
            out.append(info.split()[0])
    return tuple(dict.fromkeys(out))
