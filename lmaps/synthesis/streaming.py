"""Sessions made and written block by block, so that memory does not grow with the duration.

A :class:`SynthStream` is a session as a sequence of :class:`SynthBlock` (the next pieces of
every stream: poses, forces, audio samples, label events, and rows of the growing truth
arrays) followed by the rest of the truth (:attr:`SynthStream.finish`, called once the blocks
are exhausted). :func:`session_stream` turns a session held whole (``SynthSession``) into
such a stream; :func:`lmaps.synthesis.milling_stream.milling_stream` makes a milling session
block by block. The writer (:func:`lmaps.formats.synth_writer.write_stream`) gives the same
bytes for any split into blocks.

Also here: the building blocks that let block-wise signal synthesis reproduce the one-shot
arithmetic exactly: forked random streams (:func:`fork`, :func:`skip_normals`), stateful
filters (:class:`Lowpass`, :class:`SmoothNoise`), numpy's pairwise summation evaluated over
a stream (:class:`PairwiseSum`) and noise normalised by its whole-track standard deviation
(:class:`NormalisedNoise`).
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.synthesis.records import SynthSession, Truth
from lmaps.types import ForceLog, LabelLog, PoseLog

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
#: a time after every other (the last block's ``t_end_ns``)
T_MAX = np.iinfo(np.int64).max

__all__ = [
    "T_MAX",
    "Lowpass",
    "NormalisedNoise",
    "PairwiseSum",
    "SmoothNoise",
    "SynthBlock",
    "SynthStream",
    "fork",
    "session_stream",
    "skip_normals",
]


@dataclass(frozen=True)
class SynthBlock:
    """The next pieces of a session's streams.

    t_end_ns : every message of the later blocks (pose and force log times, label times;
        the audio is placed by the writer) is at or after this time
    audio : the next samples of the track (float32, 16-bit quantised), following the last
    truth : group -> name -> rows to append to that truth array (every block names the same
        arrays, with zero rows where it has none)
    """

    t_end_ns: int
    pose: PoseLog | None = None
    pose_log_time_ns: I64 | None = None
    force: ForceLog | None = None
    force_log_time_ns: I64 | None = None
    audio: NDArray[np.float32] | None = None
    labels: LabelLog | None = None
    truth: Mapping[str, Mapping[str, NDArray[Any]]] = field(default_factory=dict)


@dataclass(frozen=True)
class SynthStream:
    """A session as blocks; ``finish()`` (after the blocks) gives the truth without the arrays
    the blocks carried. ``audio_rate`` is None for a session without audio."""

    kind: str
    blocks: Iterator[SynthBlock]
    finish: Callable[[], Truth]
    audio_rate: int | None = None
    audio_t0_ns: int = 0
    #: how many blocks there are (None: not known beforehand)
    n_blocks: int | None = None


# -- a session held whole, as a stream ----------------------------------------------------------

def _first(a: I64 | None, i: int) -> int:
    return int(a[i]) if a is not None and i < a.size else T_MAX


def session_stream(s: SynthSession, block_s: float | None = None) -> SynthStream:
    """The blocks of a session held whole: one block, or blocks of ``block_s`` seconds of
    its stamps (for tests of the writer: the files do not depend on the split)."""
    pose_lt = s.pose.t_ns if s.pose_log_time_ns is None else s.pose_log_time_ns
    force_lt = None
    if s.force is not None:
        force_lt = s.force.t_ns if s.force_log_time_ns is None else s.force_log_time_ns

    def blocks() -> Iterator[SynthBlock]:
        if block_s is None:
            yield SynthBlock(T_MAX, s.pose, pose_lt, s.force, force_lt,
                             None if s.audio is None else s.audio.samples, s.labels)
            return
        starts = [s.pose.t_ns[:1]]
        if s.force is not None:
            starts.append(s.force.t_ns[:1])
        if s.labels is not None:
            starts.append(s.labels.t_ns[:1])
        if s.audio is not None:
            starts.append(np.array([s.audio.t0_ns]))
        t = int(np.min(np.concatenate(starts))) if sum(x.size for x in starts) else 0
        step = max(round(block_s * 1e9), 1)
        ip = ifo = il = ia = 0
        while True:
            t += step
            jp = int(np.searchsorted(s.pose.t_ns, t))
            jf = 0 if s.force is None else int(np.searchsorted(s.force.t_ns, t))
            jl = 0 if s.labels is None else int(np.searchsorted(s.labels.t_ns, t))
            ja = 0
            if s.audio is not None:
                a = s.audio
                ja = min(max((t - a.t0_ns) * a.sample_rate // 1_000_000_000, 0), a.samples.size)
            last = (jp >= s.pose.t_ns.size and (s.force is None or jf >= s.force.t_ns.size)
                    and (s.labels is None or jl >= s.labels.t_ns.size)
                    and (s.audio is None or ja >= s.audio.samples.size))
            # later messages start at the next unwritten one of each stream
            t_end = T_MAX if last else min(_first(pose_lt, jp), _first(force_lt, jf),
                                           _first(None if s.labels is None else s.labels.t_ns, jl))
            p = s.pose
            pose = PoseLog(p.t_ns[ip:jp], p.position[ip:jp], p.orientation[ip:jp], p.frame_id,
                           p.child_frame_id)
            force = None
            if s.force is not None and force_lt is not None:
                f = s.force
                force = ForceLog(f.t_ns[ifo:jf], f.force[ifo:jf], f.torque[ifo:jf], f.frame_id)
            labels = None
            if s.labels is not None:
                lab = s.labels
                labels = LabelLog(lab.t_ns[il:jl], lab.codes[il:jl], lab.names)
            audio = None if s.audio is None else s.audio.samples[ia:ja]
            yield SynthBlock(t_end, pose, pose_lt[ip:jp], force,
                             None if force_lt is None else force_lt[ifo:jf], audio, labels)
            ip, ifo, il, ia = jp, jf, jl, ja
            if last:
                return

    a = s.audio
    return SynthStream(s.kind, blocks(), lambda: s.truth,
                       None if a is None else int(a.sample_rate), 0 if a is None else int(a.t0_ns),
                       1 if block_s is None else None)


# -- exact block-wise arithmetic ----------------------------------------------------------------

def fork(rng: np.random.Generator) -> np.random.Generator:
    """An independent generator at ``rng``'s current state (same draws from here on)."""
    bg = type(rng.bit_generator)()
    bg.state = rng.bit_generator.state
    return np.random.Generator(bg)


def skip_normals(rng: np.random.Generator, count: int, chunk: int = 1 << 20) -> None:
    """Advance ``rng`` past ``count`` normal draws (as ``rng.normal(size=count)`` would)."""
    buf = np.empty(min(max(count, 0), chunk))
    left = count
    while left > 0:
        k = min(left, chunk)
        rng.standard_normal(out=buf[:k])
        left -= k


class Lowpass:
    """:func:`lmaps.synthesis.signals.lowpass` block by block (same values)."""

    def __init__(self, dt_s: float, tau_s: float) -> None:
        self.tau_s = tau_s
        self.a = float(np.exp(-dt_s / tau_s)) if tau_s > 0 else 0.0
        self.zi: F64 | None = None

    def __call__(self, x: F64) -> F64:
        from scipy.signal import lfilter

        if self.tau_s <= 0 or x.shape[0] == 0:
            return x
        a = self.a
        if self.zi is None:
            self.zi = a * np.asarray(x[:1], dtype=np.float64).reshape((1, *x.shape[1:]))
        y, self.zi = lfilter([1.0 - a], [1.0, -a], x, axis=0, zi=self.zi)
        out: F64 = np.asarray(y, dtype=np.float64)
        return out


class SmoothNoise:
    """:func:`lmaps.synthesis.signals.smooth_noise` of ``n`` samples, block by block.

    Leaves ``rng`` where the one-shot call would (after the ``n`` draws and the initial
    state, which the one-shot call draws last); the blocks come from a fork.
    """

    def __init__(self, n: int, dt_s: float, tau_s: float, rng: np.random.Generator,
                 cols: int = 0) -> None:
        self.cols = cols
        self.tau_s = tau_s
        self.w_rng = fork(rng)
        skip_normals(rng, n * max(cols, 1))
        self.zi: F64 | None = None
        self.scale = 1.0
        self.a = 0.0
        if tau_s > 0:
            a = float(np.exp(-dt_s / tau_s))
            s0 = rng.normal(0.0, 1.0, (1,) if cols == 0 else (1, cols)) * np.sqrt((1 - a) / (1 + a))
            self.a, self.zi = a, a * s0
            self.scale = float(np.sqrt((1 + a) / (1 - a)))

    def __call__(self, k: int) -> F64:
        from scipy.signal import lfilter

        w = self.w_rng.normal(0.0, 1.0, (k,) if self.cols == 0 else (k, self.cols))
        if self.tau_s <= 0:
            return w
        a = self.a
        y, self.zi = lfilter([1.0 - a], [1.0, -a], w, axis=0, zi=self.zi)
        out: F64 = np.asarray(y, dtype=np.float64) * self.scale
        return out


#: numpy's pairwise summation: blocks of at most this many values are summed directly
_PW_BLOCK = 128


class PairwiseSum:
    """``np.add.reduce`` of an ``n``-value float64 array fed in pieces, to the last bit.

    numpy sums a contiguous array pairwise: halves (the first rounded down to a multiple of
    8) summed recursively, pieces of <= 128 values directly. Every subtree that lies inside
    the data at hand is summed by ``np.add.reduce`` on that slice (the same recursion); the
    others are split, so only the last few partial leaves are kept between pieces.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self._buf = np.zeros(0)
        self._off = 0  # index of _buf[0]
        self._avail = 0  # values fed so far
        self._wait = 0  # where the evaluation waits for data
        self._value: float | None = None
        self._gen = self._node(0, n)
        self._resume()

    def _node(self, o: int, s: int) -> Generator[int, None, Any]:
        while True:
            if o + s <= self._avail:
                i = o - self._off
                return np.add.reduce(self._buf[i:i + s])
            if o >= self._avail or s <= _PW_BLOCK:
                yield o
                continue
            n2 = s // 2
            n2 -= n2 % 8
            left = yield from self._node(o, n2)
            right = yield from self._node(o + n2, s - n2)
            return left + right

    def _resume(self) -> None:
        if self._value is not None:
            return
        try:
            self._wait = next(self._gen)
        except StopIteration as stop:
            self._value = stop.value
            self._buf = np.zeros(0)

    def feed(self, x: F64) -> None:
        if x.size == 0:
            return
        if self._value is not None or self._avail + x.size > self.n:
            raise ValueError("PairwiseSum: more values than announced")
        keep = self._buf[self._wait - self._off:]
        self._buf = np.concatenate([keep, np.asarray(x, dtype=np.float64)])
        self._off = self._wait
        self._avail += x.size
        self._resume()

    @property
    def value(self) -> Any:
        if self._value is None:
            if self.n == 0:
                return np.float64(0.0)
            raise ValueError(f"PairwiseSum: {self._avail} of {self.n} values fed")
        return self._value


def _chunks(n: int, size: int) -> Iterator[int]:
    left = n
    while left > 0:
        k = min(left, size)
        yield k
        left -= k


class NormalisedNoise:
    """``y / max(np.std(y), 1e-12)`` for ``y = filt(rng.normal(0, 1, n))``, block by block.

    ``make_filter()`` gives a fresh stateful filter (block in, block out). Two passes over
    regenerated noise find the mean and then the variance exactly as ``np.std`` sums them;
    ``rng`` is left after the ``n`` draws.
    """

    def __init__(self, n: int, make_filter: Callable[[], Callable[[F64], F64]],
                 rng: np.random.Generator, block: int = 1 << 18) -> None:
        self.n, self.make_filter, self.block = n, make_filter, block
        self._start = fork(rng)
        total = PairwiseSum(n)
        filt = make_filter()
        for k in _chunks(n, block):
            total.feed(filt(rng.normal(0.0, 1.0, k)))
        std = 0.0
        if n:
            mean = np.float64(total.value) / n
            sq = PairwiseSum(n)
            again, filt = fork(self._start), make_filter()
            for k in _chunks(n, block):
                d = filt(again.normal(0.0, 1.0, k)) - mean
                sq.feed(d * d)
            std = float(np.sqrt(np.float64(sq.value) / n))
        self.div = max(std, 1e-12)
        self._rng, self._filt = fork(self._start), make_filter()

    def __call__(self, k: int) -> F64:
        y = self._filt(self._rng.normal(0.0, 1.0, k))
        out: F64 = np.asarray(y / self.div, dtype=np.float64)
        return out
