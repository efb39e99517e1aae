"""Signal building blocks against slow, obviously correct references."""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.synthesis import signals
from lmaps.synthesis.signals import NS, varying_rate_stamps

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)


def _one_pass_stamps(t0_ns: int, t1_ns: int, rate_min_hz: float, rate_max_hz: float,
                     change_s: float, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """The reference: the whole 10 kHz grid at once (about 1 GB for an hour)."""
    dur = (t1_ns - t0_ns) / NS
    knots_t = np.arange(0.0, dur + change_s, change_s)
    log_r = rng.uniform(np.log(rate_min_hz), np.log(rate_max_hz), knots_t.size)
    fine = np.arange(0.0, dur, 1e-4)
    rate = np.exp(np.interp(fine, knots_t, log_r))
    cum = np.r_[0.0, np.cumsum(rate[:-1]) * 1e-4]
    k = np.arange(1.0, np.floor(cum[-1]))
    target = k + rng.uniform(-jitter, jitter, k.size)
    t = np.interp(target, cum, fine)
    return (t0_ns + np.round(t * NS)).astype(np.int64)


@pytest.mark.parametrize("chunk", [1 << 20, 1000, 37])
@pytest.mark.parametrize(("seed", "t0", "t1"), [(0, 0, 30 * NS), (1, 5, 7 * NS + 123),
                                                (2, NS, 200 * NS), (3, 0, NS // 5),
                                                (5, 0, 150_000)])
def test_chunked_stamps_equal_the_one_pass_reference(monkeypatch: pytest.MonkeyPatch, chunk: int,
                                                     seed: int, t0: int, t1: int) -> None:
    monkeypatch.setattr(signals, "RATE_CHUNK", chunk)
    got = varying_rate_stamps(t0, t1, 25.0, 200.0, 0.4, 0.3, np.random.default_rng(seed))
    ref = _one_pass_stamps(t0, t1, 25.0, 200.0, 0.4, 0.3, np.random.default_rng(seed))
    np.testing.assert_array_equal(got, ref)
    assert np.all(np.diff(got) > 0)


def test_empty_span_has_no_stamps() -> None:
    # (the one-pass version failed in np.interp here)
    assert varying_rate_stamps(7, 7, 25.0, 200.0, 0.4, 0.3, np.random.default_rng(0)).size == 0


def test_stamps_of_a_long_session_stay_in_bounded_memory() -> None:
    import tracemalloc

    tracemalloc.start()
    t = varying_rate_stamps(0, 600 * NS, 25.0, 200.0, 0.4, 0.3, np.random.default_rng(0))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # one pass over 10 minutes would hold 6e6-point grids (~150 MB); chunks stay well below
    assert peak < 80e6
    rate = t.size / 600
    assert 25 < rate < 200
