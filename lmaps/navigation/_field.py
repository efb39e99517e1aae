"""Distance fields of voxel masks and distances from swept segments to them (private).

A voxel is its centre (the map's convention, ``lmaps.mapping.shapes``: a shape covers a
voxel when it contains its centre). A field holds, for every voxel centre, the Euclidean
distance (mm) to the nearest centre of a mask voxel and that voxel's index, computed once
per map update with ``scipy.ndimage.distance_transform_edt``. Queries then cost
O(samples along the segment): each segment is sampled at most ``voxel / 2`` apart and

- :meth:`DistanceField.upper` is the exact distance from the segment to the nearest mask
  voxels of the eight voxel centres around each sample: the true distance, or slightly more
  when the segment's nearest mask voxel is nearest to none of those centres (rare; exact
  along the grid axes and for a single mask voxel; tests/navigation/test_field.py bounds it
  by brute force on random cases);
- :meth:`DistanceField.lower` is a guaranteed lower bound (the field is 1-Lipschitz), for
  checks that must never miss a voxel.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from lmaps.mapping.grid import Grid

# Samples per vectorised chunk: bounds the (chunk, 8, 3) temporaries (~100 MB).
CHUNK_SAMPLES = 1 << 16
_OFFSETS = np.array(list(np.ndindex(2, 2, 2)), dtype=np.int64)  # (8, 3)


@dataclass(frozen=True)
class Samples:
    """points : (N, S, 3) mm along each segment, ends included; spacing : (N,) mm between them."""

    points: NDArray[np.float64]
    spacing: NDArray[np.float64]


def sample_segments(a: NDArray[np.float64], b: NDArray[np.float64], step_mm: float) -> Samples:
    """S = ceil(longest / step) + 1 samples on every segment a -> b (at least the two ends)."""
    length = np.linalg.norm(b - a, axis=1)
    longest = float(length.max()) if length.size else 0.0
    n = max(1, int(np.ceil(longest / step_mm - 1e-12))) + 1
    t = np.linspace(0.0, 1.0, n)
    points = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    return Samples(points, length / (n - 1))


def segment_groups(
    a: NDArray[np.float64], b: NDArray[np.float64], step_mm: float
) -> Iterator[tuple[NDArray[np.int64], Samples]]:
    """The segments a -> b ((N, 3) each) in groups sampled alike: 2**k intervals of at most
    ``step_mm`` (k by length, so a slow pose does not pay for a fast one), in chunks of at most
    ``CHUNK_SAMPLES`` samples. Yields the segments' indices and their samples."""
    length = np.linalg.norm(b - a, axis=1)
    need = np.maximum(1.0, np.ceil(length / step_mm - 1e-12))
    k = np.ceil(np.log2(need) - 1e-12).astype(np.int64)
    for level in np.unique(k).tolist():
        idx = np.flatnonzero(k == level)
        n = 1 << int(level)
        t = np.linspace(0.0, 1.0, n + 1)
        chunk = max(1, CHUNK_SAMPLES // (n + 1))
        for lo in range(0, idx.size, chunk):
            sel = idx[lo : lo + chunk]
            pa, pb = a[sel], b[sel]
            points = pa[:, None, :] + t[None, :, None] * (pb - pa)[:, None, :]
            yield sel, Samples(points, length[sel] / n)


def segment_point_distance(a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[Any]) -> NDArray[np.float64]:
    """(N, K) distance from segment a[n] -> b[n] to each point c[n, k]; a, b : (N, 3), c : (N, K, 3)."""
    return np.sqrt(_segment_sq(a, b, c))


def segment_min_distance(a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[Any]) -> NDArray[np.float64]:
    """(N,) distance from segment a[n] -> b[n] to the nearest of the points c[n, :]."""
    out: NDArray[np.float64] = np.sqrt(_segment_sq(a, b, c).min(axis=1))
    return out


def _segment_sq(a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[Any]) -> NDArray[np.float64]:
    """Squared distances, one coordinate at a time (no (N, K, 3) temporaries)."""
    d = b - a
    dd = np.einsum("ni,ni->n", d, d)[:, None]
    rel = [c[..., i] - a[:, i, None] for i in range(3)]
    rd = rel[0] * d[:, 0, None] + rel[1] * d[:, 1, None] + rel[2] * d[:, 2, None]
    safe = np.where(dd > 0, dd, 1.0)
    t = np.clip(rd / safe, 0.0, 1.0) * (dd > 0)
    out: NDArray[np.float64] = np.zeros(t.shape)
    for i in range(3):
        e = rel[i] - t * d[:, i, None]
        out += e * e
    return out


@dataclass(frozen=True, eq=False)
class DistanceField:
    """Distances to a mask on ``grid`` padded by ``pad`` voxels per side (padded shape ``shape``).

    Internally in lattice units: padded voxel ``i`` has its centre at ``u = i``, where
    ``u = (p - origin) / voxel - 0.5 + pad``. distance : (n_padded,) float64, mm from each
    voxel centre to the nearest mask voxel centre; nearest : (n_padded, 3) int32 padded index
    of that voxel; both None for an empty mask (every distance is +inf).
    """

    grid: Grid
    pad: int
    shape: tuple[int, int, int]
    distance: NDArray[np.float64] | None
    nearest: NDArray[np.int32] | None

    @classmethod
    def of_mask(cls, grid: Grid, mask: NDArray[np.bool_], *, pad: int = 0, pad_value: bool = False) -> DistanceField:
        """The field of ``mask`` ((nx, ny, nz) bool); the padding voxels take ``pad_value``."""
        m = np.pad(mask.astype(bool), pad, constant_values=pad_value) if pad else mask.astype(bool)
        shape = (int(m.shape[0]), int(m.shape[1]), int(m.shape[2]))
        if not m.any():
            return cls(grid, pad, shape, None, None)
        nearest = np.empty((3, *shape), dtype=np.int32)
        distance = distance_transform_edt(~m, sampling=grid.voxel_mm, return_indices=True, indices=nearest)
        flat_nearest = np.ascontiguousarray(nearest.reshape(3, -1).T)
        return cls(grid, pad, shape, np.asarray(distance, dtype=np.float64).ravel(), flat_nearest)

    @property
    def empty(self) -> bool:
        return self.distance is None

    def lattice(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Lattice coordinates of points (..., 3) mm."""
        out: NDArray[np.float64] = (points - self.grid.origin) / self.grid.voxel_mm + (self.pad - 0.5)
        return out

    def _corners(self, u: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The eight padded voxels around lattice points u (..., 3) (the lattice cell holding
        each, moved inside the padded grid): (..., 3) base index and (..., 8) flat indices."""
        hi = np.maximum(np.asarray(self.shape, dtype=np.int64) - 2, 0)
        base = np.clip(np.floor(u).astype(np.int64), 0, hi)
        _, ny, nz = self.shape
        flat = (base[..., 0] * ny + base[..., 1]) * nz + base[..., 2]
        corners = flat[..., None] + (_OFFSETS @ np.array([ny * nz, nz, 1], dtype=np.int64))
        if min(self.shape) < 2:  # a grid one voxel thick: no second corner along that axis
            idx = np.minimum(base[..., None, :] + _OFFSETS, np.asarray(self.shape, dtype=np.int64) - 1)
            corners = (idx[..., 0] * ny + idx[..., 1]) * nz + idx[..., 2]
        return base, corners

    def at_points(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """(...,) distance (mm) from each point (..., 3) to the nearest mask voxels of its corners."""
        if self.nearest is None:
            return np.full(points.shape[:-1], np.inf)
        u = self.lattice(points)
        _, corners = self._corners(u)
        near = self.nearest[corners]  # (..., 8, 3)
        out: NDArray[np.float64] = np.linalg.norm(u[..., None, :] - near, axis=-1).min(axis=-1) * self.grid.voxel_mm
        return out

    def upper(self, a: NDArray[np.float64], b: NDArray[np.float64], s: Samples) -> NDArray[np.float64]:
        """(N,) distance (mm) from each segment to the nearest mask voxels of its samples' corners."""
        if self.nearest is None:
            return np.full(a.shape[0], np.inf)
        _, corners = self._corners(self.lattice(s.points))
        near = self.nearest[corners.reshape(a.shape[0], -1)]  # (N, 8 S, 3)
        out: NDArray[np.float64] = segment_min_distance(self.lattice(a), self.lattice(b), near) * self.grid.voxel_mm
        return out

    def upper_segments(self, a: NDArray[np.float64], b: NDArray[np.float64], step_mm: float) -> NDArray[np.float64]:
        """(N,) :meth:`upper` for segments a -> b ((N, 3) mm) sampled as :func:`segment_groups`
        samples them, in one compiled pass: the same numbers up to rounding (1e-15 mm), without
        the per-call numpy work (a few microseconds for one pose instead of about a hundred)."""
        out = np.full(a.shape[0], np.inf)
        if self.nearest is not None and a.shape[0]:
            kernel: Any = _upper_kernel
            kernel(
                self.nearest,
                np.asarray(self.shape, dtype=np.int64),
                self.grid.origin,
                float(self.grid.voxel_mm),
                float(self.pad),
                np.ascontiguousarray(a, dtype=np.float64),
                np.ascontiguousarray(b, dtype=np.float64),
                float(step_mm),
                out,
            )
        return out

    def lower(self, s: Samples) -> NDArray[np.float64]:
        """(N,) lower bound (mm) of the distance from each segment to the nearest mask voxel.

        At a sample: the best over its corners c of ``distance(c) - |p - c|``; between two
        samples L0, L1 a spacing h apart, ``(L0 + L1 - h) / 2`` (the field is 1-Lipschitz)."""
        if self.distance is None:
            return np.full(s.points.shape[0], np.inf)
        u = self.lattice(s.points)
        base, corners = self._corners(u)
        rel = u - base  # (N, S, 3): offsets to the corners are rel - _OFFSETS
        offset = np.linalg.norm(rel[..., None, :] - _OFFSETS, axis=-1) * self.grid.voxel_mm
        at = (self.distance[corners] - offset).max(axis=-1)
        between = (at[:, :-1] + at[:, 1:] - s.spacing[:, None]) / 2
        out: NDArray[np.float64] = np.minimum(at.min(axis=1), between.min(axis=1))
        return out

    def deepest(self) -> float:
        """The largest distance (mm) of any voxel of the unpadded grid to the mask."""
        if self.distance is None:
            return float("inf")
        p = self.pad
        d = self.distance.reshape(self.shape)
        return float(d[p : d.shape[0] - p, p : d.shape[1] - p, p : d.shape[2] - p].max())


@njit(cache=True, nogil=True)
def _upper_kernel(
    nearest: Any, shape: Any, origin: Any, voxel: float, pad: float, a: Any, b: Any, step: float, out: Any
) -> None:  # pragma: no cover
    """DistanceField.upper over segment_groups' samples, one segment at a time (lattice units,
    then mm)."""
    off = pad - 0.5
    hi = np.maximum(shape - 2, 0)
    for n in range(a.shape[0]):
        d0, d1, d2 = b[n, 0] - a[n, 0], b[n, 1] - a[n, 1], b[n, 2] - a[n, 2]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        need = max(1.0, np.ceil(length / step - 1e-12))
        intervals = 1 << int(np.ceil(np.log2(need) - 1e-12))
        la0 = (a[n, 0] - origin[0]) / voxel + off
        la1 = (a[n, 1] - origin[1]) / voxel + off
        la2 = (a[n, 2] - origin[2]) / voxel + off
        l0 = (b[n, 0] - origin[0]) / voxel + off - la0
        l1 = (b[n, 1] - origin[1]) / voxel + off - la1
        l2 = (b[n, 2] - origin[2]) / voxel + off - la2
        dd = l0 * l0 + l1 * l1 + l2 * l2
        best = np.inf
        for s in range(intervals + 1):
            t = s * (1.0 / intervals) if s < intervals else 1.0  # np.linspace(0, 1, intervals + 1)
            u0 = (a[n, 0] + t * d0 - origin[0]) / voxel + off
            u1 = (a[n, 1] + t * d1 - origin[1]) / voxel + off
            u2 = (a[n, 2] + t * d2 - origin[2]) / voxel + off
            b0 = min(max(int(np.floor(u0)), 0), hi[0])
            b1 = min(max(int(np.floor(u1)), 0), hi[1])
            b2 = min(max(int(np.floor(u2)), 0), hi[2])
            for c0 in range(2):
                i0 = min(b0 + c0, shape[0] - 1)
                for c1 in range(2):
                    i1 = min(b1 + c1, shape[1] - 1)
                    for c2 in range(2):
                        f = (i0 * shape[1] + i1) * shape[2] + min(b2 + c2, shape[2] - 1)
                        r0, r1, r2 = nearest[f, 0] - la0, nearest[f, 1] - la1, nearest[f, 2] - la2
                        tt = 0.0
                        if dd > 0:
                            tt = min(1.0, max(0.0, (r0 * l0 + r1 * l1 + r2 * l2) / dd))
                        e0, e1, e2 = r0 - tt * l0, r1 - tt * l1, r2 - tt * l2
                        best = min(best, e0 * e0 + e1 * e1 + e2 * e2)
        out[n] = np.sqrt(best) * voxel
