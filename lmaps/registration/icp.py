"""Rigid point-to-plane ICP between label boundaries, with the uncertainty the data leave.

The source (a map's boundary points) is moved onto the target (a volume's boundary points
with normals): each source point is paired with the nearest target point *of the same
label* (a KD-tree per label), its residual the distance along the target normal; the
Gauss-Newton step of the six parameters (a small rotation about the source centroid, then a
translation) minimises the robustly weighted squared residuals (Huber weights at 1.345
robust sigmas; pairs farther than ``max_pair_mm`` dropped). Iterates until the step is
below ``tol_mm`` at the points' radius.

Uncertainty: the cluster-robust ("sandwich") covariance H^-1 (sum_c g_c g_c^T) H^-1 at the
solution, H = J^T W J, g_c = sum of w_i r_i J_i over the pairs in cluster c (cubes of
``cluster_mm``; times C / (C - 1) for C clusters). A map's residuals are not independent
noise: the staircases of two voxelised boundaries, and the active shape's bleed, are
coherent over millimetres, and the Hessian's sigma^2 H^-1 treats every pair as an
independent measurement (three to eight times too confident on the registration
experiment's maps). Neither sees a bias shared by the whole map (the fit absorbs it), which
is what the experiment's errors are mostly made of (docs/registration.md).

Directions the boundaries cannot pin down (flat layers: sliding in the plane, turning about
its normal) are found by probing, not by an eigenvalue threshold alone: a rough flat surface
(a blurred CT, a map's staircase) pins sliding through its normals' noise as firmly, by the
eigenvalues of J^T W J, as an exact gently curved one pins it by its shape. So the fit is
moved ``probe_mm`` along each eigenvector (rotations scaled by the points' radius), both
ways, the pairs re-made, and the restoring score along it compared with its cluster-robust
spread: shape restores (the moved points find a surface that pushes back), noise does not
(re-paired, a slid point meets other noisy normals). A direction whose restoring score is
below ``probe_t`` spreads, or whose eigenvalue is below ``weak`` times the largest, is
reported as ``unconstrained`` by the axis names it moves, and its standard deviation is None;
the fit is then made again from the start in the pinned directions only, so what the data
cannot see stays where the start put it. That is a test at three spreads: a noisy map whose
pull is real but weak (t 1.5 to 2.6 on the experiment's ridged Brownian maps) is held too,
and loses what the free fit would have found (docs/registration.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.registration.boundary import BoundaryPoints

__all__ = ["AXES", "MIN_POINTS", "IcpSettings", "Registration", "icp"]

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")  # the parameter order: rotation vector, then translation
MIN_POINTS = 12  # six parameters need well more than six pairs; refused below this


@dataclass(frozen=True)
class IcpSettings:
    """max_pair_mm: pairs farther apart are dropped; max_iter, tol_mm: stop rule;
    weak: an eigenvalue below ``weak`` times the largest is a direction the data do not pin;
    cluster_mm: the cubes within which residuals count as one measurement in the covariance
    (about a tool's size; 0: every pair its own); probe_mm, probe_t: the weak-direction probe
    (the module notes; probe_mm 0: eigenvalues only)."""

    max_pair_mm: float = 3.0
    max_iter: int = 60
    tol_mm: float = 1e-5
    weak: float = 1e-4
    cluster_mm: float = 5.0
    probe_mm: float = 1.0
    probe_t: float = 3.0


@dataclass(frozen=True, eq=False)
class Registration:
    """transform (4, 4): source -> target coordinates (mm); rms_mm: the RMS point-to-plane
    residual of the pairs kept; pairs: how many; iterations; sd: (6,) standard deviations in
    AXES order (rad, mm), NaN where unconstrained; unconstrained: the axis names of the weak
    directions; eigenvalues: of the scaled J^T W J, ascending."""

    transform: NDArray[np.float64]
    rms_mm: float
    pairs: int
    iterations: int
    sd: NDArray[np.float64]
    unconstrained: tuple[str, ...]
    eigenvalues: NDArray[np.float64]

    @property
    def translation_mm(self) -> NDArray[np.float64]:
        return self.transform[:3, 3].copy()

    @property
    def rotation_vector(self) -> NDArray[np.float64]:
        """The rotation as a rotation vector (rad)."""
        out: NDArray[np.float64] = Rotation.from_matrix(self.transform[:3, :3]).as_rotvec()
        return out


def _huber(r: NDArray[np.float64]) -> NDArray[np.float64]:
    mad = float(np.median(np.abs(r - np.median(r)))) * 1.4826
    k = 1.345 * max(mad, 1e-9)
    a = np.abs(r)
    w: NDArray[np.float64] = np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))
    return w


def icp(
    source: BoundaryPoints,
    target: BoundaryPoints,
    init: NDArray[np.float64] | None = None,
    settings: IcpSettings | None = None,
) -> Registration:
    """Register ``source`` to ``target`` (see the module notes); ``init`` a 4x4 rigid start."""
    s = settings or IcpSettings()
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    codes = [int(c) for c in np.unique(source.labels) if np.any(target.labels == c)]
    if source.n < MIN_POINTS or not codes:
        raise InputError(
            f"{source.n} map boundary points share a label with the volume's boundary; a rigid registration "
            f"needs at least {MIN_POINTS}"
        )
    use = np.isin(source.labels, codes)
    pairing = _Pairing.of(source.points_mm[use], source.labels[use], target, codes, s)
    T0 = T
    T, iterations = pairing.fit(T0, np.eye(6))
    J, r, w, keep, x = pairing.system(T, moved=True)
    Js = J * pairing.scale
    vals, vecs = np.linalg.eigh(Js.T @ (Js * w[:, None]))
    weak = vals < s.weak * max(float(vals[-1]), 1e-300)
    if s.probe_mm > 0:
        meat = _cluster_scores(J * (w * r)[:, None], x, s.cluster_mm)
        weak |= pairing.restoring_t(T, vecs * pairing.scale[:, None], meat) < s.probe_t
    while weak.any():
        # what the data cannot see stays where the start put it: fitted again from the start in
        # the pinned directions only (a slide along flat layers is the fit's noise, not a finding)
        T, iterations = pairing.fit(T0, vecs[:, ~weak])
        J, r, w, keep, x = pairing.system(T, moved=True)
        Js = J * pairing.scale
        if s.probe_mm <= 0 or weak.all():
            break
        # the refit's pinned directions are probed again where it ended: a direction that pinned
        # the free fit's (wrong) minimum need not pin anything on the way from the start
        meat = _cluster_scores(J * (w * r)[:, None], x, s.cluster_mm)
        t = pairing.restoring_t(T, vecs[:, ~weak] * pairing.scale[:, None], meat)
        if (t >= s.probe_t).all():
            break
        weak[np.flatnonzero(~weak)[t < s.probe_t]] = True
    strong = vecs[:, ~weak]
    names: list[str] = []
    for k in np.flatnonzero(weak):
        v = np.abs(vecs[:, k])
        names.extend(AXES[i] for i in np.flatnonzero(v > 0.5 * v.max()))
    unconstrained = tuple(a for a in AXES if a in names)
    # the pinned directions only: the sandwich in their subspace
    inv = strong @ np.linalg.pinv(strong.T @ (Js.T @ (Js * w[:, None])) @ strong) @ strong.T
    meat_s = _cluster_scores(Js * (w * r)[:, None], x, s.cluster_mm)
    full = np.sqrt(np.clip(np.diag(inv @ meat_s @ inv), 0.0, None)) * pairing.scale
    sd = np.array([np.nan if a in unconstrained else full[i] for i, a in enumerate(AXES)])
    return Registration(T, float(np.sqrt(np.mean(r**2))), keep, iterations, sd, unconstrained, vals)


def _moved(T: NDArray[np.float64], step: NDArray[np.floating[Any]], c_t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``T`` followed by ``step`` (rotation vector, translation), the rotation about ``c_t``."""
    dT = np.eye(4)
    dT[:3, :3] = Rotation.from_rotvec(step[:3]).as_matrix()
    dT[:3, 3] = c_t + step[3:] - dT[:3, :3] @ c_t
    out: NDArray[np.float64] = dT @ T
    return out


@dataclass(frozen=True, eq=False)
class _Pairing:
    """One registration's fixed data: the source points and labels, a KD-tree of the target
    per label, the source centroid the rotation is taken about, the scale of the parameters
    (rotations as mm at the points' radius) and the settings."""

    p: NDArray[np.float64]
    lab: NDArray[np.int64]
    trees: dict[int, tuple[cKDTree, BoundaryPoints]]
    centre: NDArray[np.float64]
    scale: NDArray[np.float64]
    s: IcpSettings

    @classmethod
    def of(
        cls, p: NDArray[np.float64], lab: NDArray[np.int64], target: BoundaryPoints, codes: list[int], s: IcpSettings
    ) -> _Pairing:
        trees = {c: (cKDTree(t.points_mm), t) for c, t in ((c, target.of(c)) for c in codes)}
        centre = p.mean(axis=0)
        radius = float(np.sqrt(np.mean(np.sum((p - centre) ** 2, axis=1)))) or 1.0
        return cls(p, lab, trees, centre, np.r_[np.full(3, 1.0 / radius), np.ones(3)], s)

    def fit(self, T: NDArray[np.float64], basis: NDArray[np.float64]) -> tuple[NDArray[np.float64], int]:
        """Gauss-Newton from ``T`` with steps in the span of ``basis`` (6, k; columns in the
        scaled parameters): the transform and iterations."""
        iterations = 0
        radius = 1.0 / float(self.scale[0])
        for iterations in range(1, self.s.max_iter + 1):  # noqa: B007 (the count is reported)
            if basis.shape[1] == 0:
                return T, 0
            J, r, w, _, c_t = self.system(T)
            Jb = (J * self.scale) @ basis
            a = -np.linalg.lstsq(Jb.T @ (Jb * w[:, None]), Jb.T @ (w * r), rcond=None)[0]
            step = self.scale * (basis @ a)
            T = _moved(T, step, c_t)  # the rotation is about the moved centroid
            if np.linalg.norm(step[:3]) * radius + np.linalg.norm(step[3:]) < self.s.tol_mm:
                break
        return T, iterations

    def restoring_t(
        self, T: NDArray[np.float64], directions: NDArray[np.float64], meat: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Per column of ``directions`` (6, 6: parameter steps, each 1 mm long with rotations
        scaled by the points' radius): the restoring score along it after moving the fit
        ``probe_mm`` times that both ways and re-pairing, over the score's cluster-robust spread
        at the fit (``meat``, the scores' middle of the sandwich): a t statistic, large where
        shape pins the direction."""
        c_t = T[:3, :3] @ self.centre + T[:3, 3]
        out = np.zeros(directions.shape[1])
        for k in range(directions.shape[1]):
            d = directions[:, k] * self.s.probe_mm
            pull = 0.0
            for sign in (1.0, -1.0):
                try:
                    J, r, w, _, _ = self.system(_moved(T, sign * d, c_t))
                except InputError:  # moved off the target: nothing pulls it back
                    pull = 0.0
                    break
                pull += sign * float((w * r) @ (J @ directions[:, k])) / 2
            out[k] = pull / np.sqrt(max(float(directions[:, k] @ meat @ directions[:, k]), 1e-300))
        return out

    def system(
        self, T: NDArray[np.float64], *, moved: bool = False
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int, NDArray[np.float64]]:
        """The Jacobian (K, 6), residuals and Huber weights of the pairs within ``max_pair_mm``
        at ``T``, their count, and the moved centroid the rotation is taken about (``moved``:
        instead, the paired source points moved by ``T``, (K, 3))."""
        max_pair_mm = self.s.max_pair_mm
        x = self.p @ T[:3, :3].T + T[:3, 3]
        c_t = T[:3, :3] @ self.centre + T[:3, 3]
        xs: list[NDArray[np.float64]] = []
        ns: list[NDArray[np.float64]] = []
        rs: list[NDArray[np.float64]] = []
        for c, (tree, tgt) in self.trees.items():
            sel = self.lab == c
            d, j = tree.query(x[sel], distance_upper_bound=max_pair_mm)
            ok = np.isfinite(d)
            xi, ji = x[sel][ok], j[ok]
            ni = tgt.normals[ji]
            xs.append(xi)
            ns.append(ni)
            rs.append(np.einsum("ij,ij->i", xi - tgt.points_mm[ji], ni))
        xa, na, ra = np.concatenate(xs), np.concatenate(ns), np.concatenate(rs)
        keep = int(ra.size)
        if keep < MIN_POINTS:
            raise InputError(
                f"only {keep} map boundary points lie within {max_pair_mm} mm of the volume's boundary of their "
                f"label; give an initial transform closer (a registration needs at least {MIN_POINTS})"
            )
        J = np.column_stack([np.cross(xa - c_t, na), na])
        return J, ra, _huber(ra), keep, (xa if moved else c_t)


def _cluster_scores(scores: NDArray[np.float64], points: NDArray[np.float64], cluster_mm: float) -> NDArray[np.float64]:
    """sum over clusters of g_c g_c^T, g_c the scores (K, 6) summed over the points in one cube
    of ``cluster_mm``, times C / (C - 1): the sandwich's middle for residuals correlated
    within a cube and independent between cubes."""
    if cluster_mm > 0:
        _, cluster = np.unique(np.floor(points / cluster_mm).astype(np.int64), axis=0, return_inverse=True)
        g = np.zeros((int(cluster.max()) + 1, scores.shape[1]))
        np.add.at(g, cluster.ravel(), scores)
    else:
        g = scores
    c = g.shape[0]
    out: NDArray[np.float64] = (g.T @ g) * (c / max(c - 1, 1))
    return out
