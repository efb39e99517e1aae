"""CSV force and pose logs with a header row.

Default column names (override with ``columns={"fx": "Force_X", ...}``, on the command line
``--columns fx=Force_X,t=time``):

- time: ``t`` in seconds (parsed exactly from its decimal text) or ``t_ns`` integer ns;
- position: ``x, y, z`` in millimetres (``length_unit="m"`` for metres);
- orientation: ``qx, qy, qz, qw`` (unit quaternion; normalised, refused if far from unit);
- or a row-major 4x4 pose matrix ``m00 ... m33`` (translation in the length unit);
- force: ``fx, fy, fz`` in newtons; torque: ``tx, ty, tz`` in newton-metres.

A file may hold force, pose or both. Delimiters ``,``, ``;`` and tab are recognised.
"""

from __future__ import annotations

import csv
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._tidy import tidy
from lmaps.transforms import matrices_to_poses, normalise_quaternions
from lmaps.types import ForceLog, PoseLog

POSITION = ("x", "y", "z")
QUAT = ("qx", "qy", "qz", "qw")
FORCE = ("fx", "fy", "fz")
TORQUE = ("tx", "ty", "tz")
MATRIX = tuple(f"m{i}{j}" for i in range(4) for j in range(4))
CANONICAL = ("t", "t_ns", *POSITION, *QUAT, *FORCE, *TORQUE, *MATRIX)
_SCALE = {"mm": 1.0, "m": 1000.0}


def parse_columns(text: str | None) -> dict[str, str]:
    """``"fx=Force_X,t=time"`` -> ``{"fx": "Force_X", "t": "time"}``."""
    out: dict[str, str] = {}
    for part in (text or "").split(","):
        if not part.strip():
            continue
        key, sep, value = part.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not value or key not in CANONICAL:
            raise InputError(f"--columns: expected NAME=COLUMN with NAME one of "
                             f"{', '.join(CANONICAL[:15])}, m00..m33; got {part.strip()!r}")
        out[key] = value
    return out


@dataclass(frozen=True)
class CsvHeader:
    path: Path
    names: tuple[str, ...]
    delimiter: str
    mapping: dict[str, str] = field(default_factory=dict)

    def col(self, canonical: str) -> int | None:
        name = self.mapping.get(canonical, canonical)
        return self.names.index(name) if name in self.names else None

    def has(self, group: tuple[str, ...]) -> bool:
        return all(self.col(c) is not None for c in group)

    def streams(self) -> list[str]:
        out = []
        if self.has(FORCE):
            out.append("force")
        if self.has(POSITION + QUAT) or self.has(MATRIX):
            out.append("pose")
        return out


def read_header(path: str | Path, columns: dict[str, str] | None = None) -> CsvHeader:
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    with path.open(newline="") as fh:
        first = fh.readline()
    if not first.strip():
        raise FormatError(f"{path}: empty CSV file (no header row)")
    delimiter = max(",;\t", key=first.count)
    names = tuple(n.strip() for n in next(csv.reader([first], delimiter=delimiter)))
    mapping = dict(columns or {})
    missing = [f"{k}={v}" for k, v in mapping.items() if v not in names]
    if missing:
        raise FormatError(f"{path}: --columns names columns not in the file: "
                          f"{', '.join(missing)}; the header has {', '.join(names)}")
    return CsvHeader(path, names, delimiter, mapping)


def seconds_to_ns(text: np.ndarray, where: str = "time column") -> np.ndarray:
    """Decimal seconds as text -> int64 ns, exactly (no float rounding) unless in e-notation.

    Refuses empty cells and anything but a signed decimal number (no NaN, inf, clock times
    or decimal commas), naming the first bad row.
    """
    s = np.char.strip(text.astype(str))
    if s.size == 0:
        return np.zeros(0, dtype=np.int64)
    body = np.char.lstrip(s, "+-")
    lower = np.char.lower(body)
    sci = np.char.find(lower, "e") >= 0
    mantissa = np.where(sci, np.char.partition(lower, "e")[..., 0], body)
    digits = np.char.replace(mantissa, ".", "", count=1)
    ok = (np.char.str_len(s) - np.char.str_len(body) <= 1) & np.char.isdigit(digits)
    if sci.any():
        exponent = np.char.lstrip(np.char.partition(lower, "e")[..., 2], "+-")
        ok &= ~sci | np.char.isdigit(exponent)
    if not ok.all():
        row = int(np.flatnonzero(~ok)[0])
        raise FormatError(f"{where}: row {row + 1} has time {str(text[row])!r}, not a number of seconds")
    plain = np.where(sci, "0", body)  # e-notation cells go through float64 below
    neg = np.char.startswith(s, "-")
    parts = np.char.partition(plain, ".")
    whole = np.where(parts[:, 0] == "", "0", parts[:, 0]).astype(np.int64)
    frac = np.char.ljust(parts[:, 2], 9, "0").astype("U9")
    frac = np.where(frac == "", "0", frac).astype(np.int64)
    ns = np.where(neg, -1, 1) * (whole * 1_000_000_000 + frac)
    if sci.any():
        ns[sci] = np.round(s[sci].astype(np.float64) * 1e9).astype(np.int64)
    return np.asarray(ns, dtype=np.int64)


def _load(header: CsvHeader, idx: list[int], dtype: type) -> np.ndarray:
    try:
        with warnings.catch_warnings():  # a header-only file is reported as "no data rows"
            warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
            return np.loadtxt(header.path, delimiter=header.delimiter, skiprows=1, usecols=idx,
                              dtype=dtype, ndmin=2, comments=None)
    except ValueError as err:
        msg = str(err).replace(", column", ", file column")
        raise FormatError(f"{header.path}: non-numeric or missing cell ({msg})") from err


def read_csv(
    path: str | Path,
    *,
    columns: dict[str, str] | None = None,
    length_unit: str = "mm",
    drop_nonfinite: bool = False,
    strict_time: bool = True,
    want: tuple[str, ...] = ("force", "pose"),
) -> tuple[ForceLog | None, PoseLog | None, dict[str, str], list[str]]:
    """Force and/or pose logs of a CSV file; (force, pose, sources, warnings)."""
    h = read_header(path, columns)
    warnings: list[str] = []
    streams = [s for s in h.streams() if s in want]
    if not streams:
        raise FormatError(
            f"{h.path}: no force (fx, fy, fz) or pose (x, y, z, qx, qy, qz, qw or m00..m33) "
            f"columns; the header has {', '.join(h.names)}; map them with --columns")
    if h.col("t_ns") is not None:
        t = _load(h, [h.col("t_ns") or 0], np.int64)[:, 0]
        t_desc = "t_ns"
    elif h.col("t") is not None:
        t = seconds_to_ns(_load(h, [h.col("t") or 0], str)[:, 0], f"{h.path}: time column")
        t_desc = "t (s)"
    else:
        raise FormatError(f"{h.path}: no time column 't' (s) or 't_ns'; the header has "
                          f"{', '.join(h.names)}; map one with --columns t=NAME")
    if t.size == 0:
        raise FormatError(f"{h.path}: no data rows")
    sources: dict[str, str] = {}
    force = pose = None
    if "force" in streams:
        has_torque = h.has(TORQUE)
        cols = [h.col(c) or 0 for c in FORCE + (TORQUE if has_torque else ())]
        v = _load(h, cols, np.float64)
        if not has_torque:
            warnings.append(f"{h.path}: no torque columns (tx, ty, tz); torque set to zero")
            v = np.hstack([v, np.zeros_like(v)])
        tt, v = tidy(f"{h.path} force", t, v, warnings, drop_nonfinite=drop_nonfinite,
                     strict_time=strict_time)
        force = ForceLog(tt, v[:, :3].copy(), v[:, 3:].copy())
        sources["force"] = f"{h.path} (CSV, time {t_desc}{'' if has_torque else ', no torque'})"
    if "pose" in streams:
        scale = _SCALE[length_unit]
        if h.has(POSITION + QUAT):
            v = _load(h, [h.col(c) or 0 for c in POSITION + QUAT], np.float64)
            layout = "x y z qx qy qz qw"
        else:
            v = _load(h, [h.col(c) or 0 for c in MATRIX], np.float64)
            layout = "4x4 matrix m00..m33"
        tt, v = tidy(f"{h.path} pose", t, v, warnings, drop_nonfinite=drop_nonfinite,
                     strict_time=strict_time)
        try:
            if v.shape[1] == 7:
                p, q = v[:, :3], normalise_quaternions(v[:, 3:])
            else:
                p, q = matrices_to_poses(v.reshape(-1, 4, 4))
        except InputError as err:
            raise InputError(f"{h.path}: {err}") from err
        p = p * scale
        if length_unit == "mm" and p.shape[0] > 10 and np.ptp(p, axis=0).max() < 2.0:
            warnings.append(f"{h.path}: positions span under 2 mm; if they are metres pass "
                            "--length-unit m")
        pose = PoseLog(tt, p, q)
        sources["pose"] = (f"{h.path} (CSV, {layout}, time {t_desc}, positions in "
                           f"{length_unit}{' -> mm x1000' if length_unit == 'm' else ''})")
    return force, pose, sources, warnings
