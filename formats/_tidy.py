"""Checks shared by every reader: time order, duplicates, non-finite values."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError


def tidy(
    what: str,
    t_ns: NDArray[np.int64],
    values: NDArray[np.float64],
    warnings: list[str],
    *,
    drop_nonfinite: bool = False,
    strict_time: bool = True,
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Time-ordered rows without exact duplicates and without NaN/inf.

    Policy (documented in docs/ingest.md): rows with NaN/inf are refused, or dropped with a
    warning under ``drop_nonfinite``; time stamps going backwards are refused under
    ``strict_time`` (the default), else sorted (stable) with a warning; rows repeating both stamp and values are
    dropped with a warning; equal stamps with different values are kept in file order.
    """
    if t_ns.size == 0:
        raise InputError(f"{what}: the stream has no samples")
    values = values.reshape(t_ns.size, -1)
    finite = np.all(np.isfinite(values), axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        if not drop_nonfinite:
            raise InputError(f"{what}: NaN or inf in {bad.size} of {t_ns.size} samples (first "
                             f"at sample {int(bad[0])}); pass --drop-nonfinite to drop them")
        warnings.append(f"{what}: dropped {bad.size} samples with NaN or inf")
        t_ns, values = t_ns[finite], values[finite]
    if t_ns.size > 1:
        back = np.flatnonzero(np.diff(t_ns) < 0)
        if back.size:
            if strict_time:
                i = int(back[0])
                raise InputError(f"{what}: time stamps go backwards at sample {i + 1} "
                                 f"({int(t_ns[i])} -> {int(t_ns[i + 1])} ns); pass --sort-time to sort them")
            order = np.argsort(t_ns, kind="stable")
            t_ns, values = t_ns[order], values[order]
            warnings.append(f"{what}: {back.size} time stamps went backwards; sorted by time")
        same = np.flatnonzero((t_ns[1:] == t_ns[:-1]) & np.all(values[1:] == values[:-1], axis=1))
        if same.size:
            keep = np.ones(t_ns.size, dtype=bool)
            keep[same + 1] = False
            t_ns, values = t_ns[keep], values[keep]
            warnings.append(f"{what}: dropped {same.size} exact duplicate samples")
    return t_ns, values


class TidyStream:
    """:func:`tidy` over a stream handed in blocks, time order strict: the rows it keeps,
    block by block, and at :meth:`finish` its warnings and refusals, the same texts in the
    same order (a refusal stops the writing; the counting goes on, for its counts).

    Each block is :meth:`check`-ed (NaN/inf and time order, on the values as read), then,
    unless :attr:`refused`, :meth:`emit`-ted (the rows kept, duplicates judged on the values
    as stored: a reader may convert between the two). With ``lines``, refusals name the
    1-based file line each :meth:`check` is given, as CSV messages do; else the sample.
    Without ``strict_time`` only NaN/inf is checked (the caller sorts the whole stream).
    """

    def __init__(self, what: str, drop_nonfinite: bool, *, lines: bool = False,
                 strict_time: bool = True) -> None:
        self.what, self.drop, self.lines, self.strict = what, drop_nonfinite, lines, strict_time
        self.rows = 0  # rows given
        self.bad = 0  # rows with NaN/inf
        self.first_bad = -1  # its sample index, or file line
        self.kept = 0  # rows without NaN/inf (the samples the time check counts)
        self.back: tuple[int, int, int, int] | None = None  # sample or line, t before, t after, line before
        self.dups = 0
        self.last: tuple[int, int] | None = None  # time and line of the last row without NaN/inf
        self.prev: tuple[int, np.ndarray] | None = None  # the last row emitted, as stored

    @property
    def refused(self) -> bool:
        return bool(self.bad and not self.drop) or self.back is not None

    def check(self, t: NDArray[np.int64], v: NDArray[np.float64],
              line_no: NDArray[np.int64] | None = None) -> NDArray[np.bool_]:
        """Count the block's NaN/inf rows and find time going backwards; the finite rows."""
        finite = np.asarray(np.all(np.isfinite(v.reshape(t.size, -1)), axis=1))
        lines = line_no if line_no is not None else np.arange(self.rows, self.rows + t.size)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            if not self.bad:
                self.first_bad = int(lines[bad[0]]) if self.lines else self.rows + int(bad[0])
            self.bad += int(bad.size)
        self.rows += int(finite.size)
        if self.refused or not self.strict:
            return finite
        tk, lk = t[finite], lines[finite]
        if not tk.size:
            return finite
        if self.last is not None:
            tk = np.concatenate([np.array([self.last[0]], np.int64), tk])
            lk = np.concatenate([np.array([self.last[1]], np.int64), lk])
        back = np.flatnonzero(np.diff(tk) < 0)
        if back.size:
            i = int(back[0])
            at = int(lk[i + 1]) if self.lines else self.kept - (self.last is not None) + i + 1
            self.back = (at, int(tk[i]), int(tk[i + 1]), int(lk[i]))
            return finite
        self.last = (int(tk[-1]), int(lk[-1]))
        self.kept += int(finite.sum())
        return finite

    def emit(self, t: NDArray[np.int64], v: NDArray[np.float64], finite: NDArray[np.bool_]
             ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The block's rows to keep: ``v`` the block's values as stored, ``finite`` what
        :meth:`check` answered."""
        t, v = t[finite], v.reshape(t.size, -1)[finite]
        if not t.size:
            return t, v
        tt = t if self.prev is None else np.concatenate([np.array([self.prev[0]], np.int64), t])
        vv = v if self.prev is None else np.concatenate([self.prev[1][None, :], v])
        same = np.flatnonzero((tt[1:] == tt[:-1]) & np.all(vv[1:] == vv[:-1], axis=1))
        self.prev = (int(t[-1]), v[-1].copy())
        if same.size:
            keep = np.ones(tt.size, dtype=bool)
            keep[same + 1] = False
            if tt.size > t.size:
                keep = keep[1:]
            self.dups += int(same.size)
            t, v = t[keep], v[keep]
        return t, v

    def finish(self, warnings: list[str]) -> None:
        """Raise the stream's refusal, or add its warnings."""
        what = self.what
        if self.rows == 0:
            raise InputError(f"{what}: the stream has no samples")
        if self.bad:
            if not self.drop:
                first = f"on line {self.first_bad}" if self.lines else f"at sample {self.first_bad}"
                raise InputError(f"{what}: NaN or inf in {self.bad} of {self.rows} samples (first "
                                 f"{first}); pass --drop-nonfinite to drop them")
            warnings.append(f"{what}: dropped {self.bad} samples with NaN or inf")
        if self.back is not None:
            at, a, b, before = self.back
            if self.lines:
                raise InputError(f"{what}: time stamps go backwards on line {at} ({a} -> {b} ns, "
                                 f"line {before}); pass --sort-time to sort them")
            raise InputError(f"{what}: time stamps go backwards at sample {at} "
                             f"({a} -> {b} ns); pass --sort-time to sort them")
        if self.dups:
            warnings.append(f"{what}: dropped {self.dups} exact duplicate samples")
