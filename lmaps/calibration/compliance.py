"""Compliance: the linear deflection of the tool tip under the contact force, and its removal.

Conventions (shared with the synthetic recordings, see docs/calibration.md):

* ``F`` is the force the environment exerts on the tool, in newtons, in the force sensor's
  frame, which is taken to be aligned with the flange (and so the tool) axes;
* the pose log holds the *commanded* flange pose ``(p, R)`` in the base frame (the robot's
  kinematics, blind to deflection); the commanded tip is ``p + R @ tip_offset``;
* the deflection model is ``true_tip = commanded_tip + R @ (C @ F)`` with ``C`` the (3, 3)
  compliance in mm/N (diagonal for the paper's axis-independent model).

Estimation: during an approach ``a`` to a rigid obstacle the true tip stays at the contact
point ``c_a``, so every used sample ``s`` gives ``R(s) @ C @ F(s) - c_a = -tip(s)``: linear
in the entries of ``C`` and the contact points, solved by least squares (the contact points
eliminated by centring each approach on its mean, as in the pivot calibration). This holds
when the orientation changes during an approach; with a constant orientation a constant
force offset only moves ``c_a``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.calibration.contact import Approaches, check_free_motion, detect_approaches
from lmaps.calibration.tool import ToolModel
from lmaps.errors import CalibrationError, InputError
from lmaps.types import ForceLog, PoseLog

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
Model = Literal["diagonal", "full"]


@dataclass(frozen=True, eq=False)
class Compliance:
    """A linear tool compliance.

    matrix_mm_per_n : (3, 3) float64, mm/N, maps the tool-frame force to the tool-frame
        deflection of the tip; diagonal for ``model="diagonal"``
    model : "diagonal" (independent axes, the paper's model) or "full"
    """

    matrix_mm_per_n: F64
    model: Model = "diagonal"

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix_mm_per_n, dtype=np.float64)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise InputError(f"compliance: expected a finite (3, 3) matrix, got {m.shape}")
        if self.model not in ("diagonal", "full"):
            raise InputError(f"compliance: model must be 'diagonal' or 'full', not {self.model!r}")
        if self.model == "diagonal" and np.any(m[~np.eye(3, dtype=bool)] != 0):
            raise InputError("compliance: a diagonal model with off-diagonal terms")
        object.__setattr__(self, "matrix_mm_per_n", m)

    @classmethod
    def per_axis(cls, mm_per_n: ArrayLike) -> Compliance:
        """The axis-independent model from three compliances (x, y, z), mm/N."""
        c = np.asarray(mm_per_n, dtype=np.float64)
        if c.shape != (3,):
            raise InputError(f"compliance: expected 3 per-axis values, got shape {c.shape}")
        return cls(np.diag(c), "diagonal")

    @property
    def per_axis_mm_per_n(self) -> F64:
        return np.asarray(np.diag(self.matrix_mm_per_n), dtype=np.float64)

    def deflection_mm(self, orientation: F64, force_n: F64) -> F64:
        """(N, 3) base-frame deflection ``R @ (C @ F)`` for (N, 4) xyzw and (N, 3) forces."""
        from scipy.spatial.transform import Rotation

        local = np.asarray(force_n, dtype=np.float64) @ self.matrix_mm_per_n.T
        return np.asarray(Rotation.from_quat(orientation).apply(local),
                          dtype=np.float64).reshape(-1, 3)

    def contact_force_n(self, orientation: F64, commanded_tip_mm: F64,
                        contact_mm: ArrayLike) -> F64:
        """The inverse: the (N, 3) tool-frame force that holds the tip at ``contact_mm``.

        ``F = C^-1 @ R^T @ (contact - commanded_tip)``; use it to synthesise recordings of
        a tip locked on a rigid obstacle (zero it where the tip is not in contact).
        """
        from scipy.spatial.transform import Rotation

        gap = np.asarray(contact_mm, dtype=np.float64) - np.asarray(commanded_tip_mm)
        local = Rotation.from_quat(orientation).inv().apply(gap).reshape(-1, 3)
        return np.asarray(np.linalg.solve(self.matrix_mm_per_n, local.T).T, dtype=np.float64)


def correct_tip_positions(
    commanded_tip_mm: F64, orientation: F64, force_n: F64, compliance: Compliance
) -> F64:
    """True tip positions ``commanded + R @ (C @ F)``, (N, 3) mm, base frame.

    commanded_tip_mm : (N, 3) mm; orientation : (N, 4) xyzw flange orientations;
    force_n : (N, 3) N, tool frame, the force on the tool at the same instants
    """
    tips = np.asarray(commanded_tip_mm, dtype=np.float64)
    if tips.shape != np.shape(force_n) or tips.shape[0] != np.shape(orientation)[0]:
        raise InputError(
            f"deflection correction: {tips.shape} tips, {np.shape(orientation)} orientations "
            f"and {np.shape(force_n)} forces do not match"
        )
    return tips + compliance.deflection_mm(orientation, force_n)


def force_at(force: ForceLog, t_ns: I64) -> F64:
    """(N, 3) force linearly interpolated at ``t_ns`` (held at the ends of the force log)."""
    if force.t_ns.size == 0:
        raise InputError("deflection correction: the force log is empty")
    tf = (force.t_ns - force.t_ns[0]).astype(np.float64)
    tq = (np.asarray(t_ns) - force.t_ns[0]).astype(np.float64)
    return np.stack([np.interp(tq, tf, force.force[:, k]) for k in range(3)], axis=1)


def correct_pose_log(poses: PoseLog, force: ForceLog, compliance: Compliance) -> PoseLog:
    """The flange poses shifted by the deflection: their tips are the true tip positions.

    The deflection is a translation of the tip; shifting the flange by the same vector
    keeps ``tip = p + R @ tip_offset`` valid for any tool offset. Orientations unchanged.
    """
    shift = compliance.deflection_mm(poses.orientation, force_at(force, poses.t_ns))
    return PoseLog(poses.t_ns, poses.position + shift, poses.orientation,
                   frame_id=poses.frame_id, child_frame_id=poses.child_frame_id)


def true_tip_positions(
    poses: PoseLog, tool: ToolModel, force: ForceLog | None = None,
    compliance: Compliance | None = None,
) -> F64:
    """(N, 3) mm tip positions of a pose log, corrected for the deflection when a force log
    and a compliance are given: ``p + R @ t + R @ (C @ F)``, F interpolated to the poses."""
    from lmaps.calibration.tool import tip_positions

    tips = tip_positions(poses, tool)
    if force is None or compliance is None or poses.t_ns.size == 0:
        return tips
    return tips + compliance.deflection_mm(poses.orientation, force_at(force, poses.t_ns))


def poses_at(poses: PoseLog, t_ns: I64) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Positions (M, 3) and rotation matrices (M, 3, 3) at the ``t_ns`` inside the pose log.

    Linear in position, spherical-linear in rotation (lmaps.transforms.interpolate); returns
    also the (N,) mask of the queries inside the log's time range (the others are dropped).
    """
    from scipy.spatial.transform import Rotation

    from lmaps.transforms import interpolate

    t_u, first = np.unique(poses.t_ns, return_index=True)
    if t_u.size == 0:
        raise InputError("compliance: the pose log is empty")
    inside = (t_ns >= t_u[0]) & (t_ns <= t_u[-1])
    pos, quat = interpolate(t_u, poses.position[first], poses.orientation[first], t_ns[inside])
    R = Rotation.from_quat(quat).as_matrix().reshape(-1, 3, 3)
    return pos, np.asarray(R, dtype=np.float64), inside


#: least R^2 of the deflection on a loaded tool axis (see ComplianceEstimate.from_logs)
MIN_R2 = 0.9


@dataclass(frozen=True, eq=False)
class ComplianceEstimate:
    """A compliance fitted to approaches, with its diagnostics.

    compliance : the fitted model
    std_mm_per_n : (3, 3) standard errors of the matrix entries (0 where not fitted)
    full_matrix_mm_per_n : (3, 3) the full-matrix fit, for the independence check (None
        when the force directions do not determine it)
    force_n, deflection_mm, residual_mm : (M, 3) tool frame, per used sample: the force,
        the deflection ``R^T (contact - commanded_tip)`` and what the model leaves of it
    approach : (M,) int64, the approach of each used sample (index into ``approaches``)
    approaches : the detected contact episodes (sample indices into the force log)
    used_approaches : (K,) bool, episodes with enough samples below f_max
    contact_t_ns : (K,) int64, time of each episode's first contact sample
    contact_mm : (K_used, 3) base frame, the estimated contact point of each used approach
    error_before_mm, error_after_mm : (M,) tip position error before and after subtracting
        the estimated deflection (3-D distances)
    """

    compliance: Compliance
    std_mm_per_n: F64
    full_matrix_mm_per_n: F64 | None
    force_n: F64
    deflection_mm: F64
    residual_mm: F64
    approach: I64
    approaches: Approaches
    used_approaches: NDArray[np.bool_]
    contact_t_ns: I64
    contact_mm: F64
    error_before_mm: F64
    error_after_mm: F64
    error_after_cv_mm: F64 | None

    @property
    def samples_used(self) -> int:
        return int(self.approach.size)

    @property
    def r2(self) -> F64:
        """(3,) per tool axis, 1 - SS_res / SS_tot of the deflection (linearity)."""
        d = self.deflection_mm
        ss_tot = np.sum((d - d.mean(axis=0)) ** 2, axis=0)
        ss_res = np.sum(self.residual_mm**2, axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.asarray(np.where(ss_tot > 0, 1.0 - ss_res / ss_tot, np.nan))

    @property
    def residual_rms_mm(self) -> F64:
        return np.asarray(np.sqrt(np.mean(self.residual_mm**2, axis=0)), dtype=np.float64)

    @property
    def nonlinearity(self) -> F64:
        """(3,) per axis, relative change of the secant compliance over the force range: fit
        ``d_k = (a + b |F|) F_k`` and report ``|b| max|F| / |a|`` (0 for a linear spring,
        0.1 for a compliance that changes by 10 % between no load and the largest load)."""
        out = np.full(3, np.nan)
        mag = np.linalg.norm(self.force_n, axis=1)
        for k in range(3):  # three small fits, one per axis
            f = self.force_n[:, k]
            if np.ptp(f) == 0:
                continue
            X = np.stack([f, f * mag], axis=1)
            (a, b), *_ = np.linalg.lstsq(X, self.deflection_mm[:, k], rcond=None)
            if a != 0:
                out[k] = abs(b) * mag.max() / abs(a)
        return out

    @property
    def offdiag_ratio(self) -> F64 | None:
        """(3, 3) |C_ij| / sqrt(|C_ii C_jj|) of the full fit (independence; 0 on the
        diagonal), or None without a full fit."""
        m = self.full_matrix_mm_per_n
        if m is None:
            return None
        d = np.sqrt(np.abs(np.outer(np.diag(m), np.diag(m))))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(d > 0, np.abs(m) / d, np.inf)
        np.fill_diagonal(r, 0.0)
        return np.asarray(r, dtype=np.float64)

    # -- estimation -----------------------------------------------------------------------
    @classmethod
    def from_logs(
        cls,
        force: ForceLog,
        poses: PoseLog,
        *,
        tool: ToolModel | None = None,
        model: Model = "diagonal",
        f_max_n: float = 30.0,
        contact_threshold_n: float | None = None,
        release_threshold_n: float | None = None,
        contact_sigma: float = 8.0,
        min_contact_n: float = 0.5,
        segments_ns: I64 | None = None,
        min_samples: int = 5,
        min_axis_force_n: float = 2.0,
        min_direction_ratio: float = 0.05,
        cross_validate: bool = True,
        min_r2: float = MIN_R2,
    ) -> ComplianceEstimate:
        """Fit the compliance to approaches of a rigid obstacle.

        force : the force on the tool (sensor axes = flange axes); poses : commanded flange
        poses, interpolated to the force times; tool : the tip offset (default: the flange
        origin, exact when the orientation is constant during each approach)
        model : "diagonal" (per-axis) or "full" (3x3)
        f_max_n : samples are used until |F| first exceeds it (the paper: 30 N)
        contact_threshold_n, release_threshold_n, contact_sigma, min_contact_n,
        segments_ns : contact detection, see :mod:`lmaps.calibration.contact`
        min_samples : fewest samples below f_max for an approach to be used
        min_axis_force_n : every tool axis must be loaded beyond this (diagonal model)
        min_direction_ratio : least ratio of the smallest to the largest singular value of
            the used forces for a full-matrix fit (the approach directions must span 3-D)
        cross_validate : also compute the leave-one-approach-out error after correction
        min_r2 : least R^2 of the deflection on every loaded tool axis (peak |F_k| beyond
            min_axis_force_n); a poorer fit (no rigid obstacle: milling, slipping contacts)
            is refused as degenerate; 0 or less accepts any fit

        The force must be zeroed in free motion: a session whose first contact episode
        starts at the first sample, or one episode of which spans most of the session, is
        refused (:func:`lmaps.calibration.contact.check_free_motion`).
        """
        if model not in ("diagonal", "full"):
            raise InputError(f"compliance: model must be 'diagonal' or 'full', not {model!r}")
        if force.t_ns.size == 0:
            raise CalibrationError("compliance: the force log is empty")
        pos, R_all, inside = poses_at(poses, force.t_ns)
        if inside.sum() < 2:
            raise CalibrationError(
                "compliance: the force and pose logs do not overlap in time "
                f"(force {force.t_ns[0]}..{force.t_ns[-1]} ns, pose "
                f"{poses.t_ns[0]}..{poses.t_ns[-1]} ns)"
            )
        if tool is not None and tool.flange_frame and poses.child_frame_id and (
            tool.flange_frame != poses.child_frame_id
        ):
            raise InputError(
                f"compliance: the pose log gives frame {poses.child_frame_id!r} but tool "
                f"{tool.name!r} is calibrated for {tool.flange_frame!r}"
            )
        t = force.t_ns[inside]
        F = force.force[inside]
        offset = tool.tip_offset_mm if tool is not None else np.zeros(3)
        tips = pos + np.einsum("nij,j->ni", R_all, offset)
        appr = detect_approaches(
            t, F, f_max_n=f_max_n, contact_threshold_n=contact_threshold_n,
            release_threshold_n=release_threshold_n, contact_sigma=contact_sigma,
            min_contact_n=min_contact_n, segments_ns=segments_ns,
        )
        check_free_motion(appr, F)  # an un-tared offset merges every approach into one
        good = appr.samples >= max(min_samples, 2)
        if not good.any():
            peak = float(np.linalg.norm(F, axis=1).max())
            if appr.count == 0:
                raise CalibrationError(
                    f"compliance: no contact found: |F| peaks at {peak:.3g} N, below the "
                    f"contact threshold {appr.contact_threshold_n:.3g} N (noise floor "
                    f"{appr.noise_floor_n:.3g} N)"
                )
            raise CalibrationError(
                f"compliance: {appr.count} contacts found but none has {min_samples} samples "
                f"between first contact and f_max {f_max_n:g} N; approach more slowly or "
                "record faster"
            )
        # used samples: from first contact up to f_max, vectorised over approaches
        start, stop = appr.start[good], appr.stop[good]
        lengths = stop - start
        aid_local = np.repeat(np.arange(start.size), lengths)
        offs = np.cumsum(lengths) - lengths
        s = np.repeat(start, lengths) + (np.arange(lengths.sum()) - np.repeat(offs, lengths))
        Rs, Fs = R_all[s], F[s]
        _check_loads(Fs, model, min_axis_force_n, min_direction_ratio)
        # R(s) C F(s) - c_a = -tip(s): C and one contact point per approach; the contact
        # points are eliminated by centring each approach's rows on their mean.
        A_diag = Rs * Fs[:, None, :]
        A_full = np.einsum("mij,ml->mijl", Rs, Fs).reshape(-1, 3, 9)
        b = -tips[s]
        k = start.size
        b_c = b - _group_mean(b, aid_local, k)[aid_local]
        sv = np.linalg.svd(Fs, compute_uv=False)
        full_x = None
        if sv[-1] >= min_direction_ratio * sv[0]:
            A_fc = A_full - _group_mean(A_full, aid_local, k)[aid_local]
            try:
                full_x = _lstsq(A_fc, b_c, 3 * k)[0]
            except CalibrationError:
                if model == "full":
                    raise
                full_x = None  # the independence check is then not available
        A = A_diag if model == "diagonal" else A_full
        A_c = A - _group_mean(A, aid_local, k)[aid_local]
        x, cov = _lstsq(A_c, b_c, 3 * k)
        if model == "diagonal":
            matrix = np.diag(x)
            std = np.diag(np.sqrt(np.clip(np.diag(cov), 0, None)))
        else:
            matrix = x.reshape(3, 3)
            std = np.sqrt(np.clip(np.diag(cov), 0, None)).reshape(3, 3)
        true_tip = tips[s] + np.einsum("mij,j->mi", A, x)
        contact = _group_mean(true_tip, aid_local, k)  # (K, 3) estimated contact points
        e = contact[aid_local] - true_tip  # base-frame error after correction
        before = contact[aid_local] - tips[s]
        resid = np.einsum("mji,mj->mi", Rs, e)  # tool frame
        deflection = np.einsum("mji,mj->mi", Rs, before)
        cv = _loo_error(A_c, b_c, aid_local, k) if cross_validate else None
        approach_ids = np.flatnonzero(good)[aid_local]
        est = cls(
            compliance=Compliance(matrix, model),
            std_mm_per_n=np.asarray(std, dtype=np.float64),
            full_matrix_mm_per_n=None if full_x is None else full_x.reshape(3, 3),
            force_n=Fs, deflection_mm=deflection, residual_mm=resid,
            approach=approach_ids.astype(np.int64), approaches=appr, used_approaches=good,
            contact_t_ns=t[appr.start],
            contact_mm=contact,
            error_before_mm=np.linalg.norm(before, axis=1),
            error_after_mm=np.linalg.norm(e, axis=1), error_after_cv_mm=cv,
        )
        _check_fit(est, min_axis_force_n, min_r2)
        return est


def _check_fit(est: ComplianceEstimate, min_axis_force_n: float, min_r2: float) -> None:
    """Refuse a fit that explains too little of the deflection on a loaded axis."""
    if not np.isfinite(min_r2):
        raise InputError(f"compliance: min_r2 must be a finite number, got {min_r2}")
    if min_r2 <= 0:
        return
    r2 = est.r2
    loaded = np.abs(est.force_n).max(axis=0) >= min_axis_force_n
    poor = np.flatnonzero(loaded & np.isfinite(r2) & (r2 < min_r2))
    if poor.size:
        ratio = est.offdiag_ratio
        extra = (f"; largest off-diagonal term {float(ratio.max()):.3g} of the diagonal"
                 if ratio is not None and np.isfinite(ratio.max()) else "")
        raise CalibrationError(
            f"compliance: degenerate fit: R^2 {', '.join(f'{v:.3g}' for v in r2)} on tool x, "
            f"y, z, below {min_r2:g} on loaded axis {', '.join('xyz'[k] for k in poor)}{extra}; "
            "the session does not look like approaches to a rigid obstacle (accept anyway "
            "with min_r2 0, lmaps compliance estimate --min-r2 0)"
        )


def _check_loads(F: F64, model: Model, min_axis_force_n: float, min_ratio: float) -> None:
    peak = np.abs(F).max(axis=0)
    weak = np.flatnonzero(peak < min_axis_force_n)
    if weak.size:
        axes = ", ".join("xyz"[k] for k in weak)
        raise CalibrationError(
            f"compliance: tool axis {axes} never loaded beyond {min_axis_force_n:g} N (peaks "
            f"{', '.join(f'{v:.3g}' for v in peak)} N on x, y, z): its compliance is not "
            "determined; approach the obstacle in orientations that load every tool axis"
        )
    if model == "full":
        sv = np.linalg.svd(F, compute_uv=False)
        if sv[-1] < min_ratio * sv[0]:
            raise CalibrationError(
                f"compliance: the contact forces span too few directions for a full 3x3 "
                f"fit (singular value ratio {sv[-1] / sv[0]:.3g} < {min_ratio:g}); approach "
                "in more, differing orientations or fit the diagonal model"
            )


def _group_mean(x: F64, group: I64, k: int) -> F64:
    """(k, ...) mean of the rows of ``x`` per group id."""
    total = np.zeros((k, *x.shape[1:]))
    np.add.at(total, group, x)
    count = np.bincount(group, minlength=k).astype(np.float64)
    return total / count.reshape(-1, *([1] * (x.ndim - 1)))


def _lstsq(A: F64, b: F64, nuisance: int) -> tuple[F64, F64]:
    """Least squares over stacked (M, 3, p) rows; the solution and its covariance.

    ``nuisance`` parameters were eliminated from the rows (they reduce the degrees of
    freedom of the residual variance)."""
    p = A.shape[2]
    A2 = A.reshape(-1, p)
    b2 = b.reshape(-1)
    N = A2.T @ A2
    eig = np.linalg.eigvalsh(N)
    if eig[0] <= 1e-12 * max(eig[-1], 1e-300):
        raise CalibrationError(
            f"compliance: the approaches do not determine the {p} compliance terms "
            f"(condition number {eig[-1] / max(eig[0], 1e-300):.3g})"
        )
    x = np.asarray(np.linalg.solve(N, A2.T @ b2), dtype=np.float64)
    dof = max(b2.size - p - nuisance, 1)
    sigma2 = float(np.sum((b2 - A2 @ x) ** 2)) / dof
    return x, np.asarray(sigma2 * np.linalg.inv(N), dtype=np.float64)


def _loo_error(A: F64, b: F64, aid: I64, k: int) -> F64 | None:
    """Leave-one-approach-out error after correction, per sample (needs >= 2 approaches)."""
    if k < 2:
        return None
    p = A.shape[2]
    NA = np.einsum("mki,mkj->mij", A, A)
    Nb = np.einsum("mki,mk->mi", A, b)
    Na = np.zeros((k, p, p))
    ra = np.zeros((k, p))
    np.add.at(Na, aid, NA)
    np.add.at(ra, aid, Nb)
    Nl = Na.sum(axis=0)[None] - Na
    rl = ra.sum(axis=0)[None] - ra
    eig = np.linalg.eigvalsh(Nl)
    if np.any(eig[:, 0] <= 1e-12 * eig[:, -1]):
        return None  # some approach alone determines a term
    xl = np.linalg.solve(Nl, rl[..., None])[..., 0]
    e = b - np.einsum("mij,mj->mi", A, xl[aid])
    return np.asarray(np.linalg.norm(e, axis=1), dtype=np.float64)
