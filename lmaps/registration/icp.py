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

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.mapping.shapes import ShapeSpec
from lmaps.registration.boundary import BoundaryPoints
from lmaps.registration.pairing import MIN_POINTS, IcpSettings, Pairing

__all__ = ["AXES", "MIN_POINTS", "IcpSettings", "Registration", "icp", "map_bias_mm"]

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")  # the parameter order: rotation vector, then translation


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
    pairing = Pairing.of(source.of_labels(codes), target, codes, s)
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
    bias = inv @ pairs.bias_meat(pairing.scale, pairing.lab, pairing.across, s.bias_mm) @ inv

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
