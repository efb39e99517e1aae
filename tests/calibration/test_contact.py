"""Contact detection: hysteresis, f_max cut, label segments, against a slow reference."""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.calibration.contact import check_free_motion, detect_approaches, label_segments, noise_floor
from lmaps.errors import CalibrationError, InputError


def _force(mag: np.ndarray) -> np.ndarray:
    """Forces along a fixed oblique direction with the given magnitudes."""
    d = np.array([1.0, 2.0, 2.0]) / 3.0
    return mag[:, None] * d


def _slow_episodes(mag: np.ndarray, f_on: float, f_off: float, f_max: float,
                   seg: np.ndarray) -> list[tuple[int, int, int]]:
    """Obvious state machine: (start, stop, end) per episode; seg < 0 means not allowed."""
    out: list[tuple[int, int, int]] = []
    state, start, stop = False, -1, -1
    for i, m in enumerate(mag):
        new_seg = i > 0 and seg[i] != seg[i - 1]
        if state and (seg[i] < 0 or m < f_off or new_seg):
            out.append((start, stop if stop >= 0 else i, i))
            state = False
        if not state and seg[i] >= 0 and m > f_on:
            state, start, stop = True, i, -1
        if state and stop < 0 and m > f_max:
            stop = i
    if state:
        out.append((start, stop if stop >= 0 else mag.size, mag.size))
    return out


def test_hysteresis_keeps_one_contact_through_a_dip() -> None:
    mag = np.array([0, 0, 2, 3, 0.8, 3, 5, 0.2, 0, 2, 40, 50, 3, 0], dtype=float)
    ap = detect_approaches(np.arange(mag.size, dtype=np.int64), _force(mag),
                           contact_threshold_n=1.0, release_threshold_n=0.5, f_max_n=30.0)
    np.testing.assert_array_equal(ap.start, [2, 9])
    np.testing.assert_array_equal(ap.end, [7, 13])
    np.testing.assert_array_equal(ap.stop, [7, 10])
    np.testing.assert_array_equal(ap.reached_f_max, [False, True])
    assert ap.contact_threshold_n == 1.0 and ap.release_threshold_n == 0.5


@pytest.mark.parametrize("seed", range(6))
def test_vectorised_detection_matches_the_slow_state_machine(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 400
    mag = np.abs(np.cumsum(rng.normal(0, 1.5, n)))
    seg = np.full(n, -1)
    segments = []
    if seed % 2:
        edges = np.sort(rng.choice(n, 8, replace=False))
        for k, (a, b) in enumerate(edges.reshape(-1, 2)):
            seg[a:b] = k
            segments.append((a, b))
    else:
        seg[:] = 0
    t = np.arange(n, dtype=np.int64)
    ap = detect_approaches(t, _force(mag), contact_threshold_n=3.0, release_threshold_n=1.0,
                           f_max_n=12.0,
                           segments_ns=np.array(segments, dtype=np.int64) if segments else None)
    got = list(zip(ap.start.tolist(), ap.stop.tolist(), ap.end.tolist(), strict=True))
    assert got == _slow_episodes(mag, 3.0, 1.0, 12.0, seg)


def test_noise_floor_ignores_offsets_and_ramps() -> None:
    rng = np.random.default_rng(0)
    n = 5000
    ramp = np.r_[np.zeros(1000), np.linspace(0, 40, 3000), np.full(1000, 3.0)]
    f = np.stack([ramp, 0.5 * ramp, np.full(n, 2.0)], axis=1) + rng.normal(0, 0.1, (n, 3))
    assert noise_floor(f) == pytest.approx(0.1, rel=0.1)


def test_thresholds_are_validated() -> None:
    t = np.arange(10, dtype=np.int64)
    f = np.zeros((10, 3))
    with pytest.raises(InputError, match="release threshold"):
        detect_approaches(t, f, contact_threshold_n=1.0, release_threshold_n=2.0)
    with pytest.raises(InputError, match="not below f_max"):
        detect_approaches(t, f, contact_threshold_n=40.0)
    assert detect_approaches(t, f).count == 0
    assert detect_approaches(t[:0], f[:0]).count == 0


def test_label_segments_from_a_label_log() -> None:
    t = np.array([0, 10, 20, 30, 40, 50], dtype=np.int64)
    codes = np.array([0, 1, 1, 0, 1, 0], dtype=np.int16)
    segs = label_segments(t, codes, ("idle", "approach"), "approach", end_ns=100)
    np.testing.assert_array_equal(segs, [[10, 30], [40, 50]])
    last = label_segments(t[:5], codes[:5], ("idle", "approach"), "approach", end_ns=100)
    np.testing.assert_array_equal(last, [[10, 30], [40, 100]])
    with pytest.raises(InputError, match="not in the label table"):
        label_segments(t, codes, ("idle",), "approach", end_ns=100)


def _episodes(mag: np.ndarray) -> tuple[np.ndarray, object]:
    f = _force(mag)
    ap = detect_approaches(np.arange(mag.size, dtype=np.int64), f, contact_threshold_n=1.0,
                           release_threshold_n=0.5)
    return f, ap


def test_free_motion_check_accepts_separate_contacts() -> None:
    mag = np.r_[np.zeros(20), np.full(10, 5.0), np.zeros(20), np.full(10, 5.0), np.zeros(20)]
    f, ap = _episodes(mag)
    assert ap.count == 2
    check_free_motion(ap, f)


def test_free_motion_check_refuses_a_contact_at_the_first_sample() -> None:
    mag = np.r_[np.full(5, 2.0), np.zeros(40), np.full(10, 5.0), np.zeros(40)]
    f, ap = _episodes(mag)
    with pytest.raises(CalibrationError, match=r"starts at the first sample \(samples 0..5 of 95\)"):
        check_free_motion(ap, f)


def test_free_motion_check_refuses_an_episode_spanning_most_of_the_session() -> None:
    mag = np.r_[np.zeros(30), np.full(70, 5.0)]
    f, ap = _episodes(mag)
    with pytest.raises(CalibrationError, match="spans 70 % of the session and is never released"):
        check_free_motion(ap, f)
    check_free_motion(ap, f, max_episode_fraction=0.8)
    # one long approach that is released is a session of one approach, not an offset
    f, ap = _episodes(np.r_[mag, np.zeros(5)])
    check_free_motion(ap, f)


def test_free_motion_check_refuses_a_level_above_the_release_threshold() -> None:
    mag = np.r_[np.full(60, 0.7), np.full(10, 5.0), np.full(20, 0.7), np.full(10, 5.0),
                np.full(10, 0.7)]
    mag[0] = 0.0
    f, ap = _episodes(mag)
    with pytest.raises(CalibrationError, match=r"does not fall below the release threshold.*\|F\| 0.7 N"):
        check_free_motion(ap, f)
