"""Temporal smoothing of per-window class posteriors by a hidden Markov model of the states.

The states (a classifier's classes: off, air, bone, dura) follow a continuous-time Markov
chain: from state k the chain leaves at rate q_k (1 / the mean dwell) to state j with rate
q_kj. Learned from training labels (:meth:`ContactChain.from_intervals`): q_kj = transitions
k -> j / time in k, the maximum-likelihood generator of fully observed paths. Between two
results dt apart the transition matrix is A(dt) = expm(Q dt), so results at any (varying)
rate share one model.

The classifier's posteriors P(k | x_i) become scaled likelihoods P(x_i | k) ~ P(k | x_i) /
prior_k (its training priors). Overlapping windows (0.1 s at up to 200 Hz) are not independent
evidence; tempering each likelihood by its share of a window was measured and lost 1.8 points
(docs/classifiers.md), so the likelihoods are used as they are. ``forward`` filters (each
result sees only the past: for online use and streams); ``forward_backward`` smooths (offline,
every result sees the whole recording).
Both normalise at every step; the loops are compiled (numba, ``_compiled_hmm``: imported only
when a filter runs, since numba alone costs ~55 MB and half a second at every command's start),
linear in the results.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from lmaps.errors import InputError
from lmaps.sensing.timeline import Intervals

__all__ = [
    "SMOOTHING",
    "ContactChain",
    "ForwardState",
    "forward",
    "forward_backward",
    "scaled_likelihoods",
    "smooth_posteriors",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ContactChain:
    """names (K,); rates (K, K) the generator Q per second (off-diagonal >= 0, rows sum to 0)."""

    names: tuple[str, ...]
    rates: F64

    def __post_init__(self) -> None:
        q = np.asarray(self.rates, dtype=np.float64)
        k = len(self.names)
        if q.shape != (k, k):
            raise InputError(f"a chain of {k} states needs a {k} x {k} rate matrix, got {q.shape}")
        off = q - np.diag(np.diag(q))
        if not np.all(np.isfinite(q)) or np.any(off < 0) or not np.allclose(q.sum(axis=1), 0.0, atol=1e-9):
            raise InputError("transition rates must be finite, >= 0 off the diagonal, and rows must sum to 0")
        object.__setattr__(self, "rates", q)

    @classmethod
    def from_intervals(cls, truths: Sequence[Intervals], names: tuple[str, ...]) -> ContactChain:
        """The maximum-likelihood generator of the labelled recordings (their names renamed
        onto ``names``; spans of other names break a recording's chain)."""
        k = len(names)
        moves = np.zeros((k, k))
        time_s = np.zeros(k)
        for iv in truths:
            order = np.argsort(iv.t_start_ns, kind="stable")
            codes = iv.renamed(names)[iv.codes[order]].astype(np.int64)
            dur = (iv.t_end_ns[order] - iv.t_start_ns[order]) / 1e9
            known = codes >= 0
            np.add.at(time_s, codes[known], dur[known])
            a, b = codes[:-1], codes[1:]
            step = (a >= 0) & (b >= 0) & (a != b) & (iv.t_end_ns[order][:-1] == iv.t_start_ns[order][1:])
            np.add.at(moves, (a[step], b[step]), 1.0)
        if np.any(time_s <= 0):
            missing = [n for n, t in zip(names, time_s, strict=True) if t <= 0]
            raise InputError(f"the labels never show {', '.join(missing)}: no dwell time to learn")
        q = moves / time_s[:, None]
        q[np.diag_indices(k)] = -q.sum(axis=1)
        return cls(names, q)

    def transitions(self, dt_s: ArrayLike, resolution_s: float = 1e-4) -> tuple[F64, NDArray[np.int64]]:
        """(M, K, K) A(dt) = expm(Q dt) for the distinct steps (dt >= 0, rounded to
        ``resolution_s``: stamps at a varying, jittered rate are all distinct, and A changes by
        about Q * 1e-4 over such a rounding) and (N,) the index of each step's matrix."""
        dt = np.asarray(dt_s, dtype=np.float64).reshape(-1)
        if dt.size and (not np.all(np.isfinite(dt)) or dt.min() < 0):
            raise InputError("steps between results must be finite and >= 0 s")
        k = len(self.names)
        if dt.size == 0:
            return np.zeros((0, k, k)), np.zeros(0, np.int64)
        steps, index = np.unique(np.round(dt / resolution_s), return_inverse=True)
        mats = np.asarray(expm(self.rates[None] * (steps * resolution_s)[:, None, None]), dtype=np.float64)
        return np.clip(mats, 0.0, None), index.reshape(-1).astype(np.int64)

    def stationary(self) -> F64:
        """(K,) the chain's stationary distribution (the left null vector of Q)."""
        w, v = np.linalg.eig(self.rates.T)
        p = np.abs(np.real(v[:, int(np.argmin(np.abs(w)))]))
        out: F64 = p / p.sum()
        return out


def scaled_likelihoods(posteriors: ArrayLike, priors: ArrayLike) -> F64:
    """(N, K) P(x | k) up to a factor per row: posterior / prior, normalised; a row with a
    NaN (invalid features) is NaN (no evidence, for :func:`forward`)."""
    post = np.asarray(posteriors, dtype=np.float64)
    pri = np.asarray(priors, dtype=np.float64)
    if post.ndim != 2 or pri.shape != (post.shape[1],) or np.any(pri <= 0):
        raise InputError(f"posteriors (N, K) and K positive priors needed, got {post.shape} and {pri.shape}")
    out: F64 = post / pri
    out /= out.sum(axis=1, keepdims=True)
    return out


def forward(likelihoods: ArrayLike, transitions: ArrayLike, initial: ArrayLike, index: ArrayLike | None = None) -> F64:
    """(N, K) filtered P(state_i | x_1..i): step i moves by ``transitions[index[i]]`` (default
    ``transitions[i]``), then weighs by ``likelihoods[i]``; ``initial`` the distribution before
    the first result. A row of NaN likelihoods is no evidence (the chain moves on alone)."""
    from lmaps.sensing._compiled_hmm import forward_kernel

    e, a, idx, p0 = _checked(likelihoods, transitions, initial, index)
    out: F64 = forward_kernel(e, a, idx, p0)
    return out


def forward_backward(
    likelihoods: ArrayLike, transitions: ArrayLike, initial: ArrayLike, index: ArrayLike | None = None
) -> F64:
    """(N, K) smoothed P(state_i | x_1..N) of the same model as :func:`forward`."""
    from lmaps.sensing._compiled_hmm import backward_kernel, forward_kernel

    e, a, idx, p0 = _checked(likelihoods, transitions, initial, index)
    out: F64 = backward_kernel(e, a, idx, forward_kernel(e, a, idx, p0))
    return out


def _checked(
    likelihoods: ArrayLike, transitions: ArrayLike, initial: ArrayLike, index: ArrayLike | None
) -> tuple[F64, F64, NDArray[np.int64], F64]:
    e = np.array(likelihoods, dtype=np.float64)
    a = np.ascontiguousarray(transitions, dtype=np.float64)
    p0 = np.ascontiguousarray(initial, dtype=np.float64)
    n, k = e.shape if e.ndim == 2 else (-1, -1)
    idx = np.arange(n, dtype=np.int64) if index is None else np.ascontiguousarray(index, dtype=np.int64)
    if e.ndim != 2 or a.ndim != 3 or a.shape[1:] != (k, k) or p0.shape != (k,) or idx.shape != (n,):
        raise InputError(
            f"likelihoods (N, K), transitions (M, K, K), initial (K,), index (N,); got {e.shape}, {a.shape}, "
            f"{p0.shape}, {idx.shape}"
        )
    if n and (idx.min() < 0 or idx.max() >= a.shape[0]):
        raise InputError(f"transition index out of range 0..{a.shape[0] - 1}")
    e[np.isnan(e).any(axis=1)] = 1.0  # no evidence
    if not (np.all(np.isfinite(e)) and np.all(e >= 0) and np.all(np.isfinite(a)) and np.all(p0 >= 0) and p0.sum() > 0):
        raise InputError("likelihoods, transitions and the initial distribution must be finite and >= 0")
    return e, a, idx, p0 / p0.sum()


SMOOTHING = ("none", "forward", "forward-backward")


@dataclass(frozen=True)
class ForwardState:
    """Where a forward filter stopped: the last result's time (ns) and distribution, so that a
    stream filtered block by block equals the whole stream filtered at once."""

    t_ns: int
    p: F64


def smooth_posteriors(
    chain: ContactChain,
    priors: ArrayLike,
    t_ns: ArrayLike,
    posteriors: ArrayLike,
    mode: str,
    state: ForwardState | None = None,
) -> tuple[F64, ForwardState | None]:
    """(N, K) the posteriors at times ``t_ns`` smoothed by ``mode`` (:data:`SMOOTHING`), and
    the filter's state after them (``forward``; None otherwise). The chain starts from its
    stationary distribution; ``forward`` continues from ``state`` when given."""
    post = np.asarray(posteriors, dtype=np.float64)
    if mode not in SMOOTHING:
        raise InputError(f"smoothing must be one of {', '.join(SMOOTHING)}, got {mode!r}")
    if mode == "none" or post.shape[0] == 0:
        return post, state
    t = np.asarray(t_ns, dtype=np.int64)
    first = t[0] if state is None else state.t_ns
    dt = np.diff(t, prepend=first) / 1e9
    mats, index = chain.transitions(np.maximum(dt, 0.0))
    e = scaled_likelihoods(post, priors)
    if mode == "forward":
        p0 = chain.stationary() if state is None else state.p
        out = forward(e, mats, p0, index)
        return out, ForwardState(int(t[-1]), out[-1].copy())
    return forward_backward(e, mats, chain.stationary(), index), None
