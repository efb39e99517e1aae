"""Pivot calibration: the tip offset in the flange frame and the pivot point in base.

While the tip rests in a fixed divot and the tool rotates, every flange pose ``(R_i, p_i)``
satisfies ``R_i @ t + p_i = c`` with ``t`` the tip offset (flange frame) and ``c`` the pivot
(base frame). Stacked over the poses this is the linear system ``[R_i, -I] [t; c] = -p_i``,
solved by least squares (with ``c`` eliminated: ``(R_i - R_mean) t = -(p_i - p_mean)``).

Robustness: least median of squares over random 4-pose subsets gives a start that
tolerates up to half of the poses being outliers (tip slipped, tracking glitch); then
poses whose residual distance exceeds ``reject_sigma`` robust standard deviations are
rejected and the rest refitted by plain least squares, until the set of used poses no
longer changes (Rousseeuw's reweighted least squares).

Degenerate data are refused with a :class:`CalibrationError`: fewer than ``min_poses``
poses, a rotation span below ``min_rotation_deg`` from the mean orientation, or rotations
all about one axis (span about any second axis below ``min_second_axis_deg``), for which
the offset along that axis is not determined.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.calibration.tool import ToolModel, as_vector3
from lmaps.errors import CalibrationError, InputError
from lmaps.types import PoseLog

F64 = NDArray[np.float64]

#: sqrt of the median of a chi-square with 3 degrees of freedom: the median 3-D distance of
#: isotropic Gaussian residuals is this many per-axis standard deviations.
_CHI3_MEDIAN = 1.5381722
_SUBSET = 4
_SCORE_BLOCK = 64
_SCORE_POSES = 2000


@dataclass(frozen=True, eq=False)
class RotationSpread:
    """How much a set of orientations rotates (degrees), measured in the flange frame.

    span_deg : largest angle between a pose and the mean orientation
    second_axis_deg : largest rotation component about any axis other than the main one
    main_axis : (3,) unit vector, the main rotation axis in the flange frame
    """

    span_deg: float
    second_axis_deg: float
    main_axis: F64

    @classmethod
    def from_matrices(cls, rotations: F64) -> RotationSpread:
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_matrix(rotations)
        delta = (rot.mean().inv() * rot).as_rotvec()  # (N, 3), flange-frame axes, radians
        angles = np.linalg.norm(delta, axis=1)
        _, _, vt = np.linalg.svd(delta, full_matrices=False)
        second = np.abs(delta @ vt[1]) if vt.shape[0] > 1 else np.zeros(1)
        return cls(
            span_deg=float(np.degrees(angles.max())),
            second_axis_deg=float(np.degrees(second.max())),
            main_axis=np.asarray(vt[0], dtype=np.float64),
        )


@dataclass(frozen=True, eq=False)
class BlueprintComparison:
    """The calibrated offset against the offset from the tool drawing.

    blueprint_mm : (3,) the blueprint tip offset (flange frame)
    correction_mm : (3,) calibrated minus blueprint offset (flange frame)
    improvement_mm : |correction|: the tip position error of the blueprint, the same in
        every pose, that the calibration removes
    blueprint_rms_mm : RMS scatter of the blueprint tip positions about their mean over the
        used poses (0 for a perfect blueprint); compare with the calibration's ``rms_mm``
    """

    blueprint_mm: F64
    correction_mm: F64
    improvement_mm: float
    blueprint_rms_mm: float


@dataclass(frozen=True, eq=False)
class PivotCalibration:
    """The result of a pivot calibration over N poses.

    tip_offset_mm : (3,) float64, mm, tip in the flange frame
    pivot_mm : (3,) float64, mm, pivot (divot) point in the base frame
    residuals_mm : (N, 3) float64, mm, base frame, ``R_i t + p_i - c`` for every pose
    used : (N,) bool, the poses of the final fit (the others are rejected outliers)
    covariance_mm2 : (6, 6) float64, mm^2, of ``[t; c]`` from the residual variance
    bootstrap_std_mm : (6,) float64 or None, bootstrap standard deviations of ``[t; c]``
    sigma_mm : per-axis residual standard deviation of the used poses (unbiased, 3n - 6 dof)
    threshold_mm : residual distance above which a pose was rejected (inf without robustness)
    spread : the rotation spread of the used poses
    blueprint : the comparison with a blueprint offset, when one was given
    """

    tip_offset_mm: F64
    pivot_mm: F64
    residuals_mm: F64
    used: NDArray[np.bool_]
    covariance_mm2: F64
    bootstrap_std_mm: F64 | None
    sigma_mm: float
    threshold_mm: float
    spread: RotationSpread
    blueprint: BlueprintComparison | None = None
    flange_frame: str = "flange"
    base_frame: str = "base"

    # -- derived figures ------------------------------------------------------------------
    @property
    def distances_mm(self) -> F64:
        """(N,) residual distance of every pose, mm."""
        return np.asarray(np.linalg.norm(self.residuals_mm, axis=1), dtype=np.float64)

    @property
    def rms_mm(self) -> float:
        """Root mean square of the 3-D residual distances over the used poses."""
        d = self.distances_mm[self.used]
        return float(np.sqrt(np.mean(d * d)))

    @property
    def max_residual_mm(self) -> float:
        return float(self.distances_mm[self.used].max())

    @property
    def poses_used(self) -> int:
        return int(self.used.sum())

    @property
    def rejected(self) -> NDArray[np.intp]:
        """Indices of the rejected poses, in the order of the pose log."""
        return np.flatnonzero(~self.used)

    @property
    def tip_offset_std_mm(self) -> F64:
        std = self.bootstrap_std_mm if self.bootstrap_std_mm is not None else self._cov_std()
        return std[:3]

    @property
    def pivot_std_mm(self) -> F64:
        std = self.bootstrap_std_mm if self.bootstrap_std_mm is not None else self._cov_std()
        return std[3:]

    def _cov_std(self) -> F64:
        return np.sqrt(np.clip(np.diag(self.covariance_mm2), 0.0, None))

    def tool(self, *, name: str = "tool") -> ToolModel:
        """The calibrated tool model."""
        return ToolModel(self.tip_offset_mm.copy(), name=name, flange_frame=self.flange_frame,
                         base_frame=self.base_frame)

    # -- estimation -----------------------------------------------------------------------
    @classmethod
    def from_poses(
        cls,
        poses: PoseLog,
        *,
        robust: bool = True,
        reject_sigma: float = 4.5,
        scale_floor_mm: float = 1e-3,
        min_poses: int = 6,
        min_rotation_deg: float = 10.0,
        min_second_axis_deg: float = 5.0,
        blueprint_mm: ArrayLike | None = None,
        bootstrap: int = 0,
        subsets: int = 300,
        seed: int = 0,
    ) -> PivotCalibration:
        """Calibrate from a pose log of the flange (in base) pivoting about a fixed tip.

        robust : reject outlier poses (least median of squares start, then reweighted
            least squares); ``False`` fits all poses
        reject_sigma : rejection threshold in robust per-axis standard deviations of the
            3-D residual distance (4.5 rejects ~1.5e-4 of Gaussian inliers)
        scale_floor_mm : lower bound of that standard deviation, so that noise-free data do
            not reject poses for rounding errors
        min_poses, min_rotation_deg, min_second_axis_deg : the degeneracy thresholds
        blueprint_mm : a nominal tip offset to compare with
        bootstrap : number of bootstrap resamples of the used poses (0: covariance only)
        subsets, seed : the random 4-pose subsets of the robust start
        """
        from scipy.spatial.transform import Rotation

        if poses.t_ns.size == 0:
            raise CalibrationError("pivot calibration: the pose log is empty")
        rotations = Rotation.from_quat(poses.orientation).as_matrix()
        return cls.from_arrays(
            rotations, poses.position, robust=robust, reject_sigma=reject_sigma,
            scale_floor_mm=scale_floor_mm, min_poses=min_poses,
            min_rotation_deg=min_rotation_deg, min_second_axis_deg=min_second_axis_deg,
            blueprint_mm=blueprint_mm, bootstrap=bootstrap, subsets=subsets, seed=seed,
            flange_frame=poses.child_frame_id, base_frame=poses.frame_id,
        )

    @classmethod
    def from_arrays(
        cls,
        rotations: F64,
        positions: F64,
        *,
        robust: bool = True,
        reject_sigma: float = 4.5,
        scale_floor_mm: float = 1e-3,
        min_poses: int = 6,
        min_rotation_deg: float = 10.0,
        min_second_axis_deg: float = 5.0,
        blueprint_mm: ArrayLike | None = None,
        bootstrap: int = 0,
        subsets: int = 300,
        seed: int = 0,
        flange_frame: str = "flange",
        base_frame: str = "base",
    ) -> PivotCalibration:
        """As :meth:`from_poses`, from (N, 3, 3) rotation matrices and (N, 3) positions."""
        R = np.asarray(rotations, dtype=np.float64)
        p = np.asarray(positions, dtype=np.float64)
        n = p.shape[0] if p.ndim == 2 else -1
        if R.shape != (n, 3, 3) or p.shape != (n, 3):
            raise InputError(
                f"pivot calibration: expected (N, 3, 3) rotations and (N, 3) positions, got "
                f"{R.shape} and {p.shape}"
            )
        if reject_sigma <= 0 or scale_floor_mm <= 0:
            raise InputError("pivot calibration: reject_sigma and scale_floor_mm must be > 0")
        if bootstrap < 0:
            raise InputError(f"pivot calibration: bootstrap must be >= 0, got {bootstrap}")
        min_poses = max(int(min_poses), 3)
        _check_geometry(R, min_poses, min_rotation_deg, min_second_axis_deg, "the log")

        used = np.ones(n, dtype=bool)
        threshold = np.inf
        if robust:
            rng = np.random.default_rng(seed)
            t0, c0 = _lmeds_start(R, p, subsets, rng)
            d = np.linalg.norm(_residuals(R, p, t0, c0), axis=1)
            sigma = max(float(np.median(d)) / _CHI3_MEDIAN, scale_floor_mm)
            for _ in range(50):
                threshold = reject_sigma * sigma
                new_used = d <= threshold
                if new_used.sum() < min_poses:
                    raise CalibrationError(
                        f"pivot calibration: only {int(new_used.sum())} of {n} poses agree "
                        f"within {threshold:.3g} mm, need {min_poses}; the tip did not stay "
                        "in the divot or the poses are not of the tool that pivots"
                    )
                t, c = _solve(R[new_used], p[new_used])
                d = np.linalg.norm(_residuals(R, p, t, c), axis=1)
                k = int(new_used.sum())
                sigma_fit = float(np.sqrt(np.sum(d[new_used] ** 2) / max(3 * k - 6, 1)))
                sigma = max(sigma_fit, scale_floor_mm)
                converged = np.array_equal(new_used, used)
                used = new_used
                if converged:
                    break
            if used.sum() < n:
                _check_geometry(R[used], min_poses, min_rotation_deg, min_second_axis_deg,
                                "the poses kept after rejecting outliers")
        t, c = _solve(R[used], p[used])
        res = _residuals(R, p, t, c)
        k = int(used.sum())
        sigma_fit = float(np.sqrt(np.sum(res[used] ** 2) / max(3 * k - 6, 1)))
        cov = np.asarray(sigma_fit**2 * np.linalg.inv(_normal_matrix(R[used])), dtype=np.float64)
        boot = _bootstrap_std(R[used], p[used], bootstrap, seed) if bootstrap else None

        comparison = None
        if blueprint_mm is not None:
            b = as_vector3(blueprint_mm, "blueprint offset")
            tips_b = np.einsum("nij,j->ni", R[used], b) + p[used]
            scatter = tips_b - tips_b.mean(axis=0)
            comparison = BlueprintComparison(
                blueprint_mm=b,
                correction_mm=t - b,
                improvement_mm=float(np.linalg.norm(t - b)),
                blueprint_rms_mm=float(np.sqrt(np.mean(np.sum(scatter**2, axis=1)))),
            )
        return cls(
            tip_offset_mm=t, pivot_mm=c, residuals_mm=res, used=used, covariance_mm2=cov,
            bootstrap_std_mm=boot, sigma_mm=sigma_fit, threshold_mm=float(threshold),
            spread=RotationSpread.from_matrices(R[used]), blueprint=comparison,
            flange_frame=flange_frame, base_frame=base_frame,
        )


@dataclass(frozen=True, eq=False)
class PivotRepeatability:
    """The agreement of K repeated calibrations of the same tool.

    offsets_mm : (K, 3) the tip offsets, in calibration order
    mean_mm, std_mm : (3,) per-axis mean and standard deviation (ddof 1)
    max_deviation_mm : largest distance of an offset from the mean
    changes_mm : (K - 1,) distance between successive calibrations (the paper's "further
        repeated calibration runs yielded only improvements < 0.02 mm")
    """

    offsets_mm: F64
    mean_mm: F64
    std_mm: F64
    max_deviation_mm: float
    changes_mm: F64

    @classmethod
    def from_offsets(cls, offsets_mm: ArrayLike,
                     frames: Sequence[tuple[str, str]] | None = None) -> PivotRepeatability:
        """``frames``: (source, flange frame) per offset; offsets in different flange frames
        are not comparable and are refused (an empty frame name is not checked)."""
        if frames is not None:
            check_same_flange_frame(frames)
        off = np.asarray(offsets_mm, dtype=np.float64)
        if off.ndim != 2 or off.shape[1] != 3 or off.shape[0] < 2:
            raise CalibrationError(
                f"repeatability: need at least 2 calibrations of 3 numbers, got shape {off.shape}"
            )
        mean = off.mean(axis=0)
        return cls(
            offsets_mm=off, mean_mm=mean, std_mm=off.std(axis=0, ddof=1),
            max_deviation_mm=float(np.linalg.norm(off - mean, axis=1).max()),
            changes_mm=np.linalg.norm(np.diff(off, axis=0), axis=1),
        )

    @classmethod
    def from_calibrations(cls, calibrations: Sequence[PivotCalibration]) -> PivotRepeatability:
        frames = [(f"calibration {i + 1}", c.flange_frame) for i, c in enumerate(calibrations)]
        return cls.from_offsets(np.array([c.tip_offset_mm for c in calibrations]).reshape(-1, 3),
                                frames)

    @property
    def max_change_mm(self) -> float:
        return float(self.changes_mm.max())


# -- kernels --------------------------------------------------------------------------------
def _check_geometry(
    R: F64, min_poses: int, min_rotation_deg: float, min_second_axis_deg: float, what: str
) -> None:
    n = R.shape[0]
    if n < min_poses:
        raise CalibrationError(
            f"pivot calibration: {what} has {n} poses, need at least {min_poses}; record more "
            "poses while rotating the tool about the divot"
        )
    spread = RotationSpread.from_matrices(R)
    if spread.span_deg < min_rotation_deg:
        raise CalibrationError(
            f"pivot calibration: too little rotation in {what}: the poses turn at most "
            f"{spread.span_deg:.2f} deg from their mean orientation, need {min_rotation_deg:g} "
            "deg; tilt the tool further about the divot"
        )
    if spread.second_axis_deg < min_second_axis_deg:
        ax = ", ".join(f"{v:.2f}" for v in spread.main_axis)
        raise CalibrationError(
            f"pivot calibration: all rotations in {what} are about one axis (flange-frame "
            f"axis [{ax}]; {spread.second_axis_deg:.2f} deg about any other axis, need "
            f"{min_second_axis_deg:g} deg), so the tip offset along that axis is not "
            "determined; tilt the tool in a second direction"
        )
    eig = np.linalg.eigvalsh(_centred_normal(R))
    if eig[0] <= 1e-9 * max(eig[-1], 1e-300):
        raise CalibrationError(
            f"pivot calibration: the poses of {what} do not determine the tip offset "
            f"(condition number {eig[-1] / max(eig[0], 1e-300):.3g})"
        )


def _centred_normal(R: F64) -> F64:
    D = R - R.mean(axis=0)
    return np.asarray(np.einsum("nki,nkj->ij", D, D), dtype=np.float64)


def _solve(R: F64, p: F64) -> tuple[F64, F64]:
    """Least squares [t; c] with c eliminated. R (n, 3, 3), p (n, 3)."""
    R_mean = R.mean(axis=0)
    p_mean = p.mean(axis=0)
    D = R - R_mean
    rhs = -np.einsum("nki,nk->i", D, p - p_mean)
    t = np.linalg.solve(_centred_normal(R), rhs)
    c = R_mean @ t + p_mean
    return t, c


def _residuals(R: F64, p: F64, t: F64, c: F64) -> F64:
    return np.asarray(np.einsum("nij,j->ni", R, t) + p - c, dtype=np.float64)


def _normal_matrix(R: F64) -> F64:
    """A^T A of the stacked system [R_i, -I] [t; c] = -p_i."""
    n = R.shape[0]
    out = np.empty((6, 6))
    out[:3, :3] = n * np.eye(3)
    out[3:, 3:] = n * np.eye(3)
    out[:3, 3:] = -R.sum(axis=0).T
    out[3:, :3] = -R.sum(axis=0)
    return out


def _lmeds_start(R: F64, p: F64, subsets: int, rng: np.random.Generator) -> tuple[F64, F64]:
    """Least median of squares over random 4-pose subsets (vectorised over subsets)."""
    n = R.shape[0]
    R_all, p_all = R, p
    idx = rng.integers(0, n, size=(max(subsets, 1) * 2, _SUBSET))
    srt = np.sort(idx, axis=1)
    idx = idx[np.all(np.diff(srt, axis=1) > 0, axis=1)][:subsets]
    Rs, ps = R[idx], p[idx]  # (K, 4, 3, 3), (K, 4, 3)
    D = Rs - Rs.mean(axis=1, keepdims=True)
    M = np.einsum("bsli,bslj->bij", D, D)
    rhs = -np.einsum("bsli,bsl->bi", D, ps - ps.mean(axis=1, keepdims=True))
    eig = np.linalg.eigvalsh(M)
    ok = eig[:, 0] > 1e-6 * eig[:, -1]
    best = (np.inf, np.zeros(3), np.zeros(3))
    # score on at most _SCORE_POSES poses: the median is stable long before all of them
    if n > _SCORE_POSES:
        pick = rng.choice(n, _SCORE_POSES, replace=False)
        R, p = R[pick], p[pick]
    if ok.any():
        t_all = np.linalg.solve(M[ok], rhs[ok][..., None])[..., 0]
        c_all = np.einsum("kij,kj->ki", Rs[ok].mean(axis=1), t_all) + ps[ok].mean(axis=1)
        for start in range(0, t_all.shape[0], _SCORE_BLOCK):
            tb = t_all[start:start + _SCORE_BLOCK]
            cb = c_all[start:start + _SCORE_BLOCK]
            res = np.einsum("nij,kj->kni", R, tb) + p[None] - cb[:, None]
            med = np.median(np.sum(res * res, axis=2), axis=1)
            j = int(np.argmin(med))
            if med[j] < best[0]:
                best = (float(med[j]), tb[j], cb[j])
    if not np.isfinite(best[0]):  # no well-conditioned subset: fall back to all poses
        return _solve(R_all, p_all)
    return best[1], best[2]


def _bootstrap_std(R: F64, p: F64, resamples: int, seed: int) -> F64:
    """Standard deviations of [t; c] over bootstrap resamples of the poses."""
    n = R.shape[0]
    rng = np.random.default_rng(seed + 1)
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=resamples).astype(np.float64)
    # Per-pose normal equations of [R_i, -I] [t; c] = -p_i, summed with the counts.
    A = np.concatenate([R, np.broadcast_to(-np.eye(3), R.shape)], axis=2)  # (n, 3, 6)
    AtA = np.einsum("nki,nkj->nij", A, A)
    Atb = np.einsum("nki,nk->ni", A, -p)
    N = np.einsum("bn,nij->bij", counts, AtA)
    rhs = np.einsum("bn,ni->bi", counts, Atb)
    eig = np.linalg.eigvalsh(N)
    ok = eig[:, 0] > 1e-9 * eig[:, -1]
    if ok.sum() < 2:
        raise CalibrationError("pivot calibration: bootstrap resamples are all degenerate")
    sol = np.linalg.solve(N[ok], rhs[ok][..., None])[..., 0]
    return np.asarray(sol.std(axis=0, ddof=1), dtype=np.float64)


def check_same_flange_frame(frames: Sequence[tuple[str, str]]) -> None:
    """Refuse tip offsets of different flange frames: (source, frame) pairs; empty frames
    (unknown) are not checked."""
    known = [(src, fr) for src, fr in frames if fr]
    if known and any(fr != known[0][1] for _, fr in known):
        listed = ", ".join(f"{src}: {fr!r}" for src, fr in known)
        raise InputError(f"repeatability: the tip offsets are in different flange frames "
                         f"({listed}); compare calibrations of the same frame")
