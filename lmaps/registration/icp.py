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
and loses what the free fit would have found (docs/registration.md). The refit's pinned
directions are probed again where it ends, until every one left pins: a direction can pin a
wrong minimum of the free fit and nothing on the way from the start. Last, the fit is made
again from starts moved ``probe_mm`` either way along each pinned direction: one that ends
beyond the reported uncertainty with a fit as good (the truncated squared residual per point)
is another minimum the data do not tell from this one, and the axes it moves along are listed
as unconstrained too (a small patch of a map fits a wrong pose as well as several others).

The map's own bias (``bias_mm``): a map from local sensors puts a surface where the readings
bled it, not where it is: the active shape writes a reading up to its reach beyond the tool,
and the grid puts a surface within half a voxel. The fit absorbs a displacement the whole
surface shares, so no residual shows it. Modelled as offsets along the normals, each
interface (a pair of labels meeting) displaced as a whole and, independently, each cube of
``cluster_mm`` of it, every offset of mean square ``bias_mm``^2 / 3 (uniform within
+-``bias_mm``); its covariance H^-1 (sum_g b^2/3 G_g G_g^T) H^-1, G_g the weighted Jacobian
summed over the pairs of one group, is added to the noise's. A prior from the sensor's
geometry, not a measurement: where the data say more (many clusters), the noise term wins.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.mapping.shapes import ShapeSpec
from lmaps.registration.boundary import BoundaryPoints

__all__ = ["AXES", "MIN_POINTS", "IcpSettings", "Registration", "icp", "map_bias_mm"]

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")  # the parameter order: rotation vector, then translation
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


def map_bias_mm(shapes: ShapeSpec, voxel_mm: float) -> float:
    """How far a map's surfaces may lie off the true ones (``IcpSettings.bias_mm``): the active
    shape writes a reading up to its reach beyond the tool, and the grid puts a surface within
    half a voxel."""
    return (shapes.active_diameter_mm - shapes.tool_diameter_mm) / 2 + voxel_mm / 2


@dataclass(frozen=True, eq=False)
class Registration:
    """transform (4, 4): source -> target coordinates (mm); rms_mm: the RMS point-to-plane
    residual of the pairs kept; pairs: how many; iterations; sd: (6,) standard deviations in
    AXES order (rad, mm), the noise's and the bias model's together, NaN where unconstrained;
    sd_noise: the noise's alone; unconstrained: the axis names of the weak directions;
    eigenvalues: of the scaled J^T W J, ascending."""

    transform: NDArray[np.float64]
    rms_mm: float
    pairs: int
    iterations: int
    sd: NDArray[np.float64]
    sd_noise: NDArray[np.float64]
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
    T0 = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    codes = [int(c) for c in np.unique(source.labels) if np.any(target.labels == c)]
    if source.n < MIN_POINTS or not codes:
        raise InputError(
            f"{source.n} map boundary points share a label with the volume's boundary; a rigid registration "
            f"needs at least {MIN_POINTS}"
        )
    pairing = _Pairing.of(source.of_labels(codes), target, codes, s)
    T, iterations = pairing.fit(T0, np.eye(6))
    pairs = pairing.system(T)
    vals, vecs = np.linalg.eigh(pairs.hessian(pairing.scale))
    weak = vals < s.weak * max(float(vals[-1]), 1e-300)
    if s.probe_mm > 0:
        weak |= pairing.restoring_t(T, vecs * pairing.scale[:, None], pairs.meat()) < s.probe_t
    while weak.any():
        # what the data cannot see stays where the start put it: fitted again from the start in
        # the pinned directions only (a slide along flat layers is the fit's noise, not a finding)
        T, iterations = pairing.fit(T0, vecs[:, ~weak])
        pairs = pairing.system(T)
        if s.probe_mm <= 0 or weak.all():
            break
        # the refit's pinned directions are probed again where it ended: a direction that pinned
        # the free fit's (wrong) minimum need not pin anything on the way from the start
        t = pairing.restoring_t(T, vecs[:, ~weak] * pairing.scale[:, None], pairs.meat())
        if (t >= s.probe_t).all():
            break
        weak[np.flatnonzero(~weak)[t < s.probe_t]] = True
    names: list[str] = []
    for k in np.flatnonzero(weak):
        v = np.abs(vecs[:, k])
        names.extend(AXES[i] for i in np.flatnonzero(v > 0.5 * v.max()))
    unconstrained = tuple(a for a in AXES if a in names)
    # the pinned directions only: the sandwich in their subspace
    strong = vecs[:, ~weak]
    inv = strong @ np.linalg.pinv(strong.T @ pairs.hessian(pairing.scale) @ strong) @ strong.T
    noise = inv @ pairs.meat(pairing.scale) @ inv
    bias = inv @ pairs.bias_meat(pairing.scale, pairing.across, s.bias_mm) @ inv

    def sd_of(cov: NDArray[np.float64]) -> NDArray[np.float64]:
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None)) * pairing.scale
        out: NDArray[np.float64] = np.where([a in unconstrained for a in AXES], np.nan, sd)
        return out

    if s.probe_mm > 0 and strong.shape[1]:
        # another minimum: a start moved the probe's distance along a pinned direction that ends
        # elsewhere, beyond the reported uncertainty, leaves the data's answer to the start
        elsewhere = pairing.elsewhere(T0, T, strong, sd_of(noise + bias))
        unconstrained = tuple(a for i, a in enumerate(AXES) if a in unconstrained or elsewhere[i])

    return Registration(T, float(np.sqrt(np.mean(pairs.r**2))), pairs.n, iterations, sd_of(noise + bias),
                        sd_of(noise), unconstrained, vals)


def _moved(T: NDArray[np.float64], step: NDArray[np.floating[Any]], c_t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``T`` followed by ``step`` (rotation vector, translation), the rotation about ``c_t``."""
    dT = np.eye(4)
    dT[:3, :3] = Rotation.from_rotvec(step[:3]).as_matrix()
    dT[:3, 3] = c_t + step[3:] - dT[:3, :3] @ c_t
    out: NDArray[np.float64] = dT @ T
    return out


@dataclass(frozen=True, eq=False)
class _Pairs:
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
        return _cluster_sums(J * (self.w * self.r)[:, None], self._clusters(), pad=True)

    def bias_meat(
        self, scale: NDArray[np.float64], across: tuple[NDArray[np.int64], NDArray[np.int64]], bias_mm: float
    ) -> NDArray[np.float64]:
        """The bias model's middle (the module notes): offsets of mean square bias_mm^2 / 3 per
        interface and per interface and cluster, each moving its pairs' residuals together
        (the two sides of one interface in opposite senses); ``across``: each source point's
        label and the label across its boundary."""
        if bias_mm <= 0:
            return np.zeros((6, 6))
        lab, acr = across[0][self.index], across[1][self.index]
        # one interface, one key, whichever side a point is on; a sign per side so that one
        # offset moves both sides' points the same way in space
        lo, hi = np.minimum(lab, acr), np.maximum(lab, acr)
        sign = np.where(lab <= acr, 1.0, -1.0)
        G = (self.J * scale) * (self.w * sign)[:, None]
        iface = np.unique(np.column_stack([lo, hi]), axis=0, return_inverse=True)[1].ravel()
        both = np.unique(np.column_stack([iface, self._clusters()]), axis=0, return_inverse=True)[1].ravel()
        return (_cluster_sums(G, iface) + _cluster_sums(G, both)) * (bias_mm**2 / 3.0)

    def _clusters(self) -> NDArray[np.int64]:
        if self.cluster_mm <= 0:
            return np.arange(self.n)
        _, c = np.unique(np.floor(self.x / self.cluster_mm).astype(np.int64), axis=0, return_inverse=True)
        out: NDArray[np.int64] = c.ravel()
        return out


@dataclass(frozen=True, eq=False)
class _Pairing:
    """One registration's fixed data: the source points, labels and labels across, a KD-tree
    of the target per label, the source centroid the rotation is taken about, the scale of the
    parameters (rotations as mm at the points' radius) and the settings."""

    p: NDArray[np.float64]
    lab: NDArray[np.int64]
    across: tuple[NDArray[np.int64], NDArray[np.int64]]
    trees: dict[int, tuple[cKDTree, BoundaryPoints]]
    centre: NDArray[np.float64]
    scale: NDArray[np.float64]
    s: IcpSettings

    @classmethod
    def of(cls, source: BoundaryPoints, target: BoundaryPoints, codes: list[int], s: IcpSettings) -> _Pairing:
        trees = {c: (cKDTree(t.points_mm), t) for c, t in ((c, target.of(c)) for c in codes)}
        p = source.points_mm
        centre = p.mean(axis=0)
        radius = float(np.sqrt(np.mean(np.sum((p - centre) ** 2, axis=1)))) or 1.0
        # without the labels across, each label's boundary counts as one interface
        other = np.full(source.n, -1, np.int64) if source.across is None else source.across
        return cls(p, source.labels, (source.labels, other), trees, centre,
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
            T = _moved(T, step, pairs.centre)  # the rotation is about the moved centroid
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
        short = _Pairing(self.p, self.lab, self.across, self.trees, self.centre, self.scale,
                         replace(self.s, max_iter=min(self.s.max_iter, ELSEWHERE_ITER)))
        for k in range(basis.shape[1]):
            for sign in (1.0, -1.0):
                start = _moved(T0, sign * self.s.probe_mm * self.scale * basis[:, k], c0)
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
                    pairs = self.system(_moved(T, sign * d, c_t))
                except InputError:  # moved off the target: nothing pulls it back
                    pull = 0.0
                    break
                pull += sign * float((pairs.w * pairs.r) @ (pairs.J @ directions[:, k])) / 2
            out[k] = pull / np.sqrt(max(float(directions[:, k] @ meat @ directions[:, k]), 1e-300))
        return out

    def system(self, T: NDArray[np.float64]) -> _Pairs:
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
        return _Pairs(J, ra, _huber(ra), xa, c_t, np.concatenate(ix), self.s.cluster_mm)


def _cluster_sums(scores: NDArray[np.float64], group: NDArray[np.int64], *, pad: bool = False) -> NDArray[np.float64]:
    """sum over groups of g g^T, g the rows of ``scores`` (K, 6) summed within one group; with
    ``pad``, times C / (C - 1) for C groups (the sandwich's small-sample correction)."""
    g = np.zeros((int(group.max()) + 1 if group.size else 0, scores.shape[1]))
    np.add.at(g, group, scores)
    c = g.shape[0]
    out: NDArray[np.float64] = (g.T @ g) * ((c / max(c - 1, 1)) if pad else 1.0)
    return out
