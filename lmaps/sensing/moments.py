"""Per-class counts, means and centred scatter of feature vectors, gathered block by block.

A classifier trained on a long recording sees its features in blocks. The Gaussian model
needs only each class's count, mean and scatter ``sum (x - mean)(x - mean)^T``, and the
k-NN model's standardisation only the pooled ones, so training holds these instead of every
feature vector. Two sets merge as Chan, Golub & LeVeque (1979) merge them (with
``d = mean_b - mean_a``, ``n = n_a + n_b``):

    mean = mean_a + d * n_b / n,    S = S_a + S_b + d d^T * n_a * n_b / n

which is stable where summing ``x x^T`` would not be. The moments of one block are computed
as numpy computes ``x.mean(axis=0)`` and ``x.var(axis=0)`` (the scatter's diagonal is the
sum of the squared deviations, not the matrix product's), so a single block gives the
one-shot estimates bit for bit; several blocks agree with them to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Moments"]


@dataclass(frozen=True)
class Moments:
    """counts : (K,) int64; means : (K, D) float64; scatter : (K, D, D) float64."""

    counts: NDArray[np.int64]
    means: NDArray[np.float64]
    scatter: NDArray[np.float64]

    @classmethod
    def zeros(cls, k: int, d: int) -> Moments:
        return cls(np.zeros(k, np.int64), np.zeros((k, d)), np.zeros((k, d, d)))

    @classmethod
    def of(cls, X: NDArray[np.floating], y: NDArray[np.integer], k: int) -> Moments:
        """The moments of rows ``X`` (N, D) in classes ``y`` (N,) in 0..k-1."""
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y, dtype=np.int64)
        counts = np.bincount(y, minlength=k).astype(np.int64)
        d = X.shape[1]
        means, scatter = np.zeros((k, d)), np.zeros((k, d, d))
        order = np.argsort(y, kind="stable")
        bounds = np.r_[0, np.cumsum(counts)]
        Xs = X[order]
        for c in np.flatnonzero(counts):  # K is small: a loop over classes, vectorised within
            xk = Xs[bounds[c]:bounds[c + 1]]
            means[c] = xk.mean(axis=0)
            dev = xk - means[c]
            scatter[c] = dev.T @ dev
            scatter[c][np.diag_indices(d)] = (dev * dev).sum(axis=0)
        return cls(counts, means, scatter)

    @property
    def dim(self) -> int:
        return int(self.means.shape[1])

    def __add__(self, o: Moments) -> Moments:
        if o.means.shape != self.means.shape:
            raise ValueError(f"moments of shape {self.means.shape} and {o.means.shape}")
        na, nb = self.counts.astype(np.float64), o.counts.astype(np.float64)
        n = na + nb
        w = np.divide(nb, n, out=np.zeros_like(n), where=n > 0)  # 0 where both are empty
        d = o.means - self.means
        means = self.means + d * w[:, None]
        cross = np.divide(na * nb, n, out=np.zeros_like(n), where=n > 0)
        scatter = self.scatter + o.scatter + d[:, :, None] * d[:, None, :] * cross[:, None, None]
        return Moments(self.counts + o.counts, means, scatter)

    def pooled(self) -> Moments:
        """All classes as one (K = 1)."""
        total = Moments.zeros(1, self.dim)
        for c in np.flatnonzero(self.counts):
            total = total + Moments(self.counts[c:c + 1], self.means[c:c + 1], self.scatter[c:c + 1])
        return total

    def variances(self) -> NDArray[np.float64]:
        """(K, D) variances with divisor n (0 for an empty class)."""
        diag = np.diagonal(self.scatter, axis1=1, axis2=2)
        n = self.counts.astype(np.float64)[:, None]
        out: NDArray[np.float64] = np.divide(diag, n, out=np.zeros_like(diag), where=n > 0)
        return out
