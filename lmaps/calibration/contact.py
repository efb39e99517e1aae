"""Contact detection: segmenting a compliance session into approaches to an obstacle.

On the force samples (one time base; poses are interpolated to it):

1. The noise floor ``sigma`` (N, per axis) is estimated from second differences,
   ``1.4826 * MAD(F[i+1] - 2 F[i] + F[i-1]) / sqrt(6)``, the largest over the three axes;
   it ignores constant offsets and the (near-linear) loading ramps.
2. Contact starts when ``|F|`` rises above the contact threshold
   ``f_on = max(contact_sigma * sigma, min_contact_n)`` and ends when ``|F|`` falls below the
   release threshold ``f_off = release_ratio * f_on`` (hysteresis: a noisy force near the
   threshold does not split one contact into many).
3. Each contact episode is one approach. Its first sample (the first above ``f_on``) is the
   reference; its used samples run from the reference up to, not including, the first
   sample with ``|F| > f_max`` (or to the end of the episode).
4. Optional label segments (``segments_ns``, e.g. from a label topic): only samples inside
   a segment can be in contact, and an episode never spans two segments.

The force is expected to be zeroed in free motion (gravity compensated or tared), up to an
offset well below ``f_off``. An offset above the thresholds keeps the detector "in contact"
from the first sample on and merges the session into one long episode, which would bias the
compliance fit without any other sign. :func:`check_free_motion` refuses such a series with a
:class:`~lmaps.errors.CalibrationError` (an episode that starts at the first sample, one that
spans more than ``max_episode_fraction`` of the samples and is still in contact at the last
one, or a free-motion level, the median force of the lowest-load fifth of the samples, above
the release threshold, so that contacts cannot end) rather than guessing a baseline to
subtract: an un-compensated sensor's offset includes the tool's weight, which changes with
the orientation, so no single baseline is right; the remedy is to tare or gravity-compensate
the sensor upstream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import CalibrationError, InputError

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Approaches:
    """The contact episodes of a force series, as sample indices into it.

    start : (K,) index of each episode's reference sample (first above the threshold)
    stop : (K,) one past the last used sample (first above f_max, or episode end)
    end : (K,) one past the episode's last sample (release)
    reached_f_max : (K,) bool, the episode's force crossed f_max
    noise_floor_n, contact_threshold_n, release_threshold_n, f_max_n : the thresholds
    """

    start: I64
    stop: I64
    end: I64
    reached_f_max: NDArray[np.bool_]
    noise_floor_n: float
    contact_threshold_n: float
    release_threshold_n: float
    f_max_n: float

    @property
    def count(self) -> int:
        return int(self.start.size)

    @property
    def samples(self) -> I64:
        """(K,) number of used samples per episode, reference included."""
        return np.asarray(self.stop - self.start, dtype=np.int64)


def noise_floor(force: F64) -> float:
    """Per-axis standard deviation of the force noise (N), the largest over the axes.

    From second differences, ``1.4826 * MAD(F[i+1] - 2 F[i] + F[i-1]) / sqrt(6)``: constant
    offsets and linear ramps (the loading during an approach) cancel, so the estimate holds
    even when most samples are in contact.
    """
    if force.shape[0] < 4:
        return 0.0
    d = force[2:] - 2.0 * force[1:-1] + force[:-2]
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return float(np.max(1.4826 * mad / np.sqrt(6.0)))


def detect_approaches(
    t_ns: I64,
    force: F64,
    *,
    f_max_n: float = 30.0,
    contact_threshold_n: float | None = None,
    release_threshold_n: float | None = None,
    contact_sigma: float = 8.0,
    min_contact_n: float = 0.5,
    release_ratio: float = 0.5,
    segments_ns: I64 | None = None,
) -> Approaches:
    """Find the approaches in a force series (see the module docstring).

    t_ns : (N,) int64 ns; force : (N, 3) float64 N (tool frame)
    contact_threshold_n, release_threshold_n : override the thresholds derived from the
        noise floor
    segments_ns : (S, 2) int64 [start, end) intervals in which contact may be detected
    """
    n = t_ns.size
    if force.shape != (n, 3):
        raise InputError(f"contact detection: expected ({n}, 3) forces, got {force.shape}")
    if f_max_n <= 0:
        raise InputError(f"contact detection: f_max must be > 0 N, got {f_max_n}")
    sigma = noise_floor(force)
    f_on = (float(contact_threshold_n) if contact_threshold_n is not None
            else max(contact_sigma * sigma, min_contact_n))
    f_off = float(release_threshold_n) if release_threshold_n is not None else release_ratio * f_on
    if not 0.0 <= f_off <= f_on:
        raise InputError(
            f"contact detection: release threshold {f_off:g} N must lie in [0, contact "
            f"threshold {f_on:g} N]"
        )
    if f_on >= f_max_n:
        why = ("" if contact_threshold_n is not None else
               f" (derived from the noise floor {sigma:.3g} N: the force is very noisy or too "
               "coarsely sampled; give the contact threshold explicitly)")
        raise InputError(
            f"contact detection: contact threshold {f_on:.3g} N is not below f_max "
            f"{f_max_n:g} N{why}"
        )
    empty = np.zeros(0, dtype=np.int64)
    if n == 0:
        return Approaches(empty, empty, empty, np.zeros(0, dtype=bool), sigma, f_on, f_off,
                          float(f_max_n))
    mag = np.linalg.norm(force, axis=1)
    idx = np.arange(n)
    seg = np.zeros(n, dtype=np.int64)
    allowed = np.ones(n, dtype=bool)
    if segments_ns is not None:
        seg = segment_index(t_ns, segments_ns)
        allowed = seg >= 0
    # Hysteresis: in contact after the last rise above f_on that no fall below f_off has
    # followed. Leaving a segment counts as a fall, entering another one as a release.
    boundary = np.r_[True, seg[1:] != seg[:-1]]
    rise = (mag > f_on) & allowed
    fall = (mag < f_off) | ~allowed | (boundary & ~rise)
    last_rise = np.maximum.accumulate(np.where(rise, idx, -1))
    last_fall = np.maximum.accumulate(np.where(fall, idx, -1))
    state = last_rise > last_fall
    prev = np.r_[False, state[:-1]]
    starts = np.flatnonzero(state & (~prev | boundary))
    # an episode ends where the state drops or where the next one starts
    ends_all = np.sort(np.r_[np.flatnonzero(~state & prev), starts[1:], n])
    ends = ends_all[np.searchsorted(ends_all, starts, side="right")]
    over = np.flatnonzero(mag > f_max_n)
    first_over = np.full(starts.size, n)
    if over.size:
        j = np.searchsorted(over, starts, side="left")
        first_over = np.where(j < over.size, over[np.minimum(j, over.size - 1)], n)
    reached = first_over < ends
    stops = np.where(reached, first_over, ends)
    return Approaches(
        start=starts.astype(np.int64), stop=stops.astype(np.int64),
        end=ends.astype(np.int64), reached_f_max=reached, noise_floor_n=sigma,
        contact_threshold_n=f_on, release_threshold_n=f_off, f_max_n=float(f_max_n),
    )


def check_free_motion(
    approaches: Approaches, force: F64, *, max_episode_fraction: float = 0.5, what: str = "compliance"
) -> None:
    """Refuse a force series that is not zeroed in free motion (see the module docstring).

    Raises :class:`CalibrationError` when an episode starts at the first sample, spans
    more than ``max_episode_fraction`` of the ``force`` samples and lasts to the last one
    (a single long approach that is released is accepted), or when the free-motion
    level (the per-axis median of the lowest-load fifth of the samples) exceeds the release
    threshold.
    force : (N, 3) float64, N, the series ``approaches`` was detected on
    """
    n = force.shape[0]
    if approaches.count == 0 or n == 0:
        return
    mag = np.linalg.norm(force, axis=1)
    base = np.median(force[mag <= np.quantile(mag, 0.2)], axis=0)
    level = float(np.linalg.norm(base))
    span = np.where(approaches.end == n, approaches.end - approaches.start, 0)
    widest = int(np.argmax(span))
    fraction = float(span[widest]) / n
    if approaches.start[0] == 0:
        why = (f"a contact episode starts at the first sample (samples 0.."
               f"{int(approaches.end[0])} of {n})")
    elif fraction > max_episode_fraction:
        why = (f"one contact episode spans {100 * fraction:.0f} % of the session and is never "
               f"released (samples {int(approaches.start[widest])}..{n} of {n})")
    elif level > approaches.release_threshold_n:
        why = "the force in free motion does not fall below the release threshold"
    else:
        return
    raise CalibrationError(
        f"{what}: {why}: the force is probably not zeroed in free motion. Its lowest-load level is "
        f"[{', '.join(f'{v:.3g}' for v in base)}] N (|F| {level:.3g} N), "
        f"against a contact threshold of {approaches.contact_threshold_n:.3g} N and a release "
        f"threshold of {approaches.release_threshold_n:.3g} N; tare (or gravity-compensate) the "
        "force sensor in free motion (or subtract the free-motion force), or give contact and "
        "release thresholds well above that level, and estimate again"
    )


def segment_index(t_ns: I64, segments_ns: I64) -> I64:
    """(N,) index of the [start, end) segment (sorted by start) holding each time, -1 for
    none. Overlapping segments: the one that starts last before the time."""
    segs = np.asarray(segments_ns, dtype=np.int64).reshape(-1, 2)
    segs = segs[np.argsort(segs[:, 0], kind="stable")]
    if segs.size == 0:
        return np.full(t_ns.size, -1, dtype=np.int64)
    k = np.searchsorted(segs[:, 0], t_ns, side="right") - 1
    inside = (k >= 0) & (t_ns < segs[np.clip(k, 0, None), 1])
    return np.asarray(np.where(inside, k, -1), dtype=np.int64)


def label_segments(t_ns: I64, codes: NDArray[np.int16], names: tuple[str, ...], label: str,
                   end_ns: int) -> I64:
    """[start, end) intervals during which a label log holds ``label``.

    A label event holds from its time until the next event; the last one until ``end_ns``.
    """
    if label not in names:
        raise InputError(f"label {label!r} is not in the label table {list(names)}")
    code = names.index(label)
    if t_ns.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    on = codes == code
    nxt = np.r_[t_ns[1:], max(int(end_ns), int(t_ns[-1]))]
    prev_on = np.r_[False, on[:-1]]
    next_on = np.r_[on[1:], False]
    begin = t_ns[on & ~prev_on]
    finish = nxt[on & ~next_on]
    return np.stack([begin, finish], axis=1).astype(np.int64)
