"""Tracker files written by lmaps read back; the synthetic patient's motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from lmaps.formats.tracker import ToolTrack, chain
from lmaps.formats.tracker_ndi import read_ndi_csv
from lmaps.formats.tracker_plus import read_plus
from lmaps.formats.tracker_write import write_ndi_csv, write_plus
from lmaps.synthesis.tracking import TrackedSetup, occlusions, patient_motion

RATE = 60.0


def _tools(n: int) -> tuple[ToolTrack, ToolTrack, np.ndarray, np.ndarray]:
    """A stylus moving in the block, the block moving in the tracker (the reference on it)."""
    t = np.round(np.arange(n) * 1e9 / RATE).astype(np.int64)
    rng = np.random.default_rng(3)
    p_block = np.column_stack([np.linspace(0, 30, n), 10 * np.sin(np.linspace(0, 6, n)), np.full(n, 5.0)])
    q_block = Rotation.from_rotvec(np.column_stack([np.zeros(n), np.linspace(0, 0.5, n), np.zeros(n)])).as_quat()
    motion = patient_motion(t / 1e9, TrackedSetup(drift_mm_per_min=30.0, jump_mm=4.0), seed=1)
    p_trk, q_trk = motion.apply(p_block, q_block)
    seen_s = occlusions(n, RATE, TrackedSetup(missing_share=0.05), rng)
    seen_r = occlusions(n, RATE, TrackedSetup(missing_share=0.05), rng)

    def track(name: str, p: np.ndarray, q: np.ndarray, seen: np.ndarray) -> ToolTrack:
        return ToolTrack(name, "Tracker", t, np.where(seen[:, None], p, np.nan), np.where(seen[:, None], q, np.nan),
                         seen)

    stylus = track("Stylus", p_trk, q_trk, seen_s)
    ref = track("Reference", motion.position, motion.rotation, seen_r)
    return stylus, ref, p_block, q_block


def _check_chain(stylus: ToolTrack, ref: ToolTrack, p_block: np.ndarray, q_block: np.ndarray, tol: float) -> None:
    res = chain(ref, stylus, "x").poses
    i = np.searchsorted(stylus.t_ns, res.t_ns)
    assert np.abs(stylus.t_ns[i] - res.t_ns).max() <= 1_000  # at the stylus's own frames (PLUS: us stamps)
    np.testing.assert_allclose(res.position, p_block[i], atol=tol)
    angle = (Rotation.from_quat(res.orientation).inv() * Rotation.from_quat(q_block[i])).magnitude()
    assert angle.max() < 1e-5
    assert res.t_ns.size == int((stylus.valid & ref.valid).sum())


def test_ndi_written_reads_back_and_the_chain_undoes_the_patient_motion(tmp_path: Path) -> None:
    stylus, ref, p_block, q_block = _tools(600)
    names = ("Port 1: NDI 8700339 s/n:1", "Port 2: NDI 8700449 s/n:2")
    tools = [ToolTrack(n, x.frame_id, x.t_ns, x.position, x.orientation, x.valid) for n, x in zip(names, (stylus, ref),
                                                                                                   strict=True)]
    f = read_ndi_csv(write_ndi_csv(tmp_path / "t.csv", tools, RATE), rate_hz=RATE)
    s, r = f.tool("1"), f.tool("2")
    np.testing.assert_array_equal(s.valid, stylus.valid)
    np.testing.assert_array_equal(s.t_ns, stylus.t_ns)
    assert s.dropped == (("Missing", int((~stylus.valid).sum())),)
    _check_chain(s, r, p_block, q_block, tol=2e-3)  # 4 decimals of mm, 6 of a quaternion over ~50 mm


def test_plus_written_reads_back_with_epoch_stamps(tmp_path: Path) -> None:
    stylus, ref, p_block, q_block = _tools(300)
    f = read_plus(write_plus(tmp_path / "t.igs.mha", [stylus, ref], t0_s=1_700_000_000.0))
    s, r = f.tool("Stylus"), f.tool("ReferenceToTracker")
    assert s.frame_id == "Tracker" and s.dropped == (("INVALID", int((~stylus.valid).sum())),)
    assert abs(int(s.t_ns[0]) - 1_700_000_000_000_000_000) <= 1_000
    _check_chain(s, r, p_block, q_block, tol=1e-5)


def test_patient_motion_starts_at_the_block_and_jumps_as_set() -> None:
    t = np.arange(0, 600, 0.05)
    setup = TrackedSetup(drift_mm_per_min=0.0, drift_deg_per_min=0.0, jumps=3, jump_mm=2.0, jump_s=0.3)
    m = patient_motion(t, setup, seed=4)
    np.testing.assert_allclose(m.position[0], 0.0)
    assert len(m.jump_t_s) == 3 and all(60 <= x <= 540 for x in m.jump_t_s)
    steps = np.linalg.norm(np.diff(m.position, axis=0), axis=1)
    assert steps.max() <= 2.0 * 0.05 / 0.3 + 1e-9  # the ramp's speed, never a teleport
    assert 0 < np.linalg.norm(m.position[-1]) <= 6.0 + 1e-9
    drift = patient_motion(t, TrackedSetup(jumps=0, drift_mm_per_min=1.0), seed=4)
    speed = np.linalg.norm(np.diff(drift.position, axis=0), axis=1).sum() / 10.0  # mm per minute
    assert 0.8 < speed < 1.2
    assert patient_motion(t, setup, seed=4).jump_t_s == m.jump_t_s  # seeded
