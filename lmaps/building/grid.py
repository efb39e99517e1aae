"""The grid of a map built from recordings: explicit, from another file, or ``auto``."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import GridError
from lmaps.mapping.grid import Grid

BYTES_PER_VOXEL = 21  # the open run of every voxel: label, first and last time, count


def auto_grid(tips_mm: NDArray[np.float64], voxel_mm: float, reach_mm: float, margin_mm: float = 1.0) -> Grid:
    """The swept volume of the tool plus a margin, its origin on a multiple of the voxel."""
    if tips_mm.size == 0:
        raise GridError("no tip positions to size the grid from")
    lo = np.floor((tips_mm.min(axis=0) - reach_mm - margin_mm) / voxel_mm) * voxel_mm
    hi = tips_mm.max(axis=0) + reach_mm + margin_mm
    return Grid.from_bounds(lo, hi, voxel_mm)


def vote_bytes_per_voxel(n_labels: int) -> int:
    """The reading votes' dense state per voxel (lmaps.mapping.votes): a uint32 count per
    label, the cut's entry (int64), its reading and whether anything met the voxel."""
    return 4 * n_labels + 10


def check_memory(grid: Grid, max_mb: float, extra_bytes_per_voxel: int = 0) -> float:
    """Estimated MB of the map's dense state (and ``extra_bytes_per_voxel``, e.g. the votes');
    refuses grids beyond ``max_mb``."""
    mb = grid.n_voxels * (BYTES_PER_VOXEL + extra_bytes_per_voxel) / 2**20
    if mb > max_mb:
        raise GridError(
            f"grid {grid.shape} at {grid.voxel_mm} mm has {grid.n_voxels} voxels: about {mb:.0f} MB of map state, "
            f"more than the limit of {max_mb:.0f} MB; use a coarser --voxel, a smaller --box or raise --max-memory"
        )
    return mb
