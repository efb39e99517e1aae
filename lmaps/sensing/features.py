"""Feature extraction for the local sensors (paper, Section III.B).

Force: ``v(t_i) = (mean, std)`` of ``|F|`` over the *time* window ``(t_i - d, t_i]`` with
``d = 0.1 s`` by default. The window is found by ``searchsorted`` on the time stamps, so a
sample rate that varies between 25 and 200 Hz changes the number of samples in a window but
not its duration; mean and standard deviation come from cumulative sums, one pass, no loop.
The standard deviation is the sample one (divisor n - 1): its square is an unbiased variance
whatever the number of samples in the window, so white noise gives the same expected
variance at 25 Hz (3 samples in 0.1 s) as at 200 Hz (20). The population std (divisor n)
would shrink it by (n - 1)/n, i.e. a std of 0.73 instead of 0.96 for unit white noise. (The
std itself keeps the small-sample bias of any square root: E[s] = c4(n) sigma, 0.886 sigma
for 3 samples, 0.987 sigma for 20.) A window holding a single sample has std 0 by definition.
The window is trailing (causal) so that a feature exists as soon as its sample arrives.
:func:`iter_force_features` gives the same numbers, bit for bit, for a stream read in blocks
(two passes: the stream's mean summed in numpy's order, then the windows, the cumulative
sums and the last window carried across block edges).

Audio: frames of 512 samples (hop 512, i.e. about 86 Hz at 44.1 kHz), a Blackman window,
the magnitude of the real FFT (257 bins); options: hop, window, log-magnitude and pooling of
the bins into log-spaced bands. Other sample rates are resampled to the configured rate
(polyphase, ``scipy.signal.resample_poly``) or refused.

An audio track is an :class:`~lmaps.types.AudioLog` (samples in memory) or any
:class:`AudioBlocks` (``sample_rate``, ``t0_ns``, ``n_samples`` and ``blocks()``, e.g. a
session's :class:`~lmaps.formats.session.AudioTrack` read from the file): the features of a
track read in blocks are those of the whole track (frames over block edges are completed
from the next block; the same frames, grouped as the one-shot path groups them; another
sample rate resampled block by block to the same samples).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from typing import Protocol, TypeAlias

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.types import AudioLog, ForceLog

FORCE_SETS = ("force", "torque", "axes")
WINDOWS = ("blackman", "hann", "hamming", "rect")
CLIP_LEVEL = 0.999  # |sample| at or above this (full scale 1.0) counts as clipped


@dataclass(frozen=True)
class Features:
    """Feature vectors with their time spans.

    t_ns : (N,) int64, the time stamp of each vector (force: the sample; audio: frame centre)
    t_from_ns, t_to_ns : (N,) int64, the span of samples the vector summarises
    values : (N, D) float, the features
    valid : (N,) bool, False where the input held NaN/inf (the vector is then zero)
    clipped : (N,) bool, True where the input reached full scale (audio) — kept, but counted
    columns : the D column names
    """

    t_ns: NDArray[np.int64]
    t_from_ns: NDArray[np.int64]
    t_to_ns: NDArray[np.int64]
    values: NDArray[np.floating]
    valid: NDArray[np.bool_]
    clipped: NDArray[np.bool_]
    columns: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.t_ns.size)


# ---------------------------------------------------------------------------------- force


@dataclass(frozen=True)
class ForceFeatureConfig:
    """window_s: d in seconds; sets: any of ``force`` (|F|), ``torque`` (|T|), ``axes`` (Fx, Fy,
    Fz); tare_s: subtract each recording's mean force and torque over its first ``tare_s``
    seconds before the features (a per-recording bias removal: the tool hangs free at the
    start of a recording; 0: off)."""

    window_s: float = 0.1
    sets: tuple[str, ...] = ("force",)
    tare_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.window_s > 0:
            raise InputError(f"force window must be positive, got {self.window_s} s")
        if not (math.isfinite(self.tare_s) and self.tare_s >= 0):
            raise InputError(f"the tare span must be a number of seconds >= 0, got {self.tare_s}")
        bad = [s for s in self.sets if s not in FORCE_SETS]
        if bad or not self.sets:
            raise InputError(f"force feature sets must be among {FORCE_SETS}, got {self.sets}")

    def columns(self) -> tuple[str, ...]:
        names = {"force": ["|F|"], "torque": ["|T|"], "axes": ["Fx", "Fy", "Fz"]}
        base = [n for s in self.sets for n in names[s]]
        return tuple([f"mean {n}" for n in base] + [f"std {n}" for n in base])


def window_mean_std(t_ns: NDArray[np.int64], x: NDArray[np.float64],
                    window_ns: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean and sample standard deviation (divisor n - 1) of ``x`` over ``(t_i - window, t_i]``.

    x : (N,) or (N, C). Vectorised: cumulative sums of the centred values and their squares,
    window starts by ``searchsorted``. A window holding one sample has std 0 (defined so,
    rather than NaN, so that the feature stays usable at the start of a recording and after
    gaps longer than the window).
    """
    x2 = x.reshape(x.shape[0], -1).astype(np.float64)
    n = x2.shape[0]
    if n == 0:
        empty = np.zeros((0, x2.shape[1]))
        return empty.reshape(x.shape), empty.reshape(x.shape)
    x2 = x2 - x2.mean(axis=0)  # centring keeps the variance well conditioned
    start = np.searchsorted(t_ns, t_ns - np.int64(window_ns), side="right")
    stop = np.arange(1, n + 1)
    c1 = np.zeros((n + 1, x2.shape[1]))
    c2 = np.zeros((n + 1, x2.shape[1]))
    np.cumsum(x2, axis=0, out=c1[1:])
    np.cumsum(x2 * x2, axis=0, out=c2[1:])
    count = (stop - start).astype(np.float64)[:, None]
    s1 = c1[stop] - c1[start]
    mean_c = s1 / count
    # sum of squared deviations / (n - 1); exactly 0 for n = 1 (not cumsum round-off)
    var = (c2[stop] - c2[start] - s1 * mean_c) / np.maximum(count - 1.0, 1.0)
    var[count[:, 0] < 2] = 0.0
    std = np.sqrt(np.maximum(var, 0.0))
    mean = mean_c + x.reshape(n, -1).astype(np.float64).mean(axis=0)
    return mean.reshape(x.shape), std.reshape(x.shape)


def force_features(log: ForceLog, config: ForceFeatureConfig | None = None) -> Features:
    """One feature vector per force sample: (means..., stds...) over the trailing window."""
    cfg = config or ForceFeatureConfig()
    if cfg.tare_s > 0:
        log = untare(log, tare_offsets([log], cfg.tare_s))
    x = _force_columns(log, cfg)
    w = round(cfg.window_s * 1e9)
    mean, std = window_mean_std(log.t_ns, x, w)
    return _force_result(log.t_ns, mean, std, w, cfg)


def tare_offsets(blocks: Iterable[ForceLog], seconds: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The mean force (3,) and torque (3,) over the samples of the first ``seconds`` of a
    recording given as blocks in order (read only as far as needed)."""
    f: list[NDArray[np.float64]] = []
    q: list[NDArray[np.float64]] = []
    t0: int | None = None
    for b in blocks:
        if b.t_ns.size == 0:
            continue
        t0 = int(b.t_ns[0]) if t0 is None else t0
        k = int(np.searchsorted(b.t_ns, t0 + round(seconds * 1e9), side="left"))
        f.append(b.force[:k])
        q.append(b.torque[:k])
        if k < b.t_ns.size:
            break
    if not f or sum(x.shape[0] for x in f) == 0:
        return np.zeros(3), np.zeros(3)
    return np.concatenate(f).mean(axis=0), np.concatenate(q).mean(axis=0)


def untare(log: ForceLog, offsets: tuple[NDArray[np.float64], NDArray[np.float64]]) -> ForceLog:
    """The log with the tare offsets (force, torque) subtracted."""
    return ForceLog(log.t_ns, log.force - offsets[0], log.torque - offsets[1], log.frame_id)


def _force_columns(log: ForceLog, cfg: ForceFeatureConfig) -> NDArray[np.float64]:
    """The (N, C) inputs of the force features (each row from its own sample only)."""
    cols = []
    for s in cfg.sets:
        if s == "force":
            cols.append(np.linalg.norm(log.force, axis=1)[:, None])
        elif s == "torque":
            cols.append(np.linalg.norm(log.torque, axis=1)[:, None])
        else:
            cols.append(log.force)
    x: NDArray[np.float64] = np.concatenate(cols, axis=1) if cols else np.zeros((log.t_ns.size, 0))
    return x


def _force_result(t_ns: NDArray[np.int64], mean: NDArray[np.float64], std: NDArray[np.float64],
                  w: int, cfg: ForceFeatureConfig) -> Features:
    n = t_ns.size
    return Features(
        t_ns=t_ns, t_from_ns=t_ns - np.int64(w) + 1, t_to_ns=t_ns,
        values=np.concatenate([mean, std], axis=1), valid=np.ones(n, bool),
        clipped=np.zeros(n, bool), columns=cfg.columns(),
    )


class _ColumnSums:
    """``np.add.reduce(x, axis=0)`` of an (n, C) float64 array fed in row blocks, to the last
    bit: numpy sums a single column pairwise (:class:`~lmaps.synthesis.streaming.PairwiseSum`)
    and several columns row by row (a running sum carried from block to block)."""

    def __init__(self, n: int, cols: int) -> None:
        from lmaps.synthesis.streaming import PairwiseSum

        self.cols = cols
        self._pairwise = PairwiseSum(n) if cols == 1 else None
        self._run: NDArray[np.float64] | None = None

    def feed(self, x: NDArray[np.float64]) -> None:
        if x.shape[0] == 0:
            return
        if self._pairwise is not None:
            self._pairwise.feed(np.ascontiguousarray(x[:, 0]))
            return
        rows = x if self._run is None else np.concatenate([self._run[None, :], x])
        self._run = np.cumsum(rows, axis=0)[-1]

    @property
    def value(self) -> NDArray[np.float64]:
        if self._pairwise is not None:
            return np.array([self._pairwise.value], dtype=np.float64)
        return np.zeros(self.cols) if self._run is None else self._run


def iter_force_features(blocks: Callable[[], Iterable[ForceLog]], n: int,
                        config: ForceFeatureConfig | None = None) -> Iterator[Features]:
    """:func:`force_features` of a force stream read in blocks, one Features per non-empty
    block, equal to the one-shot features bit for bit, in memory independent of the length.

    ``blocks()`` gives the stream's ``n`` samples in order (any split into blocks) and is
    called twice: pass 1 sums the inputs as ``np.mean`` sums them (the stream's mean, which
    centres the values); pass 2 runs the cumulative sums of the centred values and their
    squares across block edges, keeping the samples of the last window of each block (and
    their cumulative sums) for the windows of the next.
    """
    cfg = config or ForceFeatureConfig()
    w = round(cfg.window_s * 1e9)
    cols = len(cfg.columns()) // 2
    total = _ColumnSums(n, cols)
    seen = 0
    for b in blocks():
        if seen + b.t_ns.size > n:
            raise ValueError(f"force blocks: more than the {n} samples announced")
        total.feed(_force_columns(b, cfg).astype(np.float64))
        seen += b.t_ns.size
    if seen != n:
        raise ValueError(f"force blocks: {seen} samples, {n} announced")
    if n == 0:
        return
    mu = total.value / n
    t_prev = np.zeros(0, np.int64)  # the carried samples (the last window) ...
    c1_prev = np.zeros((1, cols))  # ... and the cumulative sums up to each of them, and after
    c2_prev = np.zeros((1, cols))
    first = True
    for b in blocks():
        m = b.t_ns.size
        if m == 0:
            continue
        xb = _force_columns(b, cfg).astype(np.float64) - mu
        if first:  # the one-shot sums start at the first value itself
            c1b, c2b = np.cumsum(xb, axis=0), np.cumsum(xb * xb, axis=0)
        else:
            c1b = np.cumsum(np.concatenate([c1_prev[-1:], xb]), axis=0)[1:]
            c2b = np.cumsum(np.concatenate([c2_prev[-1:], xb * xb]), axis=0)[1:]
        first = False
        k = t_prev.size
        t = np.concatenate([t_prev, b.t_ns]) if k else b.t_ns
        c1 = np.concatenate([c1_prev, c1b])
        c2 = np.concatenate([c2_prev, c2b])
        start = np.searchsorted(t, b.t_ns - np.int64(w), side="right")
        stop = np.arange(k + 1, k + m + 1)
        count = (stop - start).astype(np.float64)[:, None]
        s1 = c1[stop] - c1[start]
        mean_c = s1 / count
        var = (c2[stop] - c2[start] - s1 * mean_c) / np.maximum(count - 1.0, 1.0)
        var[count[:, 0] < 2] = 0.0
        std = np.sqrt(np.maximum(var, 0.0))
        mean = mean_c + mu
        yield _force_result(b.t_ns, mean, std, w, cfg)
        keep = int(np.searchsorted(t, t[-1] - np.int64(w), side="right"))
        t_prev = t[keep:].copy()
        c1_prev, c2_prev = c1[keep:].copy(), c2[keep:].copy()


@dataclass(frozen=True)
class ForceStream:
    """A force stream read in blocks (a session's, from the file): ``blocks()`` gives its
    ``n_samples`` samples in order, from the start at each call; ``t_end_ns`` is its last
    time stamp."""

    n_samples: int
    t_end_ns: int
    blocks: Callable[[], Iterable[ForceLog]]


ForceSource: TypeAlias = ForceLog | ForceStream


def iter_force(source: ForceSource, config: ForceFeatureConfig | None = None) -> Iterator[Features]:
    """The force features of a log (one block) or of a stream read in blocks (one per block:
    :func:`iter_force_features`); the same numbers either way."""
    if isinstance(source, ForceLog):
        yield force_features(source, config)
        return
    cfg = config or ForceFeatureConfig()
    if cfg.tare_s == 0:
        yield from iter_force_features(source.blocks, source.n_samples, cfg)
        return
    offsets = tare_offsets(source.blocks(), cfg.tare_s)

    def tared() -> Iterator[ForceLog]:
        return (untare(b, offsets) for b in source.blocks())

    yield from iter_force_features(tared, source.n_samples, replace(cfg, tare_s=0.0))


# ---------------------------------------------------------------------------------- audio


@dataclass(frozen=True)
class AudioFeatureConfig:
    """Framing and spectrum options.

    frame: samples per frame (512); hop: samples between frame starts (default = frame);
    window: blackman | hann | hamming | rect; log: natural log of (magnitude + 1e-6);
    bands: 0 keeps all frame/2+1 bins, n > 0 averages them in n log-spaced bands;
    sample_rate: the rate features are computed at (44,100 Hz); resample: resample other
    rates to it (polyphase) instead of refusing them.
    """

    frame: int = 512
    hop: int = 512
    window: str = "blackman"
    log: bool = True
    bands: int = 32
    sample_rate: int = 44100
    resample: bool = True

    def __post_init__(self) -> None:
        if self.frame < 8 or self.hop < 1:
            raise InputError(f"audio frame must be >= 8 and hop >= 1, got {self.frame}, {self.hop}")
        if self.window not in WINDOWS:
            raise InputError(f"audio window must be one of {WINDOWS}, got {self.window!r}")
        if not 0 <= self.bands <= self.frame // 2:
            raise InputError(f"audio bands must be 0..{self.frame // 2}, got {self.bands}")
        if self.sample_rate <= 0:
            raise InputError(f"audio sample rate must be positive, got {self.sample_rate}")

    @property
    def n_bins(self) -> int:
        return self.frame // 2 + 1

    @property
    def dim(self) -> int:
        return self.bands or self.n_bins

    def window_array(self) -> NDArray[np.float32]:
        from scipy.signal import get_window

        name = "boxcar" if self.window == "rect" else self.window
        return np.asarray(get_window(name, self.frame, fftbins=True), dtype=np.float32)

    def band_edges(self) -> NDArray[np.int64]:
        """Bin edges of the bands: band k averages bins ``edges[k]:edges[k+1]``."""
        if not self.bands:
            return np.arange(self.n_bins + 1)
        raw = np.rint(np.geomspace(1, self.n_bins, self.bands + 1)).astype(np.int64)
        raw[0] = 0
        for i in range(1, raw.size):  # at least one bin per band; low bands become linear
            raw[i] = max(raw[i], raw[i - 1] + 1)
        over = raw[-1] - self.n_bins
        if over > 0:  # push down from the top, keeping one bin per band
            raw = np.minimum(raw, self.n_bins - (raw.size - 1 - np.arange(raw.size)))
        raw[-1] = self.n_bins
        return raw

    def columns(self) -> tuple[str, ...]:
        e = self.band_edges()
        hz = self.sample_rate / self.frame
        return tuple(f"{e[k] * hz:.0f}-{e[k + 1] * hz:.0f} Hz" for k in range(e.size - 1))


class AudioBlocks(Protocol):
    """An audio track read block by block (mono, full scale 1.0)."""

    @property
    def sample_rate(self) -> int: ...

    @property
    def t0_ns(self) -> int: ...

    @property
    def n_samples(self) -> int: ...

    def blocks(self) -> Iterable[NDArray[np.floating]]:
        """The samples in order, in blocks of any sizes."""
        ...


AudioSource: TypeAlias = AudioLog | AudioBlocks


def audio_length(track: AudioSource) -> int:
    """Samples in the track."""
    return int(track.samples.size) if isinstance(track, AudioLog) else int(track.n_samples)


def audio_blocks(track: AudioSource, block: int = 1 << 18) -> Iterator[NDArray[np.float32]]:
    """The track's samples as float32 blocks (an AudioLog in views of ``block`` samples)."""
    if isinstance(track, AudioLog):
        x = np.asarray(track.samples, dtype=np.float32)
        for i in range(0, x.size, block):
            yield x[i:i + block]
        return
    for b in track.blocks():
        yield np.asarray(b, dtype=np.float32).reshape(-1)


def as_audio_log(track: AudioSource) -> AudioLog:
    """The whole track in memory."""
    if isinstance(track, AudioLog):
        return track
    parts = list(audio_blocks(track))
    x = np.concatenate(parts) if parts else np.zeros(0, np.float32)
    return AudioLog(x, track.sample_rate, track.t0_ns)


def resample_factors(rate: int, target: int) -> tuple[int, int]:
    """(up, down) of a polyphase resampling from ``rate`` to ``target`` Hz: the rates over their
    greatest common divisor (what ``scipy.signal.resample_poly`` takes)."""
    g = math.gcd(target, rate)
    return target // g, rate // g


def resampled_length(n: int, rate: int, target: int) -> int:
    """Samples after resampling ``n`` samples from ``rate`` to ``target``: ceil(n up / down)."""
    up, down = resample_factors(rate, target)
    return -(-n * up // down)


def prepare_audio(log: AudioLog, cfg: AudioFeatureConfig) -> NDArray[np.float32]:
    """The samples at the configured rate (resampled, or refused with a clear message)."""
    x = np.asarray(log.samples, dtype=np.float32)
    if log.sample_rate == cfg.sample_rate:
        return x
    if not cfg.resample:
        raise InputError(f"audio is sampled at {log.sample_rate} Hz but the features need "
                         f"{cfg.sample_rate} Hz; resample it or allow resampling")
    from scipy.signal import resample_poly

    bad = ~np.isfinite(x)
    y = resample_poly(np.where(bad, 0.0, x), *resample_factors(log.sample_rate, cfg.sample_rate))
    y = np.asarray(y, dtype=np.float32)
    if bad.any():  # keep NaN where the input had them, at the new rate
        idx = np.flatnonzero(bad) * (cfg.sample_rate / log.sample_rate)
        y[np.minimum(np.rint(idx).astype(np.int64), y.size - 1)] = np.nan
    return y


@dataclass(frozen=True)
class _Resampled:
    """A track read in blocks, resampled block by block to ``rate``: the samples of
    :func:`prepare_audio` on the whole track, bit for bit (the polyphase filter of
    ``resample_poly`` run by ``upfirdn`` over overlapping input segments that start on a
    multiple of the decimation factor, each output taken where its whole filter span lies
    inside the segment; NaN/inf kept where :func:`prepare_audio` puts them)."""

    track: AudioBlocks
    rate: int

    @property
    def sample_rate(self) -> int:
        return self.rate

    @property
    def t0_ns(self) -> int:
        return self.track.t0_ns

    @property
    def n_samples(self) -> int:
        return resampled_length(self.track.n_samples, self.track.sample_rate, self.rate)

    def _factors(self) -> tuple[int, int]:
        return resample_factors(self.track.sample_rate, self.rate)

    def blocks(self) -> Iterator[NDArray[np.float32]]:
        from scipy.signal import firwin, upfirdn

        up, down = self._factors()
        n_out = self.n_samples
        ratio = self.rate / self.track.sample_rate
        max_rate = max(up, down)
        half_len = 10 * max_rate  # resample_poly's filter: kaiser (beta 5) low-pass, cut-off 1/max_rate
        h = np.asarray(firwin(2 * half_len + 1, 1.0 / max_rate, window=("kaiser", 5.0)), dtype=np.float32)
        h *= up
        pre_pad = down - half_len % down
        pre_remove = (half_len + pre_pad) // down
        h = np.concatenate((np.zeros(pre_pad, dtype=h.dtype), h))
        span = h.size
        buf = np.zeros(0, np.float32)
        a = 0  # input index of buf[0], a multiple of down
        seen = 0  # input samples read
        nxt = 0  # next output sample
        nans: list[NDArray[np.int64]] = []  # output positions of NaN/inf inputs still to place
        src = iter(audio_blocks(self.track))
        done = False
        while not done and nxt < n_out:
            b = next(src, None)
            if b is None:
                done = True
            else:
                bad = ~np.isfinite(b)
                if bad.any():
                    at = np.rint((seen + np.flatnonzero(bad)) * ratio).astype(np.int64)
                    nans.append(np.minimum(at, n_out - 1))
                    b = np.where(bad, np.float32(0.0), b).astype(np.float32)
                buf = np.concatenate([buf, b]) if buf.size else b
                seen += b.size
                if buf.size < 4 * (span // up + 1) and not done:
                    continue  # gather well beyond the filter's span before filtering
            y = upfirdn(h, buf, up, down)
            first_out = a * up // down
            end = first_out + y.size if done else ((a + buf.size) * up - 1) // down + 1
            stop = min(n_out, end - pre_remove)
            if stop > nxt:
                out = np.asarray(y[nxt + pre_remove - first_out: stop + pre_remove - first_out], np.float32)
                if nans:
                    pos = np.concatenate(nans)
                    hit = pos[(pos >= nxt) & (pos < stop)]
                    out[hit - nxt] = np.nan
                    nans = [pos[pos >= stop]] if (pos >= stop).any() else []
                nxt = stop
                yield out
            keep_from = max(0, ((nxt + pre_remove) * down - (span - 1)) // up) // down * down
            if keep_from > a:
                buf = buf[keep_from - a:].copy()
                a = keep_from


def frame_count(n_samples: int, cfg: AudioFeatureConfig) -> int:
    return 0 if n_samples < cfg.frame else (n_samples - cfg.frame) // cfg.hop + 1


def spectra(x: NDArray[np.float32], cfg: AudioFeatureConfig, *, first: int = 0,
            count: int | None = None) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_]]:
    """Features of frames ``first .. first+count`` of ``x`` (already at the configured rate).

    Returns (values (n, D) float32, valid (n,), clipped (n,)).
    """
    from numpy.lib.stride_tricks import sliding_window_view
    from scipy.fft import rfft

    total = frame_count(x.size, cfg)
    n = total - first if count is None else min(count, total - first)
    if n <= 0:
        return np.zeros((0, cfg.dim), np.float32), np.zeros(0, bool), np.zeros(0, bool)
    seg = x[first * cfg.hop: (first + n - 1) * cfg.hop + cfg.frame]
    frames = sliding_window_view(seg, cfg.frame)[:: cfg.hop]
    finite = np.isfinite(frames)
    valid: NDArray[np.bool_] = np.asarray(finite.all(axis=1))
    clipped: NDArray[np.bool_] = np.asarray((np.abs(np.where(finite, frames, 0)) >= CLIP_LEVEL).any(axis=1))
    if not valid.all():
        frames = np.where(finite, frames, 0.0).astype(np.float32)
    mag = np.abs(rfft(frames * cfg.window_array(), axis=1, workers=-1)).astype(np.float32)
    if cfg.bands:
        e = cfg.band_edges()
        mag = np.add.reduceat(mag, e[:-1], axis=1) / np.diff(e).astype(np.float32)
    if cfg.log:
        np.log(mag + np.float32(1e-6), out=mag)
    mag[~valid] = 0.0
    out: NDArray[np.float32] = mag
    return out, valid, clipped


#: frames whose spectra are computed at once (their temporaries: a few MB)
SPECTRA_FRAMES = 1024


def _frame_times(first: int, n: int, c: AudioFeatureConfig, t0_ns: int, rate: int,
                 ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    starts = (first + np.arange(n, dtype=np.int64)) * c.hop
    t_from = t0_ns + (starts * 1_000_000_000) // rate
    t_to = t0_ns + ((starts + c.frame - 1) * 1_000_000_000) // rate
    t_mid = t0_ns + ((2 * starts + c.frame) * 500_000_000) // rate
    return t_mid.astype(np.int64), t_from.astype(np.int64), t_to.astype(np.int64)


def _features(x: NDArray[np.float32], c: AudioFeatureConfig, first: int, count: int | None,
              t0_ns: int, at: int = 0) -> Features:
    """Features of frames ``first .. first+count`` of the track, ``x`` holding its samples
    from frame ``at``'s first sample on; computed ``SPECTRA_FRAMES`` frames at a time (each
    frame's features depend on its samples only: the same numbers, a few MB of temporaries)."""
    total = frame_count(x.size, c) - (first - at)
    n = total if count is None else min(count, total)
    if n > SPECTRA_FRAMES:
        return concat_features([_features(x, c, first + i, min(SPECTRA_FRAMES, n - i), t0_ns, at)
                                for i in range(0, n, SPECTRA_FRAMES)])
    vals, valid, clipped = spectra(x, c, first=first - at, count=count)
    t_mid, t_from, t_to = _frame_times(first, vals.shape[0], c, t0_ns, c.sample_rate)
    return Features(t_mid, t_from, t_to, vals, valid, clipped, c.columns())


def iter_audio_features(log: AudioSource, cfg: AudioFeatureConfig | None = None,
                        block: int = 16384) -> Iterator[Features]:
    """Features in blocks of ``block`` frames (bounded memory for hours of audio: a track
    read in blocks is held one block of frames at a time)."""
    c = cfg or AudioFeatureConfig()
    if not isinstance(log, AudioLog):
        if log.sample_rate != c.sample_rate:
            if not c.resample:  # the refusal of the whole-track path
                prepare_audio(AudioLog(np.zeros(0, np.float32), log.sample_rate, log.t0_ns), c)
            log = _Resampled(log, c.sample_rate)
        yield from _stream_features(log, c, block)
        return
    x = prepare_audio(log, c)
    total = frame_count(x.size, c)
    for first in range(0, total, block):
        yield _features(x, c, first, block, log.t0_ns)


def _stream_features(track: AudioBlocks, c: AudioFeatureConfig, block: int,
                     sub: int = SPECTRA_FRAMES) -> Iterator[Features]:
    """:func:`iter_audio_features` over a track read in blocks, at the configured rate.

    Frames are computed ``sub`` at a time as their samples arrive (each frame's features
    depend on its own samples only, so any grouping gives the same numbers) and handed out in
    the groups of ``block`` frames of the one-shot path (so that a classifier sees the same
    groups); the overlap of the next frames is kept across block edges."""
    parts: list[NDArray[np.float32]] = []
    held = 0
    first = 0  # the next frame to compute; parts start at its first sample
    skip = 0  # samples before that first sample still to come (a hop longer than the frame)
    group: list[Features] = []
    in_group = 0

    def take(x: NDArray[np.float32], count: int | None) -> Iterator[Features]:
        nonlocal first, in_group, group
        f = _features(x, c, first, count, track.t0_ns, first)
        first += len(f)
        in_group += len(f)
        group.append(f)
        if in_group == block:
            yield group[0] if len(group) == 1 else concat_features(group)
            group, in_group = [], 0

    for b in audio_blocks(track):
        if skip:
            drop = min(skip, b.size)
            b, skip = b[drop:], skip - drop
        if not b.size:
            continue
        parts.append(b)
        held += b.size
        k = min(sub, block - in_group)
        if held < (k - 1) * c.hop + c.frame:
            continue
        x = parts[0] if len(parts) == 1 else np.concatenate(parts)
        at = 0
        while x.size - at >= (k - 1) * c.hop + c.frame:
            yield from take(x[at:], k)
            at += k * c.hop
            k = min(sub, block - in_group)
        skip = max(0, at - x.size)
        rest = x[at:] if at < x.size else np.zeros(0, np.float32)
        parts, held = ([rest.copy()] if rest.size else []), rest.size
    x = parts[0] if len(parts) == 1 else (np.concatenate(parts) if parts else np.zeros(0, np.float32))
    if frame_count(x.size, c):
        yield from take(x, None)
    if group:
        yield group[0] if len(group) == 1 else concat_features(group)


def audio_features(log: AudioSource, cfg: AudioFeatureConfig | None = None) -> Features:
    """All frames' features at once (see :func:`iter_audio_features` for long tracks)."""
    c = cfg or AudioFeatureConfig()
    parts = list(iter_audio_features(log, c))
    if not parts:
        z = np.zeros(0, np.int64)
        return Features(z, z, z, np.zeros((0, c.dim), np.float32), np.zeros(0, bool),
                        np.zeros(0, bool), c.columns())
    return concat_features(parts)


def concat_features(parts: list[Features]) -> Features:
    return Features(
        np.concatenate([p.t_ns for p in parts]), np.concatenate([p.t_from_ns for p in parts]),
        np.concatenate([p.t_to_ns for p in parts]), np.concatenate([p.values for p in parts]),
        np.concatenate([p.valid for p in parts]), np.concatenate([p.clipped for p in parts]),
        parts[0].columns,
    )


