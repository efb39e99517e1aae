"""Compliance estimation and deflection correction against exact synthetic truth."""

from __future__ import annotations

import numpy as np
import pytest
from calib_truth import C_TRUE, TOOL_OFFSET, approach_logs
from scipy.spatial.transform import Rotation

from lmaps.calibration.compliance import (
    Compliance,
    ComplianceEstimate,
    correct_pose_log,
    correct_tip_positions,
    true_tip_positions,
)
from lmaps.calibration.tool import ToolModel, tip_positions
from lmaps.errors import CalibrationError, InputError
from lmaps.types import ForceLog, PoseLog

TOOL = ToolModel(TOOL_OFFSET)


def test_noise_free_per_axis_compliance_is_exact() -> None:
    force, poses, _ = approach_logs()
    est = ComplianceEstimate.from_logs(force, poses, tool=TOOL)
    np.testing.assert_allclose(est.compliance.matrix_mm_per_n, C_TRUE, atol=1e-9)
    np.testing.assert_allclose(est.r2, 1.0, atol=1e-9)
    assert est.error_after_mm.max() < 1e-9
    assert est.error_after_cv_mm is not None and est.error_after_cv_mm.max() < 1e-9
    # the deflection reached the paper's scale before correction
    assert 1.0 < est.error_before_mm.max() < 2.5
    assert est.approaches.count == 10 and est.used_approaches.all()
    assert est.approaches.reached_f_max.all()
    np.testing.assert_allclose(est.nonlinearity, 0.0, atol=1e-9)


def test_samples_stop_at_f_max() -> None:
    force, poses, _ = approach_logs()
    est = ComplianceEstimate.from_logs(force, poses, tool=TOOL, f_max_n=20.0)
    assert np.linalg.norm(est.force_n, axis=1).max() <= 20.0
    np.testing.assert_allclose(est.compliance.matrix_mm_per_n, C_TRUE, atol=1e-9)


def test_full_matrix_is_recovered_and_independence_reported() -> None:
    C = C_TRUE + np.array([[0, 0.004, 0], [0.002, 0, -0.003], [0, 0.001, 0]])
    force, poses, _ = approach_logs(C, approaches=12)
    full = ComplianceEstimate.from_logs(force, poses, tool=TOOL, model="full")
    np.testing.assert_allclose(full.compliance.matrix_mm_per_n, C, atol=1e-9)
    ratio = full.offdiag_ratio
    assert ratio is not None
    assert ratio[0, 1] == pytest.approx(0.004 / np.sqrt(0.06 * 0.05))
    # the per-axis model on the same data leaves an error that the full one removes
    diag = ComplianceEstimate.from_logs(force, poses, tool=TOOL)
    assert diag.error_after_mm.max() > 1e3 * full.error_after_mm.max()
    assert diag.offdiag_ratio is not None and diag.offdiag_ratio.max() > 0.05


def test_orientation_changing_during_the_approach_is_exact() -> None:
    force, poses, _ = approach_logs(spin_deg_s=10.0)
    est = ComplianceEstimate.from_logs(force, poses, tool=TOOL)
    np.testing.assert_allclose(est.compliance.matrix_mm_per_n, C_TRUE, atol=1e-9)


def test_pose_log_at_another_rate_is_interpolated() -> None:
    force, poses, _ = approach_logs()
    keep = np.r_[0 : poses.t_ns.size : 3]  # poses at a third of the force rate
    sub = PoseLog(poses.t_ns[keep], poses.position[keep], poses.orientation[keep])
    est = ComplianceEstimate.from_logs(force, sub, tool=TOOL)
    # linear motion at constant orientation is interpolated exactly (up to the kinks at
    # the ends of each approach, which lie outside the used samples)
    np.testing.assert_allclose(est.compliance.matrix_mm_per_n, C_TRUE, atol=1e-6)


def test_constant_force_offset_cancels() -> None:
    # below the release threshold (0.25 N here): every approach is found, the fit is exact
    force, poses, _ = approach_logs(force_bias_n=np.array([0.05, -0.08, 0.1]))
    est = ComplianceEstimate.from_logs(force, poses, tool=TOOL)
    assert est.approaches.count == 10
    np.testing.assert_allclose(est.compliance.matrix_mm_per_n, C_TRUE, atol=1e-9)
    # a larger offset with thresholds well above it
    force, poses, _ = approach_logs(force_bias_n=np.array([0.3, -0.45, 0.6]))
    est = ComplianceEstimate.from_logs(force, poses, tool=TOOL, contact_threshold_n=3.0)
    assert est.approaches.count == 10
    np.testing.assert_allclose(est.compliance.matrix_mm_per_n, C_TRUE, atol=1e-9)


def test_constant_force_offset_biases_the_fit_when_the_tool_rotates() -> None:
    # docs/calibration.md: the offset cancels only at constant orientation per approach
    bias = np.array([0.05, -0.08, 0.1])
    force, poses, _ = approach_logs(spin_deg_s=10.0, force_bias_n=bias)
    est = ComplianceEstimate.from_logs(force, poses, tool=TOOL)
    err = np.abs(np.diag(est.compliance.matrix_mm_per_n) - np.diag(C_TRUE))
    assert 1e-7 < err.max() < 1e-4
    assert est.error_after_mm.max() > 1e-4
    force, poses, _ = approach_logs(spin_deg_s=10.0)
    exact = ComplianceEstimate.from_logs(force, poses, tool=TOOL)
    np.testing.assert_allclose(exact.compliance.matrix_mm_per_n, C_TRUE, atol=1e-9)


@pytest.mark.parametrize(("bias", "noise", "why"), [
    # above the contact threshold: "in contact" from the first sample, one episode
    ([0.5, 0.5, 0.5], 0.0, "starts at the first sample"),
    ([0.5, 0.5, 0.5], 0.05, "starts at the first sample"),
    # between release and contact threshold: contacts never end, approaches merge
    ([0.1, -0.15, 0.2], 0.0, "not zeroed in free motion"),
    ([0.0, 0.0, 0.35], 0.0, "not zeroed in free motion"),
])
def test_untared_force_offset_is_refused(bias: list[float], noise: float, why: str) -> None:
    force, poses, _ = approach_logs(force_bias_n=np.array(bias), force_noise_n=noise)
    with pytest.raises(CalibrationError, match=why) as err:
        ComplianceEstimate.from_logs(force, poses, tool=TOOL)
    assert "tare" in str(err.value)


def test_noisy_estimate_is_within_its_standard_errors() -> None:
    z = []
    for seed in range(8):
        force, poses, _ = approach_logs(position_noise_mm=0.005, force_noise_n=0.05, seed=seed)
        est = ComplianceEstimate.from_logs(force, poses, tool=TOOL)
        z.append((np.diag(est.compliance.matrix_mm_per_n) - np.diag(C_TRUE))
                 / np.diag(est.std_mm_per_n))
        assert est.error_after_mm.max() < 0.05
        assert np.all(est.r2 > 0.99)
    zz = np.array(z)
    assert np.abs(zz).max() < 4.5
    assert 0.3 < float(np.mean(zz**2)) < 2.5


def test_nonlinear_spring_shows_in_residuals_and_curvature() -> None:
    force, poses, _ = approach_logs()
    # stiffening deflection: the measured force grows faster than linearly
    mag = np.linalg.norm(force.force, axis=1, keepdims=True)
    bent = ForceLog(force.t_ns, force.force * (1.0 + 0.01 * mag), force.torque)
    est = ComplianceEstimate.from_logs(bent, poses, tool=TOOL)
    assert est.error_after_mm.max() > 0.02
    assert np.all(est.nonlinearity > 0.03)
    assert np.all(est.r2 < 1.0)


def test_label_segments_restrict_the_approaches() -> None:
    force, poses, segs = approach_logs(approaches=6)
    seg = np.array(segs[:4], dtype=np.int64)
    est = ComplianceEstimate.from_logs(force, poses, tool=TOOL, segments_ns=seg)
    assert est.approaches.count == 4
    np.testing.assert_allclose(est.compliance.matrix_mm_per_n, C_TRUE, atol=1e-9)


def test_no_contact_is_refused() -> None:
    force, poses, _ = approach_logs(approaches=3)
    quiet = ForceLog(force.t_ns, force.force * 0.001, force.torque)
    with pytest.raises(CalibrationError, match=r"no contact found.*below the contact threshold"):
        ComplianceEstimate.from_logs(quiet, poses, tool=TOOL)


def test_too_fast_approaches_are_refused() -> None:
    force, poses, _ = approach_logs(approaches=4, rate_hz=10.0, speed_mm_s=20.0)
    with pytest.raises(CalibrationError, match="none has 5 samples"):
        ComplianceEstimate.from_logs(force, poses, tool=TOOL, contact_threshold_n=1.0)
    with pytest.raises(InputError, match="derived from the noise floor"):
        ComplianceEstimate.from_logs(force, poses, tool=TOOL)


def test_unloaded_axis_is_refused() -> None:
    force, poses, _ = approach_logs(approaches=6)
    f = force.force.copy()
    f[:, 2] = 0.0
    with pytest.raises(CalibrationError, match="tool axis z never loaded"):
        ComplianceEstimate.from_logs(ForceLog(force.t_ns, f, force.torque), poses, tool=TOOL)


def test_full_model_needs_several_directions() -> None:
    force, poses, _ = approach_logs(approaches=1)
    f = force.force.copy()
    f[:, 1] = f[:, 0]
    f[:, 2] = f[:, 0]
    with pytest.raises(CalibrationError, match="too few directions"):
        ComplianceEstimate.from_logs(ForceLog(force.t_ns, f, force.torque), poses, tool=TOOL,
                                     model="full")


def test_disjoint_logs_are_refused() -> None:
    force, poses, _ = approach_logs(approaches=2)
    late = PoseLog(poses.t_ns + 10**12, poses.position, poses.orientation)
    with pytest.raises(CalibrationError, match="do not overlap"):
        ComplianceEstimate.from_logs(force, late)


def test_correction_inverts_the_deflection_model() -> None:
    rng = np.random.default_rng(0)
    n = 50
    q = Rotation.random(n, random_state=1).as_quat()
    commanded = rng.normal(0, 50, (n, 3))
    F = rng.normal(0, 10, (n, 3))
    comp = Compliance.per_axis([0.06, 0.05, 0.02])
    true = correct_tip_positions(commanded, q, F, comp)
    expected = commanded + Rotation.from_quat(q).apply(F @ np.diag([0.06, 0.05, 0.02]))
    np.testing.assert_allclose(true, expected, atol=1e-12)
    # contact_force_n is its inverse for a locked tip
    np.testing.assert_allclose(comp.contact_force_n(q, commanded, true), F, atol=1e-9)
    with pytest.raises(InputError, match="do not match"):
        correct_tip_positions(commanded, q, F[:3], comp)


def test_corrected_pose_log_puts_the_tip_on_the_contact_point() -> None:
    force, poses, _ = approach_logs(approaches=3)
    est = ComplianceEstimate.from_logs(force, poses, tool=TOOL)
    corrected = correct_pose_log(poses, force, est.compliance)
    tips = tip_positions(corrected, TOOL)
    start, stop = est.approaches.start[0], est.approaches.stop[0]
    np.testing.assert_allclose(tips[start:stop], np.broadcast_to(est.contact_mm[0],
                                                                 (stop - start, 3)), atol=1e-9)
    np.testing.assert_allclose(true_tip_positions(poses, TOOL, force, est.compliance), tips,
                               atol=1e-9)
    np.testing.assert_array_equal(true_tip_positions(poses, TOOL), tip_positions(poses, TOOL))


def test_compliance_model_validation() -> None:
    with pytest.raises(InputError, match="off-diagonal"):
        Compliance(np.ones((3, 3)), "diagonal")
    with pytest.raises(InputError, match=r"\(3, 3\)"):
        Compliance(np.ones((2, 2)), "full")
