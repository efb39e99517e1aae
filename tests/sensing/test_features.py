"""Feature values against analytic results and a slow windowed reference."""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.sensing.features import (
    AudioFeatureConfig,
    ForceFeatureConfig,
    audio_features,
    force_features,
    window_mean_std,
)
from lmaps.types import AudioLog, ForceLog


def _irregular_times(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rate = rng.uniform(25, 200, n)  # 25..200 Hz
    return np.cumsum(1e9 / rate).astype(np.int64)


def test_window_matches_a_slow_reference_on_irregular_times() -> None:
    t = _irregular_times(400, 0)
    x = np.random.default_rng(1).normal(5.0, 2.0, (400, 2))
    w = 100_000_000
    mean, std = window_mean_std(t, x, w)
    for i in range(400):
        inside = (t > t[i] - w) & (t <= t[i])
        np.testing.assert_allclose(mean[i], x[inside].mean(axis=0), rtol=1e-10)
        expect = x[inside].std(axis=0, ddof=1) if inside.sum() > 1 else np.zeros(2)
        np.testing.assert_allclose(std[i], expect, atol=1e-9)


def test_constant_force_has_its_magnitude_as_mean_and_zero_std() -> None:
    t = _irregular_times(300, 2)
    f = np.tile([3.0, 4.0, 0.0], (300, 1))  # |F| = 5
    feats = force_features(ForceLog(t, f, np.zeros((300, 3))))
    np.testing.assert_allclose(feats.values[:, 0], 5.0)
    np.testing.assert_allclose(feats.values[:, 1], 0.0, atol=1e-7)
    assert feats.columns == ("mean |F|", "std |F|")


@pytest.mark.parametrize(("rate", "n"), [(25, 3), (200, 20)])
def test_ramp_features_match_the_discrete_formulas_at_25_and_200_hz(rate: int, n: int) -> None:
    """|F| = a t sampled every h = 1/rate: the window (t - 0.1 s, t] holds n = 3 samples at
    25 Hz and 20 at 200 Hz, a t, a (t - h), ...; their mean is a (t - (n - 1) h / 2) and their
    sample std a h sqrt(n (n + 1) / 12)."""
    a, d = 10.0, 0.1
    h_ns = 1_000_000_000 // rate
    t = np.arange(1, 10 * rate + 1, dtype=np.int64) * h_ns
    f = np.zeros((t.size, 3))
    f[:, 2] = a * t / 1e9
    feats = force_features(ForceLog(t, f, f.copy()), ForceFeatureConfig(window_s=d))
    full = np.arange(t.size) >= n - 1  # windows past the start of the recording
    h = h_ns / 1e9
    np.testing.assert_allclose(feats.values[full, 0], a * (t[full] / 1e9 - (n - 1) * h / 2), rtol=1e-9)
    np.testing.assert_allclose(feats.values[full, 1], a * h * np.sqrt(n * (n + 1) / 12), rtol=1e-6)
    assert feats.values[0, 1] == 0.0  # one sample in the first window: std 0 by definition


def _c4(n: int) -> float:
    """E[s] / sigma for the sample std of n Gaussian values."""
    from scipy.special import gammaln

    return float(np.sqrt(2 / (n - 1)) * np.exp(gammaln(n / 2) - gammaln((n - 1) / 2)))


def test_white_noise_std_feature_agrees_at_25_and_200_hz() -> None:
    """Unit white noise: the squared std feature is an unbiased variance at both rates, within
    statistical bounds (the population std gave 0.73 at 25 Hz and 0.96 at 200 Hz)."""
    rng = np.random.default_rng(42)
    m = 20000  # independent (non-overlapping) windows per rate
    mean_var, mean_std = {}, {}
    for rate, n in ((25, 3), (200, 20)):
        t = np.arange(1, n * m + 1, dtype=np.int64) * (1_000_000_000 // rate)
        f = np.zeros((t.size, 3))
        f[:, 0] = 100.0 + rng.standard_normal(t.size)  # |F| = Fx: offset keeps it positive
        std = force_features(ForceLog(t, f, f.copy())).values[n - 1::n, 1]  # disjoint windows
        assert std.size == m
        var = std**2  # each ~ chi2(n - 1) / (n - 1): mean 1, variance 2 / (n - 1)
        se = np.sqrt(2 / (n - 1) / m)
        assert abs(var.mean() - 1.0) < 4 * se, (rate, var.mean(), se)
        # the std itself: E[s] = c4(n) (0.886 for 3 samples, 0.987 for 20), not the
        # population values sqrt((n-1)/n) c4(n) = 0.724 and 0.962
        se_s = np.sqrt((1 - _c4(n) ** 2) / m)
        assert abs(std.mean() - _c4(n)) < 4 * se_s, (rate, std.mean())
        mean_var[rate], mean_std[rate] = var.mean(), std.mean()
    # the rates agree on the variance within their combined statistical error
    assert abs(mean_var[25] - mean_var[200]) < 4 * np.hypot(np.sqrt(1 / m), np.sqrt(2 / 19 / m))


def test_a_window_of_one_sample_has_std_zero() -> None:
    t = np.arange(10, dtype=np.int64) * 500_000_000  # 2 Hz: one sample per 0.1 s window
    f = np.random.default_rng(0).normal(size=(10, 3))
    feats = force_features(ForceLog(t, f, f.copy()))
    assert np.all(feats.values[:, 1] == 0.0)
    np.testing.assert_allclose(feats.values[:, 0], np.linalg.norm(f, axis=1))


def test_force_feature_sets_have_their_columns() -> None:
    t = _irregular_times(50, 3)
    f = np.random.default_rng(0).normal(size=(50, 3))
    feats = force_features(ForceLog(t, f, 2 * f),
                           ForceFeatureConfig(sets=("force", "torque", "axes")))
    assert feats.values.shape == (50, 10)
    np.testing.assert_allclose(feats.values[0, :5], [np.linalg.norm(f[0]), 2 * np.linalg.norm(f[0]),
                                                     *f[0]])
    with pytest.raises(InputError, match="feature sets"):
        ForceFeatureConfig(sets=("speed",))
    with pytest.raises(InputError, match="window must be positive"):
        ForceFeatureConfig(window_s=0)


def _tone(freq: float, amp: float, seconds: float = 1.0, rate: int = 44100) -> AudioLog:
    n = int(seconds * rate)
    return AudioLog((amp * np.sin(2 * np.pi * freq * np.arange(n) / rate)).astype(np.float32), rate, 0)


def test_frames_are_512_samples_at_86_hz_stamped_at_their_centre() -> None:
    feats = audio_features(_tone(1000, 0.1), AudioFeatureConfig(bands=0, log=False))
    assert len(feats) == 86  # 44100 // 512
    assert feats.values.shape == (86, 257)
    assert feats.t_ns[0] == 256 * 1_000_000_000 // 44100
    np.testing.assert_allclose(np.diff(feats.t_ns), 512e9 / 44100, atol=1)


@pytest.mark.parametrize(("window", "gain"), [("blackman", 0.42), ("rect", 1.0), ("hann", 0.5)])
def test_bin_centred_sinusoid_has_the_windows_coherent_gain(window: str, gain: float) -> None:
    k, amp = 40, 0.3
    freq = k * 44100 / 512
    feats = audio_features(_tone(freq, amp), AudioFeatureConfig(bands=0, log=False, window=window))
    peak = feats.values[:, k]
    np.testing.assert_allclose(peak, amp * 512 / 2 * gain, rtol=2e-3)
    assert np.all(np.argmax(feats.values, axis=1) == k)


def test_log_and_band_pooling() -> None:
    cfg = AudioFeatureConfig(bands=32, log=True)
    e = cfg.band_edges()
    assert e[0] == 0 and e[-1] == 257 and np.all(np.diff(e) >= 1) and e.size == 33
    lin = audio_features(_tone(3000, 0.2), AudioFeatureConfig(bands=0, log=False)).values
    pooled = audio_features(_tone(3000, 0.2), cfg).values
    expect = np.log(np.add.reduceat(lin, e[:-1], axis=1) / np.diff(e) + 1e-6)
    np.testing.assert_allclose(pooled, expect, rtol=1e-4, atol=1e-4)


def test_other_rates_are_resampled_or_refused() -> None:
    k = 40
    log48 = _tone(k * 44100 / 512, 0.3, rate=48000)
    feats = audio_features(log48, AudioFeatureConfig(bands=0, log=False))
    assert len(feats) == 86
    assert np.all(np.argmax(feats.values[2:-2], axis=1) == k)
    with pytest.raises(InputError, match="48000 Hz but the features need 44100 Hz"):
        audio_features(log48, AudioFeatureConfig(resample=False))


def test_nan_frames_are_invalid_and_clipping_is_flagged() -> None:
    x = _tone(1000, 0.5).samples.copy()
    x[600] = np.nan  # frame 1
    x[5000:5003] = 1.0  # frame 9
    feats = audio_features(AudioLog(x, 44100, 0))
    assert np.flatnonzero(~feats.valid).tolist() == [1]
    assert np.flatnonzero(feats.clipped).tolist() == [9]
    assert np.all(feats.values[1] == 0)


def test_short_audio_gives_no_frames() -> None:
    feats = audio_features(AudioLog(np.zeros(100, np.float32), 44100, 0))
    assert len(feats) == 0 and feats.values.shape == (0, 32)
