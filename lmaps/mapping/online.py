"""A map that answers queries between insertions: the PTM and TFM kept up to date.

:class:`~lmaps.mapping.voxel_map.VoxelMap` keeps every voxel's open run dense and its closed
runs in a log; :meth:`VoxelMap.histories` sorts them all, so a query after each new entry
would cost O(runs log runs) every time. :class:`OnlineMap` enters through the same kernel and
keeps the projections a controller reads as dense volumes, updated from what an insertion
touched only:

- TFM (``last``): the open runs' labels, which the kernel keeps anyway;
- PTM (``last_occupied``): per voxel the label of its latest occupied run, empty if it only
  ever read empty, unknown without a history.

An insertion touches the runs it closed (appended to the log) and the open runs it began
(their ``t_first`` is an entry time of the batch, inside the box the entries' stencils
reach). The PTM of those voxels is brought up to date in time order: the closed runs first
(the latest occupied one per voxel wins), then the open run. The result equals
``project(voxel_map.histories(), "ptm")`` after every insertion (tests/mapping/test_online.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable
from lmaps.mapping.voxel_map import InsertReport, MapSettings, VoxelMap


@dataclass(frozen=True, eq=False)
class Changes:
    """The voxels whose PTM label an insertion changed: voxel (K,) flat indices, before and
    after (K,) uint8 codes."""

    voxel: NDArray[np.int64]
    before: NDArray[np.uint8]
    after: NDArray[np.uint8]

    def __len__(self) -> int:
        return int(self.voxel.size)


class OnlineMap:
    """A :class:`VoxelMap` with its PTM (and TFM) readable at any time (see the module notes)."""

    def __init__(self, grid: Grid, labels: LabelTable | None = None, settings: MapSettings | None = None) -> None:
        self.map = VoxelMap(grid, labels, settings)
        self._ptm = np.full(grid.n_voxels, UNKNOWN, dtype=np.uint8)

    @property
    def grid(self) -> Grid:
        return self.map.grid

    @property
    def labels(self) -> LabelTable:
        return self.map.labels

    @property
    def t_last(self) -> float:
        return self.map.t_last

    def ptm(self) -> NDArray[np.uint8]:
        """(n_voxels,) the PTM now: a read-only view, valid until the next insertion."""
        view = self._ptm.view()
        view.flags.writeable = False
        return view

    def tfm(self) -> NDArray[np.uint8]:
        """(n_voxels,) the TFM now (a copy)."""
        return self.map.tail_labels()

    def insert_batch(
        self,
        labels: ArrayLike,
        times: ArrayLike,
        positions: ArrayLike,
        directions: ArrayLike | None = None,
    ) -> tuple[InsertReport, Changes]:
        """Enter a timeline (as :meth:`VoxelMap.insert_batch`); returns its report and the
        voxels whose PTM changed."""
        m = self.map
        closed_before = m.n_closed
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        report = m.insert_batch(labels, times, positions, directions)
        if t.size == 0:
            return report, Changes(np.zeros(0, np.int64), np.zeros(0, np.uint8), np.zeros(0, np.uint8))
        c_voxel, c_label = m.closed_since(closed_before)
        opened = self._opened(np.asarray(positions, dtype=np.float64).reshape(-1, 3), float(t[0]))
        cand = np.unique(np.concatenate([c_voxel, opened]))
        before = self._ptm[cand].copy()
        ptm = self._ptm
        # closed runs in time order: the latest occupied one per voxel, then the empty ones
        occ = c_label != EMPTY
        if occ.any():
            v = c_voxel[occ][::-1]
            _, last = np.unique(v, return_index=True)
            ptm[v[last]] = c_label[occ][::-1][last]
        e = c_voxel[~occ]
        ptm[e] = np.where(ptm[e] == UNKNOWN, EMPTY, ptm[e])
        # then the open runs (later than any closed run of their voxel)
        tail = m.tail_labels_at(opened)
        ptm[opened] = np.where(tail == EMPTY, np.where(ptm[opened] == UNKNOWN, EMPTY, ptm[opened]), tail)
        after = ptm[cand]
        moved = before != after
        return report, Changes(cand[moved], before[moved], after[moved])

    def _opened(self, positions: NDArray[np.float64], t0: float) -> NDArray[np.int64]:
        """Flat indices of the voxels whose open run began at or after ``t0``, searched in the
        box the entries' stencils reach."""
        grid = self.grid
        if positions.shape[0] == 0:
            return np.zeros(0, np.int64)
        reach = self.map.stencils.reach + 1
        idx = np.floor(grid.to_voxel_coords(positions)).astype(np.int64)
        shape = np.asarray(grid.shape, dtype=np.int64)
        lo = np.clip(idx.min(axis=0) - reach, 0, shape)
        hi = np.clip(idx.max(axis=0) + reach + 1, 0, shape)
        if np.any(hi <= lo):
            return np.zeros(0, np.int64)
        box = tuple(slice(a, b) for a, b in zip(lo.tolist(), hi.tolist(), strict=True))
        began = self.map.tail_first_box(box)
        known = self.map.tail_labels_box(box) != UNKNOWN
        i, j, k = np.nonzero(known & (began >= t0))
        _, ny, nz = grid.shape
        out: NDArray[np.int64] = ((i + lo[0]) * ny + (j + lo[1])) * nz + (k + lo[2])
        return out
