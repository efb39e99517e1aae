"""Tool paths from files: CSV with a header (columns x, y, z in mm) or .npy (N, 3) mm."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError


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
