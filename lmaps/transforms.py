"""Rigid transforms on arrays: composition, inversion, interpolation, matrices.

A pose is a pair ``(p, q)``: ``p`` (N, 3) translation (any length unit), ``q`` (N, 4) unit
quaternion x, y, z, w; it maps child coordinates to parent coordinates,
``x_parent = R(q) @ x_child + p``. Rotations go through ``scipy.spatial.transform.Rotation``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from lmaps.errors import InputError

Array = NDArray[np.float64]


def compose(p1: Array, q1: Array, p2: Array, q2: Array) -> tuple[Array, Array]:
    """``T1 * T2`` row by row (either side may be a single pose, shape (1, .))."""
    r1 = Rotation.from_quat(q1)
    p = np.asarray(p1, dtype=np.float64) + r1.apply(p2)
    q = (r1 * Rotation.from_quat(q2)).as_quat()
    return p.reshape(-1, 3), np.asarray(q, dtype=np.float64).reshape(-1, 4)


def invert(p: Array, q: Array) -> tuple[Array, Array]:
    """``T^-1``: the parent's pose in the child's frame."""
    r_inv = Rotation.from_quat(q).inv()
    return (-r_inv.apply(p)).reshape(-1, 3), np.asarray(r_inv.as_quat()).reshape(-1, 4)


def interpolate(t_src: NDArray[np.int64], p: Array, q: Array,
                t_query: NDArray[np.int64]) -> tuple[Array, Array]:
    """Poses at ``t_query``: linear in translation, spherical-linear in rotation.

    ``t_src`` must be strictly increasing; queries outside ``[t_src[0], t_src[-1]]`` are
    refused (no extrapolation). A single source pose is returned unchanged for every query.
    """
    t_src = np.asarray(t_src, dtype=np.int64)
    t_query = np.asarray(t_query, dtype=np.int64)
    if t_src.size == 1:
        n = t_query.size
        return np.repeat(p.reshape(1, 3), n, axis=0), np.repeat(q.reshape(1, 4), n, axis=0)
    if np.any(np.diff(t_src) <= 0):
        raise InputError("interpolate: source times must be strictly increasing")
    if t_query.size and (t_query.min() < t_src[0] or t_query.max() > t_src[-1]):
        raise InputError("interpolate: query times outside the source time range")
    ts = (t_src - t_src[0]).astype(np.float64)
    tq = (t_query - t_src[0]).astype(np.float64)
    pos = np.column_stack([np.interp(tq, ts, p[:, k]) for k in range(3)])
    rot = Slerp(ts, Rotation.from_quat(q))(tq)
    return pos, np.asarray(rot.as_quat(), dtype=np.float64).reshape(-1, 4)


def normalise_quaternions(q: Array, tol: float = 1e-2) -> Array:
    """Unit quaternions; refuses any whose norm is off by more than ``tol`` (or zero)."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~(np.abs(norm - 1.0) <= tol))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"quaternion {i} has norm {norm[i]:.6g}; expected a unit quaternion "
                         "in x, y, z, w order")
    out: Array = q / norm[:, None]
    return out


def matrices_to_poses(m: Array, tol: float = 1e-3) -> tuple[Array, Array]:
    """(N, 4, 4) homogeneous matrices -> (p, q); refuses non-rigid matrices."""
    m = np.asarray(m, dtype=np.float64).reshape(-1, 4, 4)
    last = np.abs(m[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    rot = m[:, :3, :3]
    ortho = np.abs(np.einsum("nij,nkj->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rot) if m.shape[0] else np.ones(0)
    bad = np.flatnonzero((last > tol) | (ortho > tol) | (det <= 0))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"matrix {i} is not a rigid transform (rotation not orthonormal, "
                         "determinant not +1 or last row not 0 0 0 1)")
    q = Rotation.from_matrix(rot).as_quat() if m.shape[0] else np.zeros((0, 4))
    return m[:, :3, 3].copy(), np.asarray(q, dtype=np.float64).reshape(-1, 4)


def poses_to_matrices(p: Array, q: Array) -> Array:
    """(p, q) -> (N, 4, 4) homogeneous matrices."""
    n = p.shape[0]
    m = np.zeros((n, 4, 4))
    m[:, :3, :3] = Rotation.from_quat(q).as_matrix().reshape(n, 3, 3)
    m[:, :3, 3] = p
    m[:, 3, 3] = 1.0
    return m
