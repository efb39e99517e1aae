"""Pivot calibration against exact synthetic truth."""

from __future__ import annotations

import numpy as np
import pytest
from calib_truth import PIVOT, TIP, pivot_poses, with_positions
from scipy.spatial.transform import Rotation

from lmaps.calibration.pivot import PivotCalibration, PivotRepeatability
from lmaps.calibration.tool import ToolModel, tip_positions
from lmaps.errors import CalibrationError, InputError
from lmaps.types import PoseLog


def _slow_reference(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The textbook stacked system [R_i, -I][t; c] = -p_i, solved by lstsq."""
    A = np.concatenate([R, np.broadcast_to(-np.eye(3), R.shape)], axis=2).reshape(-1, 6)
    return np.linalg.lstsq(A, -p.reshape(-1), rcond=None)[0]


def test_noise_free_recovers_tip_and_pivot_exactly() -> None:
    log, _ = pivot_poses()
    cal = PivotCalibration.from_poses(log)
    np.testing.assert_allclose(cal.tip_offset_mm, TIP, atol=1e-9)
    np.testing.assert_allclose(cal.pivot_mm, PIVOT, atol=1e-9)
    assert cal.rms_mm < 1e-9
    assert cal.poses_used == 120
    assert cal.rejected.size == 0


def test_matches_the_stacked_least_squares_reference() -> None:
    log, R = pivot_poses(noise_mm=0.1, seed=3)
    cal = PivotCalibration.from_poses(log, robust=False)
    ref = _slow_reference(R, log.position)
    np.testing.assert_allclose(np.r_[cal.tip_offset_mm, cal.pivot_mm], ref, atol=1e-9)


def test_noisy_estimate_is_within_its_covariance() -> None:
    """Over repeated noisy trials the errors follow the reported covariance."""
    errors, stds = [], []
    for seed in range(40):
        log, _ = pivot_poses(n=60, noise_mm=0.05, seed=seed)
        cal = PivotCalibration.from_poses(log, robust=False)
        errors.append(np.r_[cal.tip_offset_mm - TIP, cal.pivot_mm - PIVOT])
        stds.append(np.sqrt(np.diag(cal.covariance_mm2)))
        assert cal.sigma_mm == pytest.approx(0.05, rel=0.3)
    z = np.array(errors) / np.array(stds)
    # each z is N(0, 1): the pooled variance of 240 of them is 1 within ~+-0.3
    assert 0.6 < float(np.mean(z**2)) < 1.5
    assert np.abs(z).max() < 5.0


def test_bootstrap_agrees_with_covariance() -> None:
    log, _ = pivot_poses(n=150, noise_mm=0.05, seed=7)
    cal = PivotCalibration.from_poses(log, bootstrap=400, seed=1)
    assert cal.bootstrap_std_mm is not None
    np.testing.assert_allclose(cal.bootstrap_std_mm, np.sqrt(np.diag(cal.covariance_mm2)),
                               rtol=0.3)
    np.testing.assert_array_equal(cal.tip_offset_std_mm, cal.bootstrap_std_mm[:3])


def test_outlier_poses_are_rejected_and_reported() -> None:
    log, _ = pivot_poses(n=100, noise_mm=0.02, seed=11)
    rng = np.random.default_rng(5)
    bad = np.array([3, 17, 18, 40, 41, 42, 77, 90, 91, 99])
    pos = log.position.copy()
    pos[bad] += rng.normal(0.0, 3.0, (bad.size, 3)) + 2.0
    cal = PivotCalibration.from_poses(with_positions(log, pos))
    np.testing.assert_array_equal(cal.rejected, bad)
    assert cal.poses_used == 90
    np.testing.assert_allclose(cal.tip_offset_mm, TIP, atol=0.05)
    # the plain fit is pulled away by the same outliers
    plain = PivotCalibration.from_poses(with_positions(log, pos), robust=False)
    assert np.linalg.norm(plain.tip_offset_mm - TIP) > 5 * np.linalg.norm(cal.tip_offset_mm - TIP)


def test_noise_free_outliers_leave_exact_recovery() -> None:
    log, _ = pivot_poses(n=50)
    pos = log.position.copy()
    pos[[0, 10, 20]] += [[5.0, 0, 0], [0, -4.0, 1.0], [0.5, 0.5, 0.5]]
    cal = PivotCalibration.from_poses(with_positions(log, pos))
    np.testing.assert_array_equal(cal.rejected, [0, 10, 20])
    np.testing.assert_allclose(cal.tip_offset_mm, TIP, atol=1e-9)


def test_rms_is_root_mean_square_of_residual_distances() -> None:
    log, _ = pivot_poses(n=40, noise_mm=0.1, seed=2)
    cal = PivotCalibration.from_poses(log, robust=False)
    d = np.linalg.norm(cal.residuals_mm, axis=1)
    assert cal.rms_mm == pytest.approx(float(np.sqrt(np.mean(d**2))))
    assert cal.residuals_mm.shape == (40, 3)


def test_blueprint_comparison_reports_the_improvement() -> None:
    log, _ = pivot_poses()
    blueprint = TIP + np.array([0.0, 1.2, -1.6])
    cal = PivotCalibration.from_poses(log, blueprint_mm=blueprint)
    assert cal.blueprint is not None
    assert cal.blueprint.improvement_mm == pytest.approx(2.0, abs=1e-9)
    np.testing.assert_allclose(cal.blueprint.correction_mm, [0.0, -1.2, 1.6], atol=1e-9)
    assert cal.blueprint.blueprint_rms_mm > 0.5


def test_too_few_poses_is_refused() -> None:
    log, _ = pivot_poses(n=5)
    with pytest.raises(CalibrationError, match="has 5 poses, need at least 6"):
        PivotCalibration.from_poses(log)


def test_too_little_rotation_is_refused_with_the_threshold() -> None:
    log, _ = pivot_poses(tilt_deg=3.0, spin_deg=3.0)
    with pytest.raises(CalibrationError, match=r"too little rotation.*need 10 deg"):
        PivotCalibration.from_poses(log)


def test_rotation_about_one_axis_is_refused() -> None:
    log, _ = pivot_poses(tilt_deg=0.0, spin_deg=90.0)
    with pytest.raises(CalibrationError, match="about one axis"):
        PivotCalibration.from_poses(log)


def test_identical_poses_are_refused() -> None:
    n = 10
    q = np.tile(Rotation.from_euler("x", 180, degrees=True).as_quat(), (n, 1))
    log = PoseLog(np.arange(n, dtype=np.int64), np.zeros((n, 3)), q)
    with pytest.raises(CalibrationError, match="too little rotation"):
        PivotCalibration.from_poses(log)


def test_empty_log_and_bad_shapes_are_refused() -> None:
    empty = PoseLog(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 4)))
    with pytest.raises(CalibrationError, match="empty"):
        PivotCalibration.from_poses(empty)
    with pytest.raises(InputError, match="expected"):
        PivotCalibration.from_arrays(np.zeros((3, 3)), np.zeros((3, 3)))


def test_too_few_poses_left_after_rejection_is_refused() -> None:
    log, _ = pivot_poses(n=8, seed=4)
    pos = log.position.copy()
    pos[[1, 4, 6]] += [[6.0, 0, 0], [0, 7.0, 0], [0, 0, -8.0]]
    with pytest.raises(CalibrationError, match="only 5 of 8 poses agree"):
        PivotCalibration.from_poses(with_positions(log, pos))


def test_tip_positions_of_calibrated_tool_sit_on_the_pivot() -> None:
    log, _ = pivot_poses()
    tool = PivotCalibration.from_poses(log).tool(name="miller")
    tips = tip_positions(log, tool)
    assert tips.shape == (120, 3)
    np.testing.assert_allclose(tips, np.broadcast_to(PIVOT, tips.shape), atol=1e-9)


def test_tip_positions_refuse_a_tool_of_another_frame() -> None:
    log, _ = pivot_poses(n=8)
    with pytest.raises(InputError, match="calibrated for 'marker'"):
        tip_positions(log, ToolModel(TIP, flange_frame="marker"))


def test_repeatability_over_repeated_sessions() -> None:
    cals = [PivotCalibration.from_poses(pivot_poses(noise_mm=0.01, seed=s)[0]) for s in range(4)]
    rep = PivotRepeatability.from_calibrations(cals)
    assert rep.changes_mm.shape == (3,)
    assert rep.max_change_mm < 0.02  # the paper's figure for repeated calibrations
    np.testing.assert_allclose(rep.mean_mm, TIP, atol=0.01)
    with pytest.raises(CalibrationError, match="at least 2"):
        PivotRepeatability.from_offsets([TIP])
