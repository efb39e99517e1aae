"""Region skipping: the parts of a milling plan the map already knows as empty.

Segment i of a path runs from ``path[i]`` to ``path[i + 1]``. It is *skippable* (a rapid
move instead of milling) when the active sphere swept along it lies entirely in voxels the
map knows as empty: no voxel that is not known empty (occupied, unknown, or beyond the
grid) has its centre within ``r + voxel * sqrt(3) / 2`` of the segment, r the active
radius. That extra half diagonal makes the swept *volume*, not only the voxel centres it
covers, lie inside empty voxel cubes; the check is a guaranteed lower bound, so a segment
is never skipped through material (it may be milled when it only grazes the bound).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY
from lmaps.navigation._field import DistanceField, segment_groups


@dataclass(frozen=True, eq=False)
class SkipPlan:
    """skippable : (N - 1,) bool per segment; length_mm : (N - 1,) float64;
    feed_mm_s, rapid_mm_s : the speeds the times are computed with."""

    skippable: NDArray[np.bool_]
    length_mm: NDArray[np.float64]
    feed_mm_s: float
    rapid_mm_s: float

    @property
    def milling_time_s(self) -> float:
        """Time of the whole path at the feed speed."""
        return float(self.length_mm.sum() / self.feed_mm_s)

    @property
    def time_s(self) -> float:
        """Time with the skippable segments moved at the rapid speed."""
        s = self.skippable
        return float(self.length_mm[~s].sum() / self.feed_mm_s + self.length_mm[s].sum() / self.rapid_mm_s)

    @property
    def time_saved_s(self) -> float:
        return self.milling_time_s - self.time_s

    def runs(self) -> NDArray[np.int64]:
        """(K, 2) [first, last + 1) segment indices of the maximal runs of skippable segments."""
        s = np.concatenate([[False], self.skippable, [False]]).astype(np.int8)
        edges = np.flatnonzero(np.diff(s))
        return edges.reshape(-1, 2).astype(np.int64)


def skippable_segments(
    grid: Grid,
    map_labels: ArrayLike,
    path_mm: ArrayLike,
    active_diameter_mm: float,
    *,
    feed_mm_s: float,
    rapid_mm_s: float,
) -> SkipPlan:
    """Mark the segments of ``path_mm`` ((N, 3) tool centres, mm) that may be skipped, for the
    map's label volume ((n_voxels,) or (nx, ny, nz) codes; EMPTY = 1) on ``grid``."""
    path = np.asarray(path_mm, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 3 or path.shape[0] < 2:
        raise InputError(f"a milling path must be (N, 3) with N >= 2 tool centres (mm), got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise InputError("the milling path holds NaN or inf")
    if not (np.isfinite(active_diameter_mm) and active_diameter_mm > 0):
        raise InputError(f"the active diameter must be a positive number of mm, got {active_diameter_mm}")
    for name, speed in (("feed", feed_mm_s), ("rapid", rapid_mm_s)):
        if not (np.isfinite(speed) and speed > 0):
            raise InputError(f"the {name} speed must be a positive number of mm/s, got {speed}")
    lab = np.asarray(map_labels)
    if lab.size != grid.n_voxels:
        raise InputError(f"the map's label volume has {lab.size} voxels, its grid {grid.shape} holds {grid.n_voxels}")
    not_empty = lab.reshape(grid.shape) != EMPTY
    field = DistanceField.of_mask(grid, not_empty, pad=1, pad_value=True)
    a_all, b_all = path[:-1], path[1:]
    need = active_diameter_mm / 2 + grid.voxel_mm * np.sqrt(3) / 2
    clear = np.empty(a_all.shape[0])
    for sel, s in segment_groups(a_all, b_all, grid.voxel_mm / 2):
        clear[sel] = field.lower(s)
    return SkipPlan(clear > need, np.linalg.norm(b_all - a_all, axis=1), float(feed_mm_s), float(rapid_mm_s))
