"""Statistical checks of the synthetic signals against the models in docs/synthetic-data.md."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lmaps.synthesis.config import MillingConfig, ToolParams, with_overrides
from lmaps.synthesis.milling import deflection_tool, milling_session
from lmaps.synthesis.records import VOCABULARY, SynthSession
from tests.synthesis.conftest import SMALL_MILLING


def windowed_rate(t_ns: np.ndarray, window_s: float) -> np.ndarray:
    edges = np.arange(t_ns[0], t_ns[-1], int(window_s * 1e9))
    counts = np.histogram(t_ns, bins=edges)[0]
    return counts / window_s


def test_force_rate_stays_in_25_200_hz_and_varies(milling: SynthSession) -> None:
    assert milling.force is not None
    t = milling.force.t_ns
    assert np.all(np.diff(t) > 0)
    rate = windowed_rate(t, 0.25)
    assert rate.min() >= 25 * 0.8 and rate.max() <= 200 * 1.1
    assert rate.max() / rate.min() > 2.5  # varying, not a fixed rate
    dt = np.diff(t) / 1e9
    assert np.std(np.diff(dt)) > 0  # jittered stamps


def test_pose_stream_is_250_hz(milling: SynthSession) -> None:
    dt = np.diff(milling.pose.t_ns) / 1e9
    assert np.median(dt) == pytest.approx(1 / 250, rel=1e-3)


def _spectrum_peak(x: np.ndarray, fs: int) -> float:
    w = np.blackman(x.size)
    spec = np.abs(np.fft.rfft(x * w))
    f = np.fft.rfftfreq(x.size, 1 / fs)
    spec[f < 100] = 0
    return float(f[np.argmax(spec)])


@pytest.mark.parametrize("state", ["milling", "bone"])
def test_audio_spectrum_peaks_at_the_spindle_fundamental(milling: SynthSession, state: str) -> None:
    audio = milling.audio
    assert audio is not None
    iv = milling.truth.intervals["audio_state"]
    code = VOCABULARY["audio_state"].index(state)
    spans = [(a, b) for a, b, c in zip(iv.t_start_ns, iv.t_end_ns, iv.codes, strict=True)
             if c == code and b - a > 300_000_000]
    assert spans, f"no {state} interval long enough"
    a, _ = max(spans, key=lambda s: s[1] - s[0])
    i0 = (a - audio.t0_ns) * audio.sample_rate // 10**9 + 2000
    x = audio.samples[i0:i0 + 8192].astype(np.float64)
    f0 = 30000 / 60
    # under load the spindle slows by up to a few per cent
    assert _spectrum_peak(x, audio.sample_rate) == pytest.approx(f0, rel=0.06)


def test_audio_fundamental_follows_the_configured_speed() -> None:
    cfg = with_overrides(MillingConfig(), {**SMALL_MILLING, "spindle": {"rpm": 21000.0, "spinup_s": 0.05},
                                           "path": {**SMALL_MILLING["path"], "max_steps": 4}})
    s = milling_session(cfg, seed=1)
    assert s.audio is not None
    on = s.truth.intervals["miller"]
    a = int(on.t_start_ns[on.codes == 1][0])
    i0 = (a - s.audio.t0_ns) * 44100 // 10**9 + 44100 * 2 // 5  # after spin-up
    x = s.audio.samples[i0:i0 + 8192].astype(np.float64)
    assert _spectrum_peak(x, 44100) == pytest.approx(350.0, rel=0.01)


def test_deflection_at_30_n_equals_the_configured_compliance() -> None:
    tool = ToolParams(compliance_mm_per_n=(0.065, 0.06, 0.02), nonlinearity_at_30n=0.0)
    d = deflection_tool(30.0 * np.eye(3), tool)
    assert np.allclose(np.diag(d), [1.95, 1.8, 0.6])
    nl = deflection_tool(30.0 * np.eye(3), ToolParams(nonlinearity_at_30n=0.03))
    assert np.allclose(np.diag(nl), 30 * np.array([0.065, 0.06, 0.02]) * 1.03)


def test_poses_place_the_tip_on_the_simulated_path_after_deflection(milling: SynthSession) -> None:
    tr = milling.truth.arrays["trajectory"]
    R = Rotation.from_quat(milling.pose.orientation)
    tip_cmd = milling.pose.position + R.apply(milling.truth.tip_offset_mm)
    # encoder noise only (0.01 mm, 0.005 deg at 180 mm: ~0.016 mm)
    err = np.linalg.norm(tip_cmd - tr["commanded_tip_mm"], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.05
    # independent of the generator's own deflection arrays: the deflection of the configured
    # model (1 + b|F|) C F under the *recorded* force, against the true tip minus the
    # commanded tip recomputed from the *recorded* flange pose and the true tip offset
    f = milling.force
    assert f is not None
    F = np.stack([np.interp(milling.pose.t_ns, f.t_ns, f.force[:, k]) for k in range(3)], axis=1)
    C, b = milling.truth.compliance_mm_per_n, milling.truth.nonlinearity_per_n
    model = R.apply((F @ C.T) * (1.0 + b * np.linalg.norm(F, axis=1))[:, None])
    observed = tr["true_tip_mm"] - tip_cmd
    miss = np.linalg.norm(observed - model, axis=1)
    res = milling.truth.intervals["resonance"].codes_at(milling.pose.t_ns) == 1
    contact = milling.truth.intervals["contact"].codes_at(milling.pose.t_ns) > 0
    # sensor noise, vibration and drift (~0.3 N: ~0.02 mm) and encoder noise remain
    assert np.median(miss[~res]) < 0.045 and np.percentile(miss[~res], 95) < 0.09
    # ... against deflections of about 0.5 mm in contact (a wrong sign or a missing
    # deflection would leave ~1 mm or ~0.5 mm)
    assert np.median(np.linalg.norm(observed[contact & ~res], axis=1)) > 0.3
    assert np.median(np.linalg.norm(observed + model, axis=1)[contact & ~res]) > 0.6
    # docs/synthetic-data.md: the resonance push is measured but deflects nothing
    if res.sum() > 20:
        assert np.median(miss[res]) > 0.08
    # at the path steps the true tip is the simulation's position
    path = milling.truth.arrays["path"]
    k = np.searchsorted(tr["t_ns"], path["t_ns"])
    k = np.clip(k, 0, tr["t_ns"].size - 1)
    close = np.abs(tr["t_ns"][k] - path["t_ns"]) < 2_000_000
    gap = np.linalg.norm(tr["true_tip_mm"][k[close]] - path["tip_mm"][close], axis=1)
    assert np.median(gap) < 0.05
    assert np.max(np.linalg.norm(tr["deflection_mm"], axis=1)) > 0.3  # the load deflects


def test_blueprint_differs_from_the_true_offset_by_a_few_mm(milling: SynthSession) -> None:
    d = np.linalg.norm(milling.truth.tip_offset_mm - milling.truth.blueprint_offset_mm)
    assert 1.0 < d < 3.0


def test_classes_overlap_in_force_as_documented(milling: SynthSession) -> None:
    f = milling.force
    assert f is not None
    st = milling.truth.intervals["force_state"].codes_at(f.t_ns)
    mag = np.linalg.norm(f.force, axis=1)
    bone, dura, air = mag[st == 2], mag[st == 3], mag[st == 1]
    assert bone.size > 20 and dura.size > 10 and air.size > 10
    assert np.percentile(bone, 10) < np.percentile(dura, 90)  # low-feed bone looks like dura
    assert np.median(bone) > np.median(dura) > np.median(air)
    assert np.percentile(bone, 99) < 60  # a few N to tens of N
    res = milling.truth.intervals["resonance"].codes_at(f.t_ns) == 1
    air_res = mag[res & (st == 1)]
    if air_res.size > 5:  # resonance in air looks like contact to the force sensor
        assert np.median(air_res) > 2 * np.median(air)


def test_intervals_are_contiguous_and_cover_the_session(milling: SynthSession) -> None:
    start, end = milling.truth.attrs["start_ns"], milling.truth.attrs["end_ns"]
    for name, iv in milling.truth.intervals.items():
        assert iv.names == VOCABULARY[name]
        assert iv.t_start_ns[0] == start and iv.t_end_ns[-1] == end
        assert np.array_equal(iv.t_start_ns[1:], iv.t_end_ns[:-1])
        assert np.all(iv.codes[1:] != iv.codes[:-1])
    fs = milling.truth.intervals["force_state"].total_ns()
    assert all(fs[n] > 0 for n in ("off", "air", "bone", "dura"))
    au = milling.truth.intervals["audio_state"].total_ns()
    assert all(au[n] > 0 for n in VOCABULARY["audio_state"])


def test_label_events_carry_the_force_state(milling: SynthSession) -> None:
    lab = milling.labels
    assert lab is not None and lab.names == VOCABULARY["force_state"]
    iv = milling.truth.intervals["force_state"]
    assert np.array_equal(lab.t_ns, iv.t_start_ns) and np.array_equal(lab.codes, iv.codes)


def test_pivot_poses_rotate_about_the_true_tip(pivot: SynthSession) -> None:
    R = Rotation.from_quat(pivot.pose.orientation)
    tips = pivot.pose.position + R.apply(pivot.truth.tip_offset_mm)
    centre = np.asarray(pivot.truth.attrs["pivot_mm"])
    dist = np.linalg.norm(tips - centre, axis=1)
    assert np.max(dist) < 0.15  # slip 0.02 mm, press deflection 0.04 mm, encoder noise
    spread = np.degrees(np.linalg.norm((R[0].inv() * R).as_rotvec(), axis=1))
    assert spread.max() > 15
    blue = pivot.pose.position + R.apply(pivot.truth.blueprint_offset_mm)
    scatter = np.sqrt(np.mean(np.sum((blue - blue.mean(axis=0)) ** 2, axis=1)))
    assert scatter > 0.3  # the blueprint tip does not stay in the divot


def test_compliance_forces_hold_the_tip_at_the_contact(compliance: SynthSession) -> None:
    tr = compliance.truth.arrays["trajectory"]
    app = compliance.truth.arrays["approaches"]
    contact = compliance.truth.intervals["contact"].codes_at(tr["t_ns"]) == 1
    assert contact.any()
    k = np.searchsorted(app["t_start_ns"], tr["t_ns"][contact], side="right") - 1
    assert np.allclose(tr["true_tip_mm"][contact], app["contact_mm"][k], atol=0.05)
    f = compliance.force
    assert f is not None
    peak = np.linalg.norm(f.force, axis=1).max()
    assert 30 < peak < 40


@pytest.mark.parametrize("offset_n", [0.0, 0.5])
def test_untared_offset_on_the_compliance_session_is_refused(compliance: SynthSession,
                                                              offset_n: float) -> None:
    # review finding: 0.5 N per axis merged the 6 approaches into 1 and gave C_x 0.11 mm/N
    from lmaps.calibration.compliance import ComplianceEstimate
    from lmaps.calibration.tool import ToolModel
    from lmaps.errors import CalibrationError
    from lmaps.types import ForceLog

    f = compliance.force
    assert f is not None
    force = ForceLog(f.t_ns, f.force + offset_n, f.torque, f.frame_id)
    tool = ToolModel(compliance.truth.tip_offset_mm)
    if offset_n == 0.0:
        est = ComplianceEstimate.from_logs(force, compliance.pose, tool=tool)
        assert est.approaches.count == compliance.truth.arrays["approaches"]["t_start_ns"].size
        return
    with pytest.raises(CalibrationError, match=r"starts at the first sample.*not zeroed in free motion"):
        ComplianceEstimate.from_logs(force, compliance.pose, tool=tool)
