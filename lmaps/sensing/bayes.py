"""Gaussian Bayes classifier for the force features (paper, Section III.B).

Each class k has a Gaussian density N(mu_k, Sigma_k) with a full or a diagonal covariance
and a prior P(k); the posterior is P(k | v) ∝ P(k) N(v; mu_k, Sigma_k). Estimates are the
maximum-likelihood ones (mean, covariance with divisor n); like scikit-learn's GaussianNB,
``var_smoothing`` times the largest feature variance is added to every variance, so the
diagonal model is the same model as GaussianNB and predicts the same classes.

Reject options (a rejected result is *unknown*):

* ``reject_below``: the best posterior is below this. Posteriors are *relative*: an input
  far from all the training data still gets a posterior near 1.0 for whichever class is
  least unlikely, so this option cannot flag outliers, only inputs between classes.
* ``reject_sigma`` = k: the input is farther than k from *every* class in Mahalanobis
  distance, ``sqrt((x - mu_k)^T Sigma_k^-1 (x - mu_k))``, i.e. in that class's standard
  deviations; this flags inputs unlike any training data. For D features a sample of a
  class lies beyond k with probability ``P(chi2_D > k^2)``: for D = 2, 1.1 % at k = 3 and
  0.034 % at k = 4.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import ClassifierError
from lmaps.sensing.moments import Moments

Covariance = Literal["full", "diag"]
F64 = NDArray[np.float64]


def _check_xy(X: NDArray[np.floating], y: NDArray[np.integer], names: tuple[str, ...]) -> None:
    if X.ndim != 2 or y.shape != (X.shape[0],):
        raise ClassifierError(f"training needs features (N, D) and labels (N,), got {X.shape}, {y.shape}")
    if X.shape[0] == 0:
        raise ClassifierError("no labelled training samples (empty recording or no label covers it)")
    if not np.all(np.isfinite(X)):
        raise ClassifierError("training features hold NaN or inf; drop invalid samples first")
    if y.min() < 0 or y.max() >= len(names):
        raise ClassifierError(f"training labels outside the class table {list(names)}")


def class_counts(y: NDArray[np.integer], k: int) -> NDArray[np.int64]:
    return np.bincount(np.asarray(y, dtype=np.int64), minlength=k).astype(np.int64)


@dataclass(frozen=True)
class GaussianBayes:
    """A fitted Gaussian Bayes model.

    names : (K,) class names
    means : (K, D) float64
    cov : (K, D, D) float64 for ``covariance="full"``, (K, D) variances for ``"diag"``
    priors : (K,) float64, summing to 1
    counts : (K,) int64 training samples per class
    """

    names: tuple[str, ...]
    means: F64
    cov: F64
    priors: F64
    counts: NDArray[np.int64]
    covariance: Covariance = "full"
    var_smoothing: float = 1e-9

    @classmethod
    def fit(cls, X: NDArray[np.floating], y: NDArray[np.integer], *, names: tuple[str, ...],
            covariance: Covariance = "full", priors: Mapping[str, float] | None = None,
            var_smoothing: float = 1e-9) -> GaussianBayes:
        """Estimate per-class means, covariances and (unless given) priors from labelled data.

        Every class in ``names`` needs enough samples: 2 for a diagonal covariance, D + 1 for a
        full one (otherwise the covariance is singular); fewer is a ClassifierError.
        """
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y)
        _check_xy(X, y, names)
        return cls.from_moments(Moments.of(X, y, len(names)), names=names, covariance=covariance,
                                priors=priors, var_smoothing=var_smoothing)

    @classmethod
    def from_moments(cls, m: Moments, *, names: tuple[str, ...], covariance: Covariance = "full",
                     priors: Mapping[str, float] | None = None,
                     var_smoothing: float = 1e-9) -> GaussianBayes:
        """The model of :meth:`fit` from the training data's per-class moments (a long
        recording's features gathered block by block, :class:`~lmaps.sensing.moments.Moments`)."""
        if covariance not in ("full", "diag"):
            raise ClassifierError(f"covariance must be 'full' or 'diag', got {covariance!r}")
        K, D = len(names), m.dim
        if m.counts.shape != (K,):
            raise ClassifierError(f"moments of {m.counts.size} classes for the class table {list(names)}")
        if m.counts.sum() == 0:
            raise ClassifierError("no labelled training samples (empty recording or no label covers it)")
        if not (np.all(np.isfinite(m.means)) and np.all(np.isfinite(m.scatter))):
            raise ClassifierError("training features hold NaN or inf; drop invalid samples first")
        counts = m.counts
        need = 2 if covariance == "diag" else D + 1
        few = [f"{names[k]} ({counts[k]})" for k in range(K) if counts[k] < need]
        if few:
            raise ClassifierError(
                f"too few samples to estimate a {covariance} covariance in {D} dimensions "
                f"(need {need} per class): {', '.join(few)}; label more data, use "
                "--covariance diag, or drop the class")
        eps = var_smoothing * float(np.max(m.pooled().variances()))
        n = counts.astype(np.float64)
        if covariance == "full":
            cov = m.scatter / n[:, None, None] + eps * np.eye(D)
        else:
            cov = m.variances() + eps
        if priors is None:
            p = counts / counts.sum()
        else:
            missing = [name for name in names if name not in priors]
            if missing or any(not v > 0 for v in priors.values()):
                raise ClassifierError(f"priors must give a positive value for every class "
                                      f"{list(names)}, got {dict(priors)}")
            p = np.array([float(priors[name]) for name in names])
            p = p / p.sum()
        model = cls(tuple(names), m.means.copy(), cov, p.astype(np.float64), counts.copy(),
                    covariance, var_smoothing)
        model._factors()  # fail now, not at prediction time, if a covariance is singular
        return model

    def _factors(self) -> tuple[F64, F64]:
        """Per class the inverse Cholesky factor (full) or inverse std (diag), and log-det."""
        if self.covariance == "diag":
            if np.any(self.cov <= 0):
                raise ClassifierError("a class has zero variance in a feature; raise var_smoothing")
            return 1.0 / np.sqrt(self.cov), np.log(self.cov).sum(axis=1)
        try:
            L = np.linalg.cholesky(self.cov)
        except np.linalg.LinAlgError:
            raise ClassifierError("a class covariance is singular (constant or collinear "
                                  "features); use --covariance diag or more varied data") from None
        inv = np.linalg.inv(L)
        return inv, 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)

    @property
    def dim(self) -> int:
        return int(self.means.shape[1])

    def mahalanobis_sq(self, X: NDArray[np.floating]) -> F64:
        """Squared Mahalanobis distance of each row to each class, (N, K)."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ClassifierError(f"features of shape {X.shape} for a model of {self.dim} features")
        inv, _ = self._factors()
        out = np.empty((X.shape[0], self.means.shape[0]))
        for k in range(self.means.shape[0]):
            c = X - self.means[k]
            z = c * inv[k] if self.covariance == "diag" else c @ inv[k].T
            out[:, k] = np.einsum("ij,ij->i", z, z)
        return out

    def joint_log_likelihood(self, X: NDArray[np.floating]) -> F64:
        """log P(k) + log N(x; mu_k, Sigma_k), (N, K)."""
        return self._joint(self.mahalanobis_sq(X))

    def _joint(self, m2: F64) -> F64:
        _, logdet = self._factors()
        out = -0.5 * m2
        out += np.log(self.priors) - 0.5 * (logdet + self.dim * np.log(2.0 * np.pi))
        return out

    def posteriors(self, X: NDArray[np.floating]) -> F64:
        """P(k | x), (N, K)."""
        return _normalise(self.joint_log_likelihood(X))

    def posteriors_and_distances(self, X: NDArray[np.floating]) -> tuple[F64, F64]:
        """P(k | x) and the squared Mahalanobis distances to each class, (N, K) each."""
        m2 = self.mahalanobis_sq(X)
        return _normalise(self._joint(m2)), m2

    def predict(self, X: NDArray[np.floating], *, reject_below: float = 0.0,
                reject_sigma: float = 0.0) -> tuple[NDArray[np.int16], NDArray[np.float32]]:
        """Class index per row and the best posterior; -1 (rejected) where the best posterior
        is below ``reject_below`` or, if ``reject_sigma`` > 0, where the row is farther than
        ``reject_sigma`` from every class in Mahalanobis distance (see the module notes)."""
        p, m2 = self.posteriors_and_distances(X)
        return decide(p, m2, reject_below, reject_sigma)


def decide(p: F64, m2: F64, reject_below: float = 0.0, reject_sigma: float = 0.0
           ) -> tuple[NDArray[np.int16], NDArray[np.float32]]:
    """The best class of each row of posteriors ``p`` (N, K) and its posterior; -1 where it is
    below ``reject_below`` or, if ``reject_sigma`` > 0, where the squared distances ``m2`` to
    every class exceed ``reject_sigma`` squared."""
    if p.shape[0] == 0:
        return np.zeros(0, np.int16), np.zeros(0, np.float32)
    best = np.argmax(p, axis=1)
    score = p[np.arange(p.shape[0]), best]
    keep = score >= reject_below
    if reject_sigma > 0:
        keep &= m2.min(axis=1) <= reject_sigma * reject_sigma
    codes = np.where(keep, best, -1).astype(np.int16)
    return codes, score.astype(np.float32)


def _normalise(j: F64) -> F64:
    """Joint log-likelihoods (N, K) -> posteriors, in place."""
    j -= j.max(axis=1, keepdims=True)
    np.exp(j, out=j)
    j /= j.sum(axis=1, keepdims=True)
    return j
