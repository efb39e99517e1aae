"""Grid geometry: a regular voxel grid in millimetres.

Voxel ``(i, j, k)`` covers ``origin + voxel_mm * [i, i+1) x [j, j+1) x [k, k+1)``; its centre
is ``origin + voxel_mm * (index + 0.5)``. Flat indices are C order (``k`` fastest).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import GridError


@dataclass(frozen=True)
class Grid:
    """origin_mm : (3,) minimum corner, mm; voxel_mm : edge length, mm; shape : (nx, ny, nz)."""

    origin_mm: tuple[float, float, float]
    voxel_mm: float
    shape: tuple[int, int, int]

    def __post_init__(self) -> None:
        if len(self.origin_mm) != 3 or not all(np.isfinite(self.origin_mm)):
            raise GridError(f"grid origin must be three finite numbers (mm), got {self.origin_mm}")
        if not (np.isfinite(self.voxel_mm) and self.voxel_mm > 0):
            raise GridError(f"voxel size must be a positive number of mm, got {self.voxel_mm}")
        if len(self.shape) != 3 or any(int(n) != n or n <= 0 for n in self.shape):
            raise GridError(f"grid shape must be three positive integers, got {self.shape}")
        object.__setattr__(self, "origin_mm", tuple(float(x) for x in self.origin_mm))
        object.__setattr__(self, "voxel_mm", float(self.voxel_mm))
        object.__setattr__(self, "shape", tuple(int(n) for n in self.shape))

    @classmethod
    def from_bounds(cls, lower_mm: ArrayLike, upper_mm: ArrayLike, voxel_mm: float) -> Grid:
        """The smallest grid of ``voxel_mm`` voxels starting at ``lower_mm`` covering ``upper_mm``."""
        lo = np.asarray(lower_mm, dtype=float)
        hi = np.asarray(upper_mm, dtype=float)
        if voxel_mm <= 0:
            raise GridError(f"voxel size must be positive, got {voxel_mm}")
        if np.any(hi <= lo):
            raise GridError(f"grid bounds are empty: lower {lo.tolist()} upper {hi.tolist()} (mm)")
        n = np.ceil((hi - lo) / voxel_mm - 1e-9).astype(int)
        return cls(
            (float(lo[0]), float(lo[1]), float(lo[2])),
            voxel_mm,
            (int(n[0]), int(n[1]), int(n[2])),
        )

    @property
    def n_voxels(self) -> int:
        nx, ny, nz = self.shape
        return nx * ny * nz

    @property
    def origin(self) -> NDArray[np.float64]:
        return np.asarray(self.origin_mm, dtype=np.float64)

    @property
    def extent_mm(self) -> NDArray[np.float64]:
        return np.asarray(self.shape, dtype=np.float64) * self.voxel_mm

    def to_voxel_coords(self, points_mm: ArrayLike) -> NDArray[np.float64]:
        """Continuous voxel coordinates: voxel ``i`` spans ``[i, i + 1)``."""
        return (np.asarray(points_mm, dtype=np.float64) - self.origin) / self.voxel_mm

    def index_of(self, points_mm: ArrayLike) -> NDArray[np.int64]:
        """(N, 3) integer index of the voxel containing each point (may lie outside the grid)."""
        return np.floor(self.to_voxel_coords(points_mm)).astype(np.int64)

    def centres(self, index: ArrayLike) -> NDArray[np.float64]:
        """World coordinates (mm) of voxel centres for (N, 3) integer indices."""
        return self.origin + (np.asarray(index, dtype=np.float64) + 0.5) * self.voxel_mm

    def contains(self, index: ArrayLike) -> NDArray[np.bool_]:
        """Which (N, 3) indices lie inside the grid."""
        idx = np.asarray(index)
        inside: NDArray[np.bool_] = np.all((idx >= 0) & (idx < np.asarray(self.shape)), axis=-1)
        return inside

    def ravel(self, index: ArrayLike) -> NDArray[np.int64]:
        """Flat C-order index of (N, 3) in-grid indices."""
        idx = np.asarray(index, dtype=np.int64)
        _, ny, nz = self.shape
        return np.asarray((idx[..., 0] * ny + idx[..., 1]) * nz + idx[..., 2], dtype=np.int64)

    def unravel(self, flat: ArrayLike) -> NDArray[np.int64]:
        """(N, 3) indices of flat indices."""
        return np.stack(np.unravel_index(np.asarray(flat), self.shape), axis=-1).astype(np.int64)

    def all_centres(self) -> NDArray[np.float64]:
        """(n_voxels, 3) centres of every voxel in flat order."""
        return self.centres(self.unravel(np.arange(self.n_voxels)))
