"""A voxel lattice of any spacing and orientation: a CT's or a segmentation's voxels in mm.

lmaps's own maps live on a :class:`lmaps.mapping.grid.Grid` (cubes along the base frame's
axes); a scanner's volume need not: slices thicker than the pixels are wide, and axes turned
against the patient frame (NRRD's ``space directions``, NIfTI's affine). A lattice maps a
voxel's index to the millimetres of its centre, ``x = origin_mm + directions @ index``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import GridError
from lmaps.mapping.grid import Grid

__all__ = ["Lattice"]


@dataclass(frozen=True, eq=False)
class Lattice:
    """origin_mm (3,): the centre of voxel (0, 0, 0); directions (3, 3): column i the step
    (mm) from one voxel to the next along index axis i; shape (nx, ny, nz)."""

    origin_mm: NDArray[np.float64]
    directions: NDArray[np.float64]
    shape: tuple[int, int, int]

    def __post_init__(self) -> None:
        o = np.asarray(self.origin_mm, dtype=np.float64)
        d = np.asarray(self.directions, dtype=np.float64)
        if o.shape != (3,) or d.shape != (3, 3) or not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
            raise GridError("a lattice needs a finite origin (3) and finite directions (3 x 3)")
        if abs(float(np.linalg.det(d))) < 1e-12 * float(np.prod(np.linalg.norm(d, axis=0))) or np.any(
            np.linalg.norm(d, axis=0) <= 0
        ):
            raise GridError(f"a lattice's directions must span three dimensions, got {np.round(d, 6).tolist()}")
        if len(self.shape) != 3 or any(int(n) != n or n <= 0 for n in self.shape):
            raise GridError(f"lattice shape must be three positive integers, got {self.shape}")
        object.__setattr__(self, "origin_mm", o)
        object.__setattr__(self, "directions", d)
        object.__setattr__(self, "shape", tuple(int(n) for n in self.shape))

    @classmethod
    def of_grid(cls, grid: Grid) -> Lattice:
        return cls(grid.origin + grid.voxel_mm / 2, np.eye(3) * grid.voxel_mm, grid.shape)

    @property
    def spacing_mm(self) -> NDArray[np.float64]:
        """(3,) the distance between neighbouring voxel centres along each index axis."""
        out: NDArray[np.float64] = np.linalg.norm(self.directions, axis=0)
        return out

    def to_mm(self, index: ArrayLike) -> NDArray[np.float64]:
        """(N, 3) mm of (N, 3) (continuous) indices."""
        out: NDArray[np.float64] = np.asarray(index, dtype=np.float64) @ self.directions.T + self.origin_mm
        return out

    def to_index(self, points_mm: ArrayLike) -> NDArray[np.float64]:
        """(N, 3) continuous indices of points (voxel centres at integers)."""
        rel = np.asarray(points_mm, dtype=np.float64) - self.origin_mm
        return np.asarray(np.linalg.solve(self.directions, rel.T).T, dtype=np.float64)

    def normals_to_mm(self, gradient: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 3) unit normals in mm of (N, 3) gradients taken along the index axes (a
        gradient is a covector: it maps by the inverse transpose)."""
        n = np.asarray(np.linalg.solve(self.directions.T, np.asarray(gradient, dtype=np.float64).T).T, np.float64)
        out: NDArray[np.float64] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return out

    def crop(self, lo: NDArray[np.int64], hi: NDArray[np.int64]) -> Lattice:
        """The sub-lattice of indices ``lo <= i < hi``."""
        return Lattice(self.to_mm(np.asarray(lo)[None, :])[0], self.directions, tuple(int(v) for v in hi - lo))  # type: ignore[arg-type]
