"""Signal building blocks shared by the session generators: stamps, noise, filters.

All vectorised; ``rng`` is always passed in so that every component has its own stream.
"""

from __future__ import annotations

from collections.abc import Iterator
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
NS = 1_000_000_000


def regular_stamps(t0_ns: int, t1_ns: int, rate_hz: float, jitter_ns: int,
                   rng: np.random.Generator) -> I64:
    """Stamps every 1/rate from t0 (exclusive of t1), each moved by N(0, jitter) ns."""
    if rate_hz <= 0:
        raise InputError(f"a stream rate must be positive, got {rate_hz} Hz")
    period = NS / rate_hz
    n = int(np.floor((t1_ns - t0_ns) / period))
    base = t0_ns + np.round(np.arange(n) * period).astype(np.int64)
    jit = np.clip(rng.normal(0.0, jitter_ns, n), -0.4 * period, 0.4 * period)
    out: I64 = (base + np.round(jit).astype(np.int64)).astype(np.int64)
    return out


#: step (s) of the grid on which the varying rate is integrated, and grid points per chunk
RATE_GRID_S = 1e-4
RATE_CHUNK = 1 << 20


def varying_rate_stamps(t0_ns: int, t1_ns: int, rate_min_hz: float, rate_max_hz: float,
                        change_s: float, jitter: float, rng: np.random.Generator) -> I64:
    """Stamps of a sensor whose rate wanders log-uniformly in [rate_min, rate_max].

    The rate is interpolated (in log) between random knots ``change_s`` apart; sample k sits
    where the integrated rate reaches k + u_k, u_k uniform in +-jitter (< 0.5 keeps order).
    The rate is integrated on a ``RATE_GRID_S`` (10 kHz) grid, ``RATE_CHUNK`` points at a
    time: memory stays bounded (about 50 MB) however long the session, and the stamps are
    the same as those of one pass over the whole grid. :class:`VaryingRateStamps` gives the
    same stamps chunk by chunk.
    """
    gen = VaryingRateStamps(t0_ns, t1_ns, rate_min_hz, rate_max_hz, change_s, jitter, rng)
    parts = list(gen.chunks())
    out: I64 = np.concatenate(parts) if parts else np.zeros(0, np.int64)
    return out


class VaryingRateStamps:
    """The stamps of :func:`varying_rate_stamps`, chunk by chunk (``count`` of them in all).

    The constructor draws the rate knots and integrates the rate once (pass 1); ``chunks()``
    draws the jitter as it goes and yields the stamps of one ``RATE_CHUNK`` grid chunk at a
    time (pass 2). Same draws, same stamps as the one-shot function.
    """

    def __init__(self, t0_ns: int, t1_ns: int, rate_min_hz: float, rate_max_hz: float,
                 change_s: float, jitter: float, rng: np.random.Generator) -> None:
        if not 0 < rate_min_hz <= rate_max_hz:
            raise InputError(f"force rates must satisfy 0 < min <= max, got {rate_min_hz}, {rate_max_hz}")
        if not 0 <= jitter < 0.5:
            raise InputError(f"stamp jitter must be in [0, 0.5), got {jitter}")
        self.t0_ns, self.jitter, self.rng = t0_ns, jitter, rng
        dur = (t1_ns - t0_ns) / NS
        self.knots_t = np.arange(0.0, dur + change_s, change_s)
        self.log_r = rng.uniform(np.log(rate_min_hz), np.log(rate_max_hz), self.knots_t.size)
        self.n_grid = max(int(np.ceil(dur / RATE_GRID_S)), 0)  # len(np.arange(0.0, dur, RATE_GRID_S))
        # pass 1: the running sum at each chunk start (cum = running sum * grid step)
        self.bounds = [*range(0, max(self.n_grid - 1, 0), RATE_CHUNK), max(self.n_grid - 1, 0)]
        self.carries = [0.0]
        for a, b in pairwise(self.bounds):
            self.carries.append(float(self._chunk(a, b, self.carries[-1])[1][-1]))
        total = self.carries[-1] * RATE_GRID_S
        #: the number of stamps (len(np.arange(1.0, np.floor(total))))
        self.count = max(int(np.floor(total)) - 1, 0)

    def _chunk(self, a: int, b: int, carry: float) -> tuple[F64, F64]:
        """Grid times [a, b] (inclusive) and the integrated rate there, from its value at a."""
        fine = np.arange(a, b + 1, dtype=np.float64) * RATE_GRID_S
        rate = np.exp(np.interp(fine[:-1], self.knots_t, self.log_r))
        run = np.cumsum(np.r_[carry, rate])  # sequential sums, as one cumsum over the grid
        return fine, run

    def _targets(self, i0: int, i1: int) -> F64:
        k = np.arange(1.0 + i0, 1.0 + i1)
        out: F64 = k + self.rng.uniform(-self.jitter, self.jitter, k.size)
        return out

    def chunks(self, batch: int = 1 << 16) -> Iterator[I64]:
        if self.n_grid < 2:
            yield np.full(self.count, self.t0_ns, dtype=np.int64)
            self._targets(0, self.count)
            return
        # pass 2: interpolate each target inside the chunk whose integral brackets it
        pending = np.zeros(0)
        drawn = 0
        for i, (a, b) in enumerate(pairwise(self.bounds)):
            fine, run = self._chunk(a, b, self.carries[i])
            cum = run * RATE_GRID_S
            last = i == len(self.bounds) - 2
            while drawn < self.count and (last or pending.size == 0 or pending[-1] <= cum[-1]):
                j = min(drawn + batch, self.count)
                pending = np.concatenate([pending, self._targets(drawn, j)])
                drawn = j
            hi = pending.size if last else int(np.searchsorted(pending, cum[-1], side="right"))
            t = np.interp(pending[:hi], cum, fine)
            pending = pending[hi:]
            yield (self.t0_ns + np.round(t * NS)).astype(np.int64)


def lowpass(x: F64, dt_s: float, tau_s: float) -> F64:
    """First-order low-pass along axis 0 (``lfilter``, starting from the first value)."""
    from scipy.signal import lfilter

    if tau_s <= 0:
        return x
    a = float(np.exp(-dt_s / tau_s))
    zi_shape = (1, *x.shape[1:])
    zi = a * np.asarray(x[:1], dtype=np.float64).reshape(zi_shape)
    y, _ = lfilter([1.0 - a], [1.0, -a], x, axis=0, zi=zi)
    out: F64 = np.asarray(y, dtype=np.float64)
    return out


def smooth_noise(n: int, dt_s: float, tau_s: float, rng: np.random.Generator,
                 cols: int = 0) -> F64:
    """Unit-variance Gaussian noise low-passed with time constant ``tau_s`` (stationary from
    the first sample: the filter starts in its stationary distribution)."""
    from scipy.signal import lfilter

    shape = (n,) if cols == 0 else (n, cols)
    w = rng.normal(0.0, 1.0, shape)
    if tau_s <= 0:
        return w
    a = float(np.exp(-dt_s / tau_s))
    s0 = rng.normal(0.0, 1.0, (1, *shape[1:])) * np.sqrt((1 - a) / (1 + a))
    y, _ = lfilter([1.0 - a], [1.0, -a], w, axis=0, zi=a * s0)
    out: F64 = np.asarray(y, dtype=np.float64) * float(np.sqrt((1 + a) / (1 - a)))
    return out


def random_walk(t_ns: I64, sigma_per_sqrt_s: float, rng: np.random.Generator,
                cols: int = 3) -> F64:
    """(N, cols) Brownian drift sampled at ``t_ns``, starting at zero."""
    dt = np.diff(t_ns, prepend=t_ns[:1]).astype(np.float64) / NS
    steps = rng.normal(0.0, 1.0, (t_ns.size, cols)) * (sigma_per_sqrt_s * np.sqrt(dt))[:, None]
    out: F64 = np.cumsum(steps, axis=0)
    return out


def interp_rows(t_ns: I64, t_grid_ns: I64, values: F64) -> F64:
    """Linear interpolation of (M, k) ``values`` on ``t_grid_ns`` at ``t_ns`` (held at ends)."""
    x = (t_ns - t_grid_ns[0]).astype(np.float64)
    xp = (t_grid_ns - t_grid_ns[0]).astype(np.float64)
    v = values.reshape(values.shape[0], -1)
    out = np.column_stack([np.interp(x, xp, v[:, j]) for j in range(v.shape[1])])
    res: F64 = out.reshape((t_ns.size, *values.shape[1:]))
    return res


def poisson_episodes(spans_s: list[tuple[float, float]], rate_per_s: float,
                     duration_s: tuple[float, float], rng: np.random.Generator,
                     min_count: int = 0) -> list[tuple[float, float]]:
    """Random episodes (start, end) inside the given spans, at ``rate_per_s``, not overlapping
    (at least ``min_count`` drawn per span)."""
    out: list[tuple[float, float]] = []
    for a, b in spans_s:
        n = max(int(rng.poisson(rate_per_s * max(b - a, 0.0))), min_count)
        starts = np.sort(rng.uniform(a, b, n))
        durs = rng.uniform(duration_s[0], duration_s[1], n)
        last = a
        for s, d in zip(starts, durs, strict=True):
            if s < last:
                continue
            e = min(s + d, b)
            out.append((float(s), float(e)))
            last = e + 0.2
    return out
