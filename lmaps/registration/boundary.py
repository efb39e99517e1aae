"""Label-boundary points of a label volume: what a rigid registration aligns.

A voxel of label L is on L's boundary when one of its six neighbours is known (not unknown)
and of another label: unknown is not empty, so a map's unexplored side gives no boundary.
Each point lies on the 0.5 level of L's indicator smoothed by a Gaussian of two voxels,
found from the boundary voxel's centre along the gradient (sub-voxel position and
orientation from a voxelised surface), with the unit normal pointing out of L, and the
label across it (of the known 6-neighbour of another label most along the normal: which
interface the point is on, bone|air or bone|dura). The volume
may lie on a lmaps grid or on any lattice (a CT's anisotropic, turned voxels): the level set
is found along the index axes and carried into millimetres by the lattice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN
from lmaps.mapping.lattice import Lattice

__all__ = ["BoundaryPoints", "boundary_points"]

# sigma of the indicator's smoothing: 2 voxels averages a voxelised surface's staircase to a
# tenth of a voxel in tests/registration (1 voxel: up to a fifth), thin layers aside
SMOOTH_VOXELS = 2.0


@dataclass(frozen=True, eq=False)
class BoundaryPoints:
    """points_mm (N, 3), normals (N, 3) unit, labels (N,) the label codes whose boundary each
    is on; across (N,) the label code on the other side (None: not known)."""

    points_mm: NDArray[np.float64]
    normals: NDArray[np.float64]
    labels: NDArray[np.int64]
    across: NDArray[np.int64] | None = None

    @property
    def n(self) -> int:
        return int(self.points_mm.shape[0])

    def of(self, code: int) -> BoundaryPoints:
        return self.of_labels([code])

    def of_labels(self, codes: list[int]) -> BoundaryPoints:
        """The points on the boundaries of ``codes``."""
        keep = np.isin(self.labels, codes)
        across = None if self.across is None else self.across[keep]
        return BoundaryPoints(self.points_mm[keep], self.normals[keep], self.labels[keep], across)


def boundary_points(
    grid: Grid | Lattice, volume: NDArray[np.integer], codes: tuple[int, ...], smooth_mm: float | None = None
) -> BoundaryPoints:
    """The boundary points of each label in ``codes`` of ``volume`` (``grid.shape``);
    ``smooth_mm`` the smoothing's sigma (default SMOOTH_VOXELS voxels along each axis)."""
    lat = grid if isinstance(grid, Lattice) else Lattice.of_grid(grid)
    vol = np.asarray(volume).reshape(lat.shape)
    known = vol != UNKNOWN
    sigma = SMOOTH_VOXELS if smooth_mm is None else tuple(float(x) for x in smooth_mm / lat.spacing_mm)
    # normalised convolution: the indicator's share among the *known* voxels nearby, so that
    # an unexplored region beside a surface does not pull its level set
    weight = np.maximum(gaussian_filter(known.astype(np.float64), sigma, mode="nearest"), 1e-6)
    pts: list[NDArray[np.float64]] = []
    nrm: list[NDArray[np.float64]] = []
    lab: list[NDArray[np.int64]] = []
    acr: list[NDArray[np.int64]] = []
    for code in codes:
        inside = vol == code
        other = known & ~inside
        edge = np.zeros_like(inside)
        for axis in range(3):
            for shift in (1, -1):
                # a neighbour beyond the grid is not known: no boundary there
                rolled = np.roll(other, shift, axis=axis)
                idx = [slice(None)] * 3
                idx[axis] = slice(0, 1) if shift == 1 else slice(-1, None)
                rolled[tuple(idx)] = False
                edge |= inside & rolled
        where = np.argwhere(edge)
        if where.size == 0:
            continue
        smooth = gaussian_filter(inside.astype(np.float64), sigma, mode="nearest") / weight
        grads = np.stack([_gradient(smooth, a) for a in range(3)], axis=-1)
        g = -grads[tuple(where.T)]  # out of the label, per index step
        norm = np.linalg.norm(g, axis=1)
        ok = norm > 1e-9
        g, norm = g[ok], norm[ok]
        # the surface point: the smoothed indicator's 0.5 level along the gradient, in index
        # units (sub-voxel; a voxel centre lies up to half a voxel inside, by an amount that
        # turns with the grid)
        shift = np.clip((smooth[tuple(where[ok].T)] - 0.5) / norm, -1.0, 1.0)
        pts.append(lat.to_mm(where[ok] + g / norm[:, None] * shift[:, None]))
        nrm.append(lat.normals_to_mm(g))
        lab.append(np.full(int(ok.sum()), code, dtype=np.int64))
        acr.append(_across(vol, known & ~inside, where[ok], g))
    if not pts:
        z = np.zeros((0, 3))
        return BoundaryPoints(z, z.copy(), np.zeros(0, np.int64), np.zeros(0, np.int64))
    return BoundaryPoints(np.concatenate(pts), np.concatenate(nrm), np.concatenate(lab), np.concatenate(acr))


def _across(
    vol: NDArray[np.integer], other: NDArray[np.bool_], where: NDArray[np.int64], g: NDArray[np.float64]
) -> NDArray[np.int64]:
    """The label of each boundary voxel's known 6-neighbour of another label lying most along
    its outward gradient ``g`` (index units)."""
    shape = np.asarray(vol.shape)
    best = np.full(where.shape[0], -np.inf)
    out = np.full(where.shape[0], UNKNOWN, dtype=np.int64)
    for axis in range(3):
        for step in (1, -1):
            j = where.copy()
            j[:, axis] += step
            inside = (j[:, axis] >= 0) & (j[:, axis] < shape[axis])
            j = np.clip(j, 0, shape - 1)
            ok = inside & other[tuple(j.T)]
            score = np.where(ok, step * g[:, axis], -np.inf)
            take = score > best
            best[take] = score[take]
            out[take] = vol[tuple(j[take].T)]
    return out


def _gradient(f: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """Central differences along ``axis``; zero along an axis one voxel thick (no boundary there)."""
    if f.shape[axis] < 2:
        return np.zeros_like(f)
    g: NDArray[np.float64] = np.gradient(f, axis=axis)
    return g
