"""Simulated environments: label volumes on a grid.

The paper's block (Section V): 40 x 40 x 40 mm at 1 mm, top to bottom air (C0), bone (CB,
6 mm) and dura (CD). The paper does not say how much of the 40 mm is air; we decided
(paper-notes.md) that the air above the block is part of the 40 mm, and take 20 mm of air,
6 mm of bone and the remaining 14 mm of dura (all parameters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable


@dataclass(frozen=True)
class Environment:
    """volume : (nx, ny, nz) uint8 label codes of ``labels`` on ``grid`` (z up)."""

    grid: Grid
    labels: LabelTable
    volume: NDArray[np.uint8]

    def __post_init__(self) -> None:
        if self.volume.shape != self.grid.shape:
            raise InputError(f"environment volume {self.volume.shape} does not match grid {self.grid.shape}")
        self.labels.check_codes(self.volume.ravel(), "environment")
        if np.any(self.volume == UNKNOWN):
            raise InputError("an environment cannot contain unknown voxels: every voxel has a true label")

    @property
    def material(self) -> NDArray[np.bool_]:
        """Voxels that are not empty (what a complete exploration must remove)."""
        occupied: NDArray[np.bool_] = self.volume != EMPTY
        return occupied

    def counts(self) -> dict[str, int]:
        c = np.bincount(self.volume.ravel(), minlength=len(self.labels))
        return {n: int(k) for n, k in zip(self.labels.names, c, strict=True)}


def layered_block(
    size_mm: tuple[float, float, float] = (40.0, 40.0, 40.0),
    voxel_mm: float = 1.0,
    layers: tuple[tuple[str, float], ...] = (("empty", 20.0), ("bone", 6.0), ("dura", 14.0)),
    labels: LabelTable | None = None,
) -> Environment:
    """Horizontal layers from the top down; the last layer fills whatever remains below."""
    labels = labels or LabelTable.default()
    if not (np.isfinite(voxel_mm) and voxel_mm > 0):
        raise InputError(f"voxel size must be a positive number of mm, got {voxel_mm}")
    nx, ny, nz = (round(s / voxel_mm) for s in size_mm)
    grid = Grid((0.0, 0.0, 0.0), voxel_mm, (nx, ny, nz))
    if any(thick < 0 for _, thick in layers):
        raise InputError(f"layer thicknesses must be non-negative, got {layers}")
    z_centre = grid.origin[2] + (np.arange(grid.shape[2]) + 0.5) * voxel_mm
    top = grid.origin[2] + size_mm[2]
    column = np.full(grid.shape[2], labels.code(layers[-1][0]), dtype=np.uint8)
    depth = top - z_centre
    upper = 0.0
    for name, thick in layers[:-1]:
        column[(depth >= upper) & (depth < upper + thick)] = labels.code(name)
        upper += thick
    volume = np.broadcast_to(column, grid.shape).copy()
    return Environment(grid, labels, volume)
