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
