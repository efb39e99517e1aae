"""Swept tool spheres against voxels: cover tests and nearest distances (compiled, private).

A voxel is its centre (the map's convention). For each segment a -> b and radius r, the
kernel visits the voxels whose centres lie in the box around the capsule and stops at the
first mask voxel within r of the segment: exact, and about a microsecond per pose at
0.25 mm voxels and a 4.5 mm tool. Voxels beyond the grid are not in the mask.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from lmaps.mapping.grid import Grid


@njit(cache=True, nogil=True)
def _covers(mask: Any, origin: Any, voxel: float, a: Any, b: Any, r: float, out: Any) -> None:  # pragma: no cover
    nx, ny, nz = mask.shape
    r2 = r * r
    for n in range(a.shape[0]):
        lo = np.empty(3, np.int64)
        hi = np.empty(3, np.int64)
        dims = (nx, ny, nz)
        for i in range(3):
            u0 = (min(a[n, i], b[n, i]) - r - origin[i]) / voxel - 0.5
            u1 = (max(a[n, i], b[n, i]) + r - origin[i]) / voxel - 0.5
            lo[i] = max(0, int(np.ceil(u0)))
            hi[i] = min(dims[i] - 1, int(np.floor(u1)))
        d0, d1, d2 = b[n, 0] - a[n, 0], b[n, 1] - a[n, 1], b[n, 2] - a[n, 2]
        dd = d0 * d0 + d1 * d1 + d2 * d2
        hit = False
        for i in range(lo[0], hi[0] + 1):
            if hit:
                break
            cx = origin[0] + (i + 0.5) * voxel - a[n, 0]
            for j in range(lo[1], hi[1] + 1):
                if hit:
                    break
                cy = origin[1] + (j + 0.5) * voxel - a[n, 1]
                for k in range(lo[2], hi[2] + 1):
                    if not mask[i, j, k]:
                        continue
                    cz = origin[2] + (k + 0.5) * voxel - a[n, 2]
                    t = 0.0
                    if dd > 0:
                        t = min(1.0, max(0.0, (cx * d0 + cy * d1 + cz * d2) / dd))
                    ex, ey, ez = cx - t * d0, cy - t * d1, cz - t * d2
                    if ex * ex + ey * ey + ez * ez <= r2:
                        hit = True
                        break
        out[n] = hit


def sweep_covers(
    grid: Grid, mask: NDArray[np.bool_], a: NDArray[np.float64], b: NDArray[np.float64], radius_mm: float
) -> NDArray[np.bool_]:
    """(N,) whether the sphere of ``radius_mm`` swept along a[n] -> b[n] ((N, 3) mm) covers the
    centre of a voxel of ``mask`` ((nx, ny, nz) bool on ``grid``)."""
    out = np.zeros(a.shape[0], dtype=np.bool_)
    if a.shape[0]:
        kernel: Any = _covers
        kernel(
            np.ascontiguousarray(mask, dtype=np.bool_),
            grid.origin,
            float(grid.voxel_mm),
            np.ascontiguousarray(a, dtype=np.float64),
            np.ascontiguousarray(b, dtype=np.float64),
            float(radius_mm),
            out,
        )
    return out


@njit(cache=True, nogil=True)
def _nearest(a: Any, b: Any, c: Any, out: Any) -> None:  # pragma: no cover
    for n in range(a.shape[0]):
        d0, d1, d2 = b[n, 0] - a[n, 0], b[n, 1] - a[n, 1], b[n, 2] - a[n, 2]
        dd = d0 * d0 + d1 * d1 + d2 * d2
        best = np.inf
        for k in range(c.shape[0]):
            cx, cy, cz = c[k, 0] - a[n, 0], c[k, 1] - a[n, 1], c[k, 2] - a[n, 2]
            t = 0.0
            if dd > 0:
                t = min(1.0, max(0.0, (cx * d0 + cy * d1 + cz * d2) / dd))
            ex, ey, ez = cx - t * d0, cy - t * d1, cz - t * d2
            e = ex * ex + ey * ey + ez * ez
            if e < best:
                best = e
        out[n] = np.sqrt(best)


def nearest_distance(
    a: NDArray[np.float64], b: NDArray[np.float64], points: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(N,) distance (mm) from each segment a[n] -> b[n] to the nearest of ``points`` (K, 3)
    (+inf without points): a direct scan, about a nanosecond per point and segment."""
    out = np.full(a.shape[0], np.inf)
    if a.shape[0] and points.shape[0]:
        kernel: Any = _nearest
        kernel(
            np.ascontiguousarray(a, dtype=np.float64),
            np.ascontiguousarray(b, dtype=np.float64),
            np.ascontiguousarray(points, dtype=np.float64),
            out,
        )
    return out
