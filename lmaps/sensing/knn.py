"""k-nearest-neighbour classifier for the audio features (paper, Section III.B).

Features are standardised (zero mean, unit variance per column, from the training set), then
optionally projected on their first principal components. The reference set can be capped
by class-balanced random subsampling. Search is exact:

* ``brute``: blocked brute force on BLAS. For a block of queries Q the squared distances to
  all references R are ``|q|^2 - 2 Q R^T + |r|^2``; one GEMM per block, then an argmin
  (k = 1) or argpartition (k > 1). The reference set is stored in float32 (in memory and in
  the model file) whatever the precision; ``precision="float64"`` does the arithmetic in
  float64, so its distances are the exact distances to those float32 references (and agree
  with scikit-learn's brute force fed the same references). It is *not* exact with respect to
  the float64 training features: each reference coordinate carries float32 rounding
  (relative 6e-8). float32 arithmetic is about twice as fast.
* ``kdtree``: ``scipy.spatial.cKDTree``; fast in a few dimensions, slow in hundreds. The tree
  is built once, on the first search, and reused by every later ``predict`` (a stream calls
  ``predict`` per block); it lives in a private field left out of equality, ``repr`` and the
  model file.
* ``auto``: the KD-tree up to 16 dimensions, brute force above (the benchmark's pick).

Votes: uniform, or weighted by 1/distance (scikit-learn's rule: neighbours at distance zero
take all the weight). The score is the winning share of the votes; ``reject_distance``
makes results whose nearest reference is farther than that (in standardised units) unknown.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import ClassifierError
from lmaps.sensing.bayes import _check_xy, class_counts
from lmaps.sensing.moments import Moments

Weights = Literal["uniform", "distance"]
Algorithm = Literal["auto", "brute", "kdtree"]
Precision = Literal["float32", "float64"]
KDTREE_MAX_DIM = 16


def balanced_subsample(y: NDArray[np.integer], k: int, cap: int,
                       rng: np.random.Generator) -> NDArray[np.int64]:
    """Indices of at most ``cap`` samples, as equal per class as the class sizes allow."""
    counts = class_counts(y, k)
    if counts.sum() <= cap:
        return np.arange(y.size)
    quota = np.zeros(k, np.int64)
    left, open_ = cap, counts > 0
    while left > 0 and open_.any():  # water-filling: small classes keep all, others share
        share = max(left // int(open_.sum()), 1)
        add = np.where(open_, np.minimum(counts - quota, share), 0)
        if add.sum() > left:
            add = np.where(np.cumsum(add) <= left, add, 0)
            if add.sum() == 0:
                break
        quota += add
        left -= int(add.sum())
        open_ = counts > quota
    order = np.argsort(y, kind="stable")
    bounds = np.r_[0, np.cumsum(counts)]
    picks = [rng.choice(order[bounds[c]:bounds[c + 1]], size=int(quota[c]), replace=False)
             for c in range(k) if quota[c]]
    return np.sort(np.concatenate(picks))


def _principal_axes(scatter: NDArray[np.float64], p: int) -> NDArray[np.float64]:
    """(D, p): the ``p`` eigenvectors of a scatter matrix with the largest eigenvalues, each
    signed so that its largest entry is positive (the principal axes, as an SVD of the
    centred data gives them up to sign)."""
    _, vecs = np.linalg.eigh(scatter)
    axes = vecs[:, ::-1][:, :p]
    big = np.argmax(np.abs(axes), axis=0)
    axes = axes * np.sign(axes[big, np.arange(p)])
    return np.ascontiguousarray(axes)


@dataclass(frozen=True)
class KNearest:
    """A fitted nearest-neighbour model.

    names : (K,) class names
    reference : (M, P) float32, standardised (and projected) reference features (float32
        whatever ``precision``: see the module notes)
    ref_codes : (M,) int16 class index of each reference
    mean, scale : (D,) float64, standardisation of the raw features
    components : (D, P) float64 principal axes, or (D, 0) for no projection
    """

    names: tuple[str, ...]
    reference: NDArray[np.float32]
    ref_codes: NDArray[np.int16]
    mean: NDArray[np.float64]
    scale: NDArray[np.float64]
    components: NDArray[np.float64]
    k: int = 1
    weights: Weights = "distance"
    algorithm: Algorithm = "auto"
    precision: Precision = "float32"
    train_counts: NDArray[np.int64] | None = None
    _tree: Any = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def fit(cls, X: NDArray[np.floating], y: NDArray[np.integer], *, names: tuple[str, ...],
            k: int = 1, weights: Weights = "distance", pca: int = 0, max_reference: int = 0,
            seed: int = 0, algorithm: Algorithm = "auto",
            precision: Precision = "float32") -> KNearest:
        """Store (a class-balanced subsample of) the standardised training features."""
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y)
        _check_xy(X, y, names)
        return cls.fit_blocks(lambda: [(X, y)], names=names, k=k, weights=weights, pca=pca,
                              max_reference=max_reference, seed=seed, algorithm=algorithm,
                              precision=precision)

    @classmethod
    def fit_blocks(cls, blocks: Callable[[], Iterable[tuple[NDArray[np.floating], NDArray[np.integer]]]],
                   *, names: tuple[str, ...], k: int = 1, weights: Weights = "distance", pca: int = 0,
                   max_reference: int = 0, seed: int = 0, algorithm: Algorithm = "auto",
                   precision: Precision = "float32") -> KNearest:
        """:meth:`fit` on the rows of ``blocks()`` (features (n, D), labels (n,)) in order, in
        memory of the references kept plus one block (a long recording's frames).

        ``blocks()`` is called twice and must give the same rows: pass 1 gathers the
        standardisation (:class:`~lmaps.sensing.moments.Moments`; the principal axes are
        the eigenvectors of the standardised scatter) and the labels, which choose the
        subsample; pass 2 keeps the chosen rows.
        """
        if k < 1:
            raise ClassifierError(f"k must be at least 1, got {k}")
        if weights not in ("uniform", "distance") or algorithm not in ("auto", "brute", "kdtree"):
            raise ClassifierError(f"unknown weights {weights!r} or algorithm {algorithm!r}")
        total: Moments | None = None
        labels = []
        for Xb, yb in blocks():
            Xb = np.asarray(Xb, dtype=np.float64)
            yb = np.asarray(yb)
            if yb.size == 0:
                continue
            _check_xy(Xb, yb, names)
            m = Moments.of(Xb, np.zeros(yb.size, np.int64), 1)
            total = m if total is None else total + m
            labels.append(yb.astype(np.int16))
        if total is None:
            raise ClassifierError("no labelled training samples (empty recording or no label covers it)")
        y = np.concatenate(labels)
        counts = class_counts(y, len(names))
        empty = [names[c] for c in range(len(names)) if counts[c] == 0]
        if empty:
            raise ClassifierError(f"no training samples for class(es) {empty}")
        mean = total.means[0]
        scale = np.sqrt(total.variances()[0])
        scale[scale <= 0] = 1.0
        d = mean.size
        if pca and not 0 < pca <= d:
            raise ClassifierError(f"pca must be 1..{d} components, got {pca}")
        comps = _principal_axes(total.scatter[0] / np.outer(scale, scale), pca) if pca else np.zeros((d, 0))
        keep = None
        if max_reference and max_reference < y.size:
            keep = balanced_subsample(y, len(names), max_reference, np.random.default_rng(seed))
            y = y[keep]
        if y.size < k:
            raise ClassifierError(f"k = {k} but only {y.size} reference samples")
        rows, start = [], 0
        for Xb, yb in blocks():
            n = len(yb)
            sel = np.asarray(Xb, dtype=np.float64)
            if keep is not None:
                lo, hi = np.searchsorted(keep, [start, start + n])
                sel = sel[keep[lo:hi] - start]
            Z = sel - mean
            Z /= scale
            rows.append((Z @ comps if pca else Z).astype(np.float32))
            start += n
        if start != counts.sum():
            raise ClassifierError(f"training blocks gave {start} rows the second time, {counts.sum()} the first")
        return cls(tuple(names), np.ascontiguousarray(np.concatenate(rows)), y.astype(np.int16), mean,
                   scale, comps, k, weights, algorithm, precision, counts)

    @property
    def dim(self) -> int:
        return int(self.mean.size)

    def transform(self, X: NDArray[np.floating]) -> NDArray[np.float64]:
        """Raw features -> the standardised (projected) space of the references."""
        X = np.asarray(X)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ClassifierError(f"features of shape {X.shape} for a model of {self.dim} features")
        Z = (X - self.mean) / self.scale
        return Z @ self.components if self.components.shape[1] else Z

    def resolved_algorithm(self) -> Literal["brute", "kdtree"]:
        if self.algorithm != "auto":
            return self.algorithm
        return "kdtree" if self.reference.shape[1] <= KDTREE_MAX_DIM else "brute"

    def kneighbors(self, Z: NDArray[np.floating], k: int | None = None
                   ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Distances (N, k) ascending and reference indices (N, k) in the model space."""
        k = k or self.k
        if self.resolved_algorithm() == "kdtree":
            d, i = self.search_tree().query(np.asarray(Z, dtype=np.float64), k=k, workers=-1)
            return d.reshape(-1, k), i.reshape(-1, k).astype(np.int64)
        return brute_kneighbors(self.reference, Z, k, self.precision)

    def search_tree(self) -> Any:
        """The ``cKDTree`` over the references: built on the first call, then reused.

        Call it ahead of time (as :class:`~lmaps.sensing.stream.AudioStream` does) to keep
        the build out of the first prediction.
        """
        if self._tree is None:
            from scipy.spatial import cKDTree

            object.__setattr__(self, "_tree", cKDTree(self.reference.astype(np.float64)))
        return self._tree

    def predict(self, X: NDArray[np.floating], *, reject_distance: float = 0.0
                ) -> tuple[NDArray[np.int16], NDArray[np.float32]]:
        """Class index per row (-1 where rejected) and the winning vote share."""
        Z = self.transform(X)
        if Z.shape[0] == 0:
            return np.zeros(0, np.int16), np.zeros(0, np.float32)
        d, idx = self.kneighbors(Z)
        votes_for = self.ref_codes[idx].astype(np.int64)
        K, n = len(self.names), Z.shape[0]
        if self.weights == "uniform" or self.k == 1:
            w = np.ones_like(d)
        else:
            with np.errstate(divide="ignore"):
                w = 1.0 / d
            inf = np.isinf(w)
            rows = inf.any(axis=1)
            w[rows] = inf[rows]
        tally = np.zeros((n, K))
        np.add.at(tally, (np.repeat(np.arange(n), self.k), votes_for.ravel()), w.ravel())
        best = np.argmax(tally, axis=1)
        score = tally[np.arange(n), best] / tally.sum(axis=1)
        codes = best.astype(np.int16)
        if reject_distance > 0:
            codes[d[:, 0] > reject_distance] = -1
        return codes, score.astype(np.float32)


def brute_kneighbors(R: NDArray[np.floating], Q: NDArray[np.floating], k: int,
                     precision: Precision = "float32", block_bytes: int = 1 << 24
                     ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Exact k nearest references by blocked GEMM: distances (N, k) and indices (N, k)."""
    dt: type[np.floating[Any]] = np.float32 if precision == "float32" else np.float64
    Rm: NDArray[np.floating[Any]] = np.ascontiguousarray(R, dtype=dt)
    Qm: NDArray[np.floating[Any]] = np.asarray(Q, dtype=dt)
    m, n = Rm.shape[0], Qm.shape[0]
    if m == 0:
        raise ClassifierError("the model has no reference samples")
    k = min(k, m)
    r2 = np.einsum("ij,ij->i", Rm, Rm)
    Rt = np.ascontiguousarray((-2 * Rm).T)
    block = max(16, block_bytes // (m * Rm.itemsize))
    dist = np.empty((n, k))
    index = np.empty((n, k), np.int64)
    for s in range(0, n, block):
        q = Qm[s:s + block]
        g: NDArray[np.floating[Any]] = q @ Rt
        g += r2
        if k == 1:
            i = np.argmin(g, axis=1)[:, None]
        else:
            i = np.argpartition(g, k - 1, axis=1)[:, :k]
        part = np.take_along_axis(g, i, axis=1).astype(np.float64)
        part += np.einsum("ij,ij->i", q, q).astype(np.float64)[:, None]
        if k > 1:
            o = np.argsort(part, axis=1, kind="stable")
            i, part = np.take_along_axis(i, o, axis=1), np.take_along_axis(part, o, axis=1)
        dist[s:s + block] = np.sqrt(np.maximum(part, 0.0))
        index[s:s + block] = i
    return dist, index
