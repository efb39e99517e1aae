"""The pairs of one rigid registration (see :mod:`lmaps.registration.icp`): the settings, the
source's fixed data with a KD-tree of the target per label (:class:`Pairing`: the fit, the
probe, the other-minima check, the cost) and the pairs at one transform (:class:`Pairs`: the
Jacobian, residuals, weights and the sandwich's middles)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.registration.boundary import BoundaryPoints

__all__ = ["ELSEWHERE_ITER", "MIN_POINTS", "IcpSettings", "Pairing", "Pairs", "moved"]

MIN_POINTS = 12  # six parameters need well more than six pairs; refused below this
ELSEWHERE_ITER = 20  # Gauss-Newton steps of each fit from another start (the minimum check)


@dataclass(frozen=True)
class IcpSettings:
    """max_pair_mm: pairs farther apart are dropped; max_iter, tol_mm: stop rule;
    weak: an eigenvalue below ``weak`` times the largest is a direction the data do not pin;
    cluster_mm: the cubes within which residuals count as one measurement in the covariance
    (about a tool's size; 0: every pair its own); probe_mm, probe_t: the weak-direction probe
    (the module notes; probe_mm 0: eigenvalues only); bias_mm: how far the source's surfaces
    may lie off the true ones (the module notes; 0: the noise alone)."""

    max_pair_mm: float = 3.0
    max_iter: int = 60
    tol_mm: float = 1e-5
    weak: float = 1e-4
    cluster_mm: float = 5.0
    probe_mm: float = 1.0
    probe_t: float = 3.0
    bias_mm: float = 0.0


def huber(r: NDArray[np.float64]) -> NDArray[np.float64]:
    mad = float(np.median(np.abs(r - np.median(r)))) * 1.4826
    k = 1.345 * max(mad, 1e-9)
    a = np.abs(r)
    w: NDArray[np.float64] = np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))
    return w


def moved(T: NDArray[np.float64], step: NDArray[np.floating[Any]], c_t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``T`` followed by ``step`` (rotation vector, translation), the rotation about ``c_t``."""
    dT = np.eye(4)
    dT[:3, :3] = Rotation.from_rotvec(step[:3]).as_matrix()
    dT[:3, 3] = c_t + step[3:] - dT[:3, :3] @ c_t
    out: NDArray[np.float64] = dT @ T
    return out


@dataclass(frozen=True, eq=False)
class Pairs:
    """The pairs within ``max_pair_mm`` at one transform: the Jacobian J (K, 6), residuals r,
    Huber weights w, the moved source points x (K, 3), the moved centroid the rotation is taken
    about, the source index of each pair and the settings' cluster size."""

    J: NDArray[np.float64]
    r: NDArray[np.float64]
    w: NDArray[np.float64]
    x: NDArray[np.float64]
    centre: NDArray[np.float64]
    index: NDArray[np.int64]
    cluster_mm: float

    @property
    def n(self) -> int:
        return int(self.r.size)

    def hessian(self, scale: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """J^T W J (of the scaled parameters when ``scale`` is given)."""
        J = self.J if scale is None else self.J * scale
        out: NDArray[np.float64] = J.T @ (J * self.w[:, None])
        return out

    def meat(self, scale: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """The noise's middle of the sandwich: the weighted scores w r J summed per cluster."""
        J = self.J if scale is None else self.J * scale
        return cluster_sums(J * (self.w * self.r)[:, None], self._clusters(), pad=True)

    def bias_meat(
        self, scale: NDArray[np.float64], labels: NDArray[np.int64], across: NDArray[np.int64], bias_mm: float
    ) -> NDArray[np.float64]:
        """The bias model's middle (the module notes): offsets of mean square bias_mm^2 / 3 per
        interface and per interface and cluster, each moving its pairs' residuals together
        (the two sides of one interface in opposite senses); ``labels``, ``across``: each source
        point's label and the label across its boundary."""
        if bias_mm <= 0:
            return np.zeros((6, 6))
        lab, acr = labels[self.index], across[self.index]
        # one interface, one key, whichever side a point is on; a sign per side so that one
        # offset moves both sides' points the same way in space
        lo, hi = np.minimum(lab, acr), np.maximum(lab, acr)
        sign = np.where(lab <= acr, 1.0, -1.0)
        G = (self.J * scale) * (self.w * sign)[:, None]
        iface = np.unique(np.column_stack([lo, hi]), axis=0, return_inverse=True)[1].ravel()
        both = np.unique(np.column_stack([iface, self._clusters()]), axis=0, return_inverse=True)[1].ravel()
        return (cluster_sums(G, iface) + cluster_sums(G, both)) * (bias_mm**2 / 3.0)

    def _clusters(self) -> NDArray[np.int64]:
        if self.cluster_mm <= 0:
            return np.arange(self.n)
        _, c = np.unique(np.floor(self.x / self.cluster_mm).astype(np.int64), axis=0, return_inverse=True)
        out: NDArray[np.int64] = c.ravel()
        return out


@dataclass(frozen=True, eq=False)
class Pairing:
    """One registration's fixed data: the source points, labels and labels across, a KD-tree
    of the target per label, the source centroid the rotation is taken about, the scale of the
    parameters (rotations as mm at the points' radius) and the settings."""

    p: NDArray[np.float64]
    lab: NDArray[np.int64]
    across: NDArray[np.int64]
    trees: dict[int, tuple[cKDTree, BoundaryPoints]]
    centre: NDArray[np.float64]
    scale: NDArray[np.float64]
    s: IcpSettings

    @classmethod
    def of(cls, source: BoundaryPoints, target: BoundaryPoints, codes: list[int], s: IcpSettings) -> Pairing:
        trees = {c: (cKDTree(t.points_mm), t) for c, t in ((c, target.of(c)) for c in codes)}
        p = source.points_mm
        centre = p.mean(axis=0)
        radius = float(np.sqrt(np.mean(np.sum((p - centre) ** 2, axis=1)))) or 1.0
        # without the labels across, each label's boundary counts as one interface
        other = np.full(source.n, -1, np.int64) if source.across is None else source.across
        return cls(p, source.labels, other, trees, centre,
                   np.r_[np.full(3, 1.0 / radius), np.ones(3)], s)

    def fit(self, T: NDArray[np.float64], basis: NDArray[np.float64]) -> tuple[NDArray[np.float64], int]:
        """Gauss-Newton from ``T`` with steps in the span of ``basis`` (6, k; columns in the
        scaled parameters): the transform and iterations."""
        iterations = 0
        radius = 1.0 / float(self.scale[0])
        for iterations in range(1, self.s.max_iter + 1):  # noqa: B007 (the count is reported)
            if basis.shape[1] == 0:
                return T, 0
            pairs = self.system(T)
            Jb = (pairs.J * self.scale) @ basis
            a = -np.linalg.lstsq(Jb.T @ (Jb * pairs.w[:, None]), Jb.T @ (pairs.w * pairs.r), rcond=None)[0]
            step = self.scale * (basis @ a)
            T = moved(T, step, pairs.centre)  # the rotation is about the moved centroid
            if np.linalg.norm(step[:3]) * radius + np.linalg.norm(step[3:]) < self.s.tol_mm:
                break
        return T, iterations

    def elsewhere(
        self, T0: NDArray[np.float64], T: NDArray[np.float64], basis: NDArray[np.float64], sd: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Per axis: whether a fit from ``T0`` moved ``probe_mm`` either way along a column of
        ``basis`` (steps in its span, at most ELSEWHERE_ITER) ends farther from ``T`` than two
        ``sd`` (AXES order; and than a tenth of the move) with a fit at least as good
        (:meth:`cost`): a minimum the data do not prefer to ``T``'s. A start off the target, or
        one ending in a worse fit (a slower way to the same minimum, or a worse one), counts for
        nothing."""
        c0 = T0[:3, :3] @ self.centre + T0[:3, 3]
        c_t = T[:3, :3] @ self.centre + T[:3, 3]
        here = self.cost(T)
        far = np.zeros(6, dtype=bool)
        short = replace(self, s=replace(self.s, max_iter=min(self.s.max_iter, ELSEWHERE_ITER)))
        for k in range(basis.shape[1]):
            for sign in (1.0, -1.0):
                start = moved(T0, sign * self.s.probe_mm * self.scale * basis[:, k], c0)
                try:
                    Ti, _ = short.fit(start, basis)
                except InputError:
                    continue
                if self.cost(Ti) > here:
                    continue
                E = Ti @ np.linalg.inv(T)
                d = np.r_[Rotation.from_matrix(E[:3, :3]).as_rotvec(), E[:3, :3] @ c_t + E[:3, 3] - c_t]
                # returned within a tenth of the start's move (at the points' radius) is back
                far |= np.isfinite(sd) & (np.abs(d) > np.maximum(2 * sd, 0.1 * self.s.probe_mm * self.scale))
        return far

    def cost(self, T: NDArray[np.float64]) -> float:
        """The fit's truncated squared residual per source point at ``T`` (a point without a pair
        within ``max_pair_mm`` costs max_pair_mm^2): comparable between transforms, whatever
        pairs each keeps."""
        m2 = self.s.max_pair_mm**2
        try:
            pairs = self.system(T)
        except InputError:
            return np.inf
        return float((np.sum(np.minimum(pairs.r**2, m2)) + (self.p.shape[0] - pairs.n) * m2) / self.p.shape[0])

    def restoring_t(
        self, T: NDArray[np.float64], directions: NDArray[np.float64], meat: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Per column of ``directions`` (6, k: parameter steps, each 1 mm long with rotations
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
                    pairs = self.system(moved(T, sign * d, c_t))
                except InputError:  # moved off the target: nothing pulls it back
                    pull = 0.0
                    break
                pull += sign * float((pairs.w * pairs.r) @ (pairs.J @ directions[:, k])) / 2
            out[k] = pull / np.sqrt(max(float(directions[:, k] @ meat @ directions[:, k]), 1e-300))
        return out

    def system(self, T: NDArray[np.float64]) -> Pairs:
        """The pairs within ``max_pair_mm`` at ``T``; refused below MIN_POINTS."""
        max_pair_mm = self.s.max_pair_mm
        x = self.p @ T[:3, :3].T + T[:3, 3]
        c_t = T[:3, :3] @ self.centre + T[:3, 3]
        xs: list[NDArray[np.float64]] = []
        ns: list[NDArray[np.float64]] = []
        rs: list[NDArray[np.float64]] = []
        ix: list[NDArray[np.int64]] = []
        for c, (tree, tgt) in self.trees.items():
            sel = np.flatnonzero(self.lab == c)
            d, j = tree.query(x[sel], distance_upper_bound=max_pair_mm)
            ok = np.isfinite(d)
            xi, ji = x[sel][ok], j[ok]
            ni = tgt.normals[ji]
            xs.append(xi)
            ns.append(ni)
            rs.append(np.einsum("ij,ij->i", xi - tgt.points_mm[ji], ni))
            ix.append(sel[ok])
        xa, na, ra = np.concatenate(xs), np.concatenate(ns), np.concatenate(rs)
        if ra.size < MIN_POINTS:
            raise InputError(
                f"only {ra.size} map boundary points lie within {max_pair_mm} mm of the volume's boundary of their "
                f"label; give an initial transform closer (a registration needs at least {MIN_POINTS})"
            )
        J = np.column_stack([np.cross(xa - c_t, na), na])
        return Pairs(J, ra, huber(ra), xa, c_t, np.concatenate(ix), self.s.cluster_mm)


def cluster_sums(scores: NDArray[np.float64], group: NDArray[np.int64], *, pad: bool = False) -> NDArray[np.float64]:
    """sum over groups of g g^T, g the rows of ``scores`` (K, 6) summed within one group; with
    ``pad``, times C / (C - 1) for C groups (the sandwich's small-sample correction)."""
    g = np.zeros((int(group.max()) + 1 if group.size else 0, scores.shape[1]))
    np.add.at(g, group, scores)
    c = g.shape[0]
    out: NDArray[np.float64] = (g.T @ g) * ((c / max(c - 1, 1)) if pad else 1.0)
    return out
