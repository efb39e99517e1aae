"""Time columns of CSV logs: decimal text in s, ms, us or ns -> int64 ns, exactly.

A value that, read in the given unit, lies beyond the year 2100 is refused: robot logs put
epoch times in seconds (~1.7e9), milliseconds (~1.7e12), microseconds or nanoseconds, and a
column read in the wrong unit is either such a date or (the other way round) a recording of
implausible length, which is warned about.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError, InputError

__all__ = ["NS_PER", "check_plausible", "decimal_to_ns", "file_line", "rate_times", "seconds_to_ns"]

NS_PER = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
_DIGITS = {"s": 9, "ms": 6, "us": 3, "ns": 0}
_EPOCH_1990_S = 631_152_000.0
_EPOCH_2100_S = 4_102_444_800.0


def seconds_to_ns(text: np.ndarray, where: str = "time column") -> NDArray[np.int64]:
    """Decimal seconds as text -> int64 ns, exactly (no float rounding) unless in e-notation."""
    return decimal_to_ns(text, "s", where)


def decimal_to_ns(text: np.ndarray, unit: str, where: str = "time column",
                  line_no: NDArray[np.int64] | None = None) -> NDArray[np.int64]:
    """Decimal numbers in ``unit`` as text -> int64 ns, exactly unless in e-notation
    (digits below 1 ns are dropped).

    Refuses empty cells and anything but a signed decimal number (no NaN, inf, clock times
    or decimal commas), naming the file line of the first bad value: ``line_no`` gives each
    value's 1-based file line (default: value i on line i + 2, below a header on line 1).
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
        name = {"s": "seconds"}.get(unit, unit)
        raise FormatError(f"{where}: line {file_line(row, line_no)} has time "
                          f"{str(text[row])!r}, not a number of {name}")
    check_plausible(s, unit, where, line_no)
    plain = np.where(sci, "0", body)  # e-notation cells go through float64 below
    neg = np.char.startswith(s, "-")
    parts = np.char.partition(plain, ".")
    whole = np.where(parts[:, 0] == "", "0", parts[:, 0]).astype(np.int64)
    k = _DIGITS[unit]
    ns = whole * NS_PER[unit]
    if k:
        frac = np.char.ljust(parts[:, 2], k, "0").astype(f"U{k}")
        ns = ns + np.where(frac == "", "0", frac).astype(np.int64)
    ns = np.where(neg, -1, 1) * ns
    if sci.any():
        ns[sci] = np.round(s[sci].astype(np.float64) * NS_PER[unit]).astype(np.int64)
    return np.asarray(ns, dtype=np.int64)


def file_line(i: int, line_no: NDArray[np.int64] | None) -> int:
    """The 1-based file line of data value ``i`` (line i + 2 below a one-line header)."""
    return int(line_no[i]) if line_no is not None else i + 2


def check_plausible(text: np.ndarray, unit: str, where: str,
                    line_no: NDArray[np.int64] | None = None) -> None:
    """Refuse times that, read in ``unit``, lie beyond the year 2100 (one line naming the
    file line, header on line 1, the value and the unit that would make it a date between
    1990 and 2100)."""
    values = np.abs(text.astype(np.float64)) if text.size else np.zeros(0)
    seconds = values * (NS_PER[unit] * 1e-9)
    bad = np.flatnonzero(~(seconds <= _EPOCH_2100_S))
    if not bad.size:
        return
    i = int(bad[0])
    v = float(values[i])
    fits = [u for u in NS_PER if _EPOCH_1990_S <= v * NS_PER[u] * 1e-9 <= _EPOCH_2100_S]
    hint = (f"if it is epoch time in {fits[0]}, pass --time-unit {fits[0]}" if fits else
            "no time unit (s, ms, us, ns) makes it a date between 1990 and 2100")
    name = {"s": "seconds", "ms": "milliseconds", "us": "microseconds", "ns": "nanoseconds"}[unit]
    raise InputError(f"{where}: line {file_line(i, line_no)} has time {str(text[i])!r}, which read as {name} is "
                     f"the year {seconds[i] / 31_556_952 + 1970:.0f}, not a plausible time; {hint}")


def slow_rate_hint(t_ns: NDArray[np.int64], unit: str, where: str) -> str | None:
    """A warning when the median interval of a log in ``unit`` is over a second (a
    millisecond column read as seconds), else None."""
    if t_ns.size < 3 or unit != "s":
        return None
    dt = np.diff(t_ns)
    dt = dt[dt > 0]
    if dt.size and float(np.median(dt)) > 1e9:
        return (f"{where}: median sample interval {float(np.median(dt)) * 1e-9:.3g} s; if the "
                "time column is not in seconds pass --time-unit ms (or us, ns)")
    return None


def rate_times(n: int, rate_hz: float, start_ns: int | None, first: int = 0) -> NDArray[np.int64]:
    """t = start + i / rate for rows i = first .. first + n - 1 of a fixed-rate log (start
    0 when None), int64 ns."""
    t = np.rint(np.arange(first, first + n, dtype=np.float64) * 1e9 / rate_hz).astype(np.int64)
    return t + np.int64(start_ns or 0)
