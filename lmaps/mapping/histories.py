"""Feature lists stored as flat columnar run-length arrays.

Every voxel's history is the time-ordered list of its label *changes*: runs of one label
with the first and last time it was reported and how often. ``Histories`` holds all runs of
a map sorted by voxel and, within a voxel, by time, plus CSR offsets per voxel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

RUN_DTYPES: dict[str, type[np.generic]] = {
    "voxel": np.int64,
    "label": np.uint8,
    "t_first": np.float64,
    "t_last": np.float64,
    "count": np.uint32,
}
BYTES_PER_RUN = sum(np.dtype(t).itemsize for t in RUN_DTYPES.values())


@dataclass(frozen=True)
class Histories:
    """All runs of a map.

    voxel : (R,) int64 flat voxel index, sorted
    label : (R,) uint8 label code (never unknown)
    t_first, t_last : (R,) float64 seconds, first and last report of the run
    count : (R,) uint32 reports in the run
    """

    voxel: NDArray[np.int64]
    label: NDArray[np.uint8]
    t_first: NDArray[np.float64]
    t_last: NDArray[np.float64]
    count: NDArray[np.uint32]
    n_voxels: int

    @property
    def n_runs(self) -> int:
        return int(self.voxel.size)

    def offsets(self) -> NDArray[np.int64]:
        """(n_voxels + 1,) CSR offsets: runs of voxel v are ``offsets[v]:offsets[v+1]``."""
        counts = np.bincount(self.voxel, minlength=self.n_voxels)
        out = np.zeros(self.n_voxels + 1, dtype=np.int64)
        np.cumsum(counts, out=out[1:])
        return out

    def known(self) -> NDArray[np.bool_]:
        """(n_voxels,) voxels with a non-empty history."""
        mask = np.zeros(self.n_voxels, dtype=bool)
        mask[self.voxel] = True
        return mask

    def first_of_voxel(self) -> NDArray[np.bool_]:
        """(R,) True at the first run of each voxel."""
        m = np.ones(self.n_runs, dtype=bool)
        m[1:] = self.voxel[1:] != self.voxel[:-1]
        return m

    def last_of_voxel(self) -> NDArray[np.bool_]:
        """(R,) True at the last run of each voxel."""
        m = np.ones(self.n_runs, dtype=bool)
        m[:-1] = self.voxel[1:] != self.voxel[:-1]
        return m

    def of_voxel(self, flat: int) -> list[tuple[int, float, float, int]]:
        """The history of one voxel as (label, t_first, t_last, count) tuples."""
        lo, hi = np.searchsorted(self.voxel, [flat, flat + 1])
        return [
            (int(self.label[i]), float(self.t_first[i]), float(self.t_last[i]), int(self.count[i]))
            for i in range(lo, hi)
        ]

    def equals(self, other: Histories) -> bool:
        return self.n_voxels == other.n_voxels and all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in RUN_DTYPES
        )


class RunLog:
    """Append-only growable columns of closed runs (amortised O(1) appends)."""

    def __init__(self, capacity: int = 1024) -> None:
        self.n = 0
        self._cols = {k: np.empty(capacity, dtype=t) for k, t in RUN_DTYPES.items()}

    def append(
        self,
        voxel: NDArray[np.int64],
        label: NDArray[np.uint8],
        t_first: NDArray[np.float64],
        t_last: NDArray[np.float64],
        count: NDArray[np.uint32],
    ) -> None:
        m = int(voxel.size)
        if m == 0:
            return
        need = self.n + m
        cap = self._cols["voxel"].size
        if need > cap:
            new_cap = max(need, 2 * cap)
            for k, col in self._cols.items():
                grown = np.empty(new_cap, dtype=col.dtype)
                grown[: self.n] = col[: self.n]
                self._cols[k] = grown
        for k, v in zip(RUN_DTYPES, (voxel, label, t_first, t_last, count), strict=True):
            self._cols[k][self.n : need] = v
        self.n = need

    def column(self, name: str) -> NDArray[np.generic]:
        return self._cols[name][: self.n]

    @property
    def nbytes(self) -> int:
        return sum(c.nbytes for c in self._cols.values())
