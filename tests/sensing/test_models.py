"""Gaussian Bayes and k-NN against scikit-learn and hand-computed densities."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from lmaps.errors import ClassifierError
from lmaps.sensing.bayes import GaussianBayes
from lmaps.sensing.knn import KNearest, balanced_subsample, brute_kneighbors

sk_nb = pytest.importorskip("sklearn.naive_bayes")
sk_nn = pytest.importorskip("sklearn.neighbors")


def _blobs(n: int, d: int, k: int, seed: int, spread: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 3, (k, d))
    y = rng.integers(0, k, n)
    X = centres[y] + spread * rng.normal(size=(n, d)) * rng.uniform(0.3, 2.0, d)
    return X, y.astype(np.int16)


def test_diagonal_bayes_is_gaussian_nb() -> None:
    X, y = _blobs(3000, 4, 3, 0, spread=2.0)
    names = ("a", "b", "c")
    m = GaussianBayes.fit(X[:2000], y[:2000], names=names, covariance="diag")
    ref = sk_nb.GaussianNB().fit(X[:2000], y[:2000])
    np.testing.assert_allclose(m.means, ref.theta_)
    np.testing.assert_allclose(m.cov, ref.var_)
    np.testing.assert_allclose(m.posteriors(X[2000:]), ref.predict_proba(X[2000:]), atol=1e-10)
    pred, _ = m.predict(X[2000:])
    assert np.array_equal(pred, ref.predict(X[2000:]))


def test_full_bayes_posterior_is_the_hand_computed_one() -> None:
    X, y = _blobs(600, 3, 2, 1)
    m = GaussianBayes.fit(X, y, names=("a", "b"), covariance="full", var_smoothing=0.0)
    q = X[:20]
    dens = []
    for k in range(2):
        xk = X[y == k]
        np.testing.assert_allclose(m.cov[k], np.cov(xk.T, bias=True))
        dens.append((xk.shape[0] / 600) * multivariate_normal(xk.mean(0), np.cov(xk.T, bias=True)).pdf(q))
    post = np.stack(dens, axis=1)
    post /= post.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(m.posteriors(q), post, rtol=1e-9)


def test_given_priors_move_the_decision_boundary() -> None:
    # two 1-D classes with unit variance at 0 and 2: with priors p0, p1 the boundary is
    # x* = 1 + ln(p0 / p1) / 2
    rng = np.random.default_rng(2)
    base = rng.standard_normal(20000)
    base = (base - base.mean()) / base.std()
    X = np.r_[base, base + 2.0][:, None]
    y = np.r_[np.zeros(20000), np.ones(20000)].astype(np.int16)
    m = GaussianBayes.fit(X, y, names=("lo", "hi"), priors={"lo": 0.8, "hi": 0.2}, var_smoothing=0)
    x_star = 1 + np.log(4.0) / 2
    pred, _ = m.predict(np.array([[x_star - 1e-6], [x_star + 1e-6]]))
    assert pred.tolist() == [0, 1]


def test_reject_option_gives_unknown_below_the_threshold() -> None:
    X = np.r_[np.zeros(50), np.ones(50) * 2][:, None] + np.random.default_rng(3).normal(0, 0.5, (100, 1))
    y = np.r_[np.zeros(50), np.ones(50)].astype(np.int16)
    m = GaussianBayes.fit(X, y, names=("a", "b"))
    codes, score = m.predict(np.array([[0.0], [1.0], [2.0]]), reject_below=0.9)
    assert codes[1] == -1 and codes[0] == 0 and codes[2] == 1
    assert 0.4 < score[1] < 0.6


def test_too_few_samples_for_a_covariance_is_a_clear_error() -> None:
    X, y = _blobs(100, 3, 2, 4)
    y[:] = 0
    y[:3] = 1  # 3 samples for a 3-D full covariance (needs 4)
    with pytest.raises(ClassifierError, match=r"too few samples.*full.*b \(3\)"):
        GaussianBayes.fit(X, y, names=("a", "b"))
    GaussianBayes.fit(X, y, names=("a", "b"), covariance="diag")  # 3 >= 2 is enough
    with pytest.raises(ClassifierError, match="no labelled training samples"):
        GaussianBayes.fit(X[:0], y[:0], names=("a", "b"))
    with pytest.raises(ClassifierError, match="NaN"):
        GaussianBayes.fit(np.full((10, 3), np.nan), y[:10], names=("a", "b"))


@pytest.mark.parametrize(("k", "weights"), [(1, "distance"), (5, "distance"), (7, "uniform")])
def test_knn_agrees_exactly_with_scikit_learn(k: int, weights: str) -> None:
    X, y = _blobs(3000, 20, 4, 5, spread=3.0)
    names = ("a", "b", "c", "d")
    m = KNearest.fit(X[:2000], y[:2000], names=names, k=k, weights=weights,  # type: ignore[arg-type]
                     algorithm="brute", precision="float64")
    Z_train = (X[:2000] - m.mean) / m.scale
    ref = sk_nn.KNeighborsClassifier(n_neighbors=k, weights=weights, algorithm="brute").fit(
        Z_train, y[:2000])
    pred, _ = m.predict(X[2000:])
    assert np.array_equal(pred, ref.predict(m.transform(X[2000:])))


def test_exact_searches_agree() -> None:
    X, _ = _blobs(4000, 6, 3, 6)
    Q = np.random.default_rng(7).normal(size=(500, 6))
    R = X.astype(np.float32)
    d64, i64 = brute_kneighbors(R, Q, 3, "float64")
    d32, i32 = brute_kneighbors(R, Q, 3, "float32")
    from scipy.spatial import cKDTree

    dk, ik = cKDTree(R.astype(np.float64)).query(Q, k=3)
    np.testing.assert_allclose(d64, dk, rtol=1e-9)
    assert np.array_equal(i64, ik)
    assert (i32 == i64).mean() > 0.99
    np.testing.assert_allclose(d32, d64, rtol=1e-4, atol=1e-4)


def test_pca_with_all_components_keeps_the_neighbours() -> None:
    X, y = _blobs(1500, 8, 3, 8)
    a = KNearest.fit(X[:1000], y[:1000], names=("a", "b", "c"), precision="float64")
    b = KNearest.fit(X[:1000], y[:1000], names=("a", "b", "c"), pca=8, precision="float64")
    assert np.array_equal(a.predict(X[1000:])[0], b.predict(X[1000:])[0])
    c = KNearest.fit(X[:1000], y[:1000], names=("a", "b", "c"), pca=2)
    assert c.reference.shape == (1000, 2)


def test_balanced_subsample_water_fills() -> None:
    y = np.r_[np.zeros(1000), np.ones(50), np.full(500, 2)].astype(np.int16)
    idx = balanced_subsample(y, 3, 600, np.random.default_rng(0))
    counts = np.bincount(y[idx], minlength=3)
    assert counts.tolist() == [275, 50, 275]
    assert np.unique(idx).size == idx.size
    m = KNearest.fit(np.random.default_rng(1).normal(size=(1550, 3)), y, names=("a", "b", "c"),
                     max_reference=600)
    assert m.reference.shape[0] == 600 and m.train_counts is not None
    assert m.train_counts.tolist() == [1000, 50, 500]


def test_knn_reject_distance_and_bad_input() -> None:
    X = np.r_[np.zeros((10, 2)), np.ones((10, 2))]
    y = np.r_[np.zeros(10), np.ones(10)].astype(np.int16)
    m = KNearest.fit(X + np.random.default_rng(0).normal(0, 0.01, X.shape), y, names=("a", "b"))
    codes, _ = m.predict(np.array([[0.0, 0.0], [50.0, 50.0]]), reject_distance=5.0)
    assert codes.tolist() == [0, -1]
    with pytest.raises(ClassifierError, match="no training samples for class"):
        KNearest.fit(X, np.zeros(20, np.int16), names=("a", "b"))
    with pytest.raises(ClassifierError, match="features of shape"):
        m.predict(np.zeros((3, 5)))


def test_kdtree_is_built_once_and_reused_across_predicts(monkeypatch: pytest.MonkeyPatch) -> None:
    import scipy.spatial

    from lmaps.sensing.classifiers import AudioClassifier
    from lmaps.sensing.features import AudioFeatureConfig
    from lmaps.sensing.stream import AudioStream

    built: list[int] = []
    real = scipy.spatial.cKDTree

    class Counting(real):  # type: ignore[misc, valid-type]
        def __init__(self, data: np.ndarray, *args: object, **kw: object) -> None:
            built.append(len(data))
            super().__init__(data, *args, **kw)

    monkeypatch.setattr(scipy.spatial, "cKDTree", Counting)
    X, y = _blobs(2000, 32, 4, 9)
    m = KNearest.fit(X, y, names=("a", "b", "c", "d"), pca=8, algorithm="kdtree", k=3)
    stream = AudioStream(AudioClassifier(AudioFeatureConfig(), m), 44100)
    assert built == [2000]  # built when the stream starts, before the first block
    rng = np.random.default_rng(10)
    for _ in range(20):
        stream.feed(rng.normal(0, 0.1, 512).astype(np.float32))
    Q = rng.normal(size=(300, 32))
    m.predict(Q)
    assert built == [2000]  # 20 blocks and one more predict: still the one tree
    # the cached tree finds the true neighbours (oracle: float64 brute force on the references)
    d_tree, i_tree = m.kneighbors(m.transform(Q))
    d_ref, i_ref = brute_kneighbors(m.reference, m.transform(Q), 3, "float64")
    assert np.array_equal(i_tree, i_ref)
    np.testing.assert_allclose(d_tree, d_ref, rtol=1e-9)
    assert "_tree" not in repr(m) and "cKDTree" not in repr(m)


def test_cached_tree_stays_out_of_the_model_file(tmp_path: object) -> None:
    from pathlib import Path

    import h5py

    from lmaps.formats.model_file import read_model, write_model
    from lmaps.formats.provenance import Provenance
    from lmaps.sensing.classifiers import AudioClassifier
    from lmaps.sensing.features import AudioFeatureConfig

    X, y = _blobs(500, 32, 2, 11)
    m = KNearest.fit(X, y, names=("a", "b"), pca=4, algorithm="kdtree")
    before, _ = m.predict(X)  # builds the tree
    path = Path(str(tmp_path)) / "m.h5"
    write_model(path, AudioClassifier(AudioFeatureConfig(), m), Provenance("test"))
    with h5py.File(path) as f:
        assert sorted(f["knn"].keys()) == ["components", "mean", "ref_codes", "reference", "scale",
                                           "train_counts"]
    back = read_model(path, "audio").classifier.model
    assert back._tree is None  # type: ignore[union-attr]
    assert np.array_equal(back.predict(X)[0], before)


def test_float64_precision_is_exact_for_the_float32_references() -> None:
    """The references are stored in float32 whatever the precision (the docstring says so):
    float64 arithmetic gives the exact distances to those rounded references."""
    X, y = _blobs(1000, 20, 3, 12)
    m = KNearest.fit(X, y, names=("a", "b", "c"), algorithm="brute", precision="float64")
    assert m.reference.dtype == np.float32
    Z = m.transform(np.random.default_rng(13).normal(size=(200, 20)))
    d, i = m.kneighbors(Z)
    R = m.reference.astype(np.float64)
    exact = np.sqrt(((Z[:, None, :] - R[None, :, :]) ** 2).sum(axis=2))  # slow, obviously right
    assert np.array_equal(i[:, 0], exact.argmin(axis=1))
    np.testing.assert_allclose(d[:, 0], exact.min(axis=1), rtol=1e-12)


def test_posterior_reject_cannot_flag_outliers_but_the_mahalanobis_reject_does() -> None:
    rng = np.random.default_rng(14)
    X = np.r_[rng.normal([0, 0], [1, 0.5], (4000, 2)), rng.normal([5, 3], [0.5, 1], (4000, 2))]
    y = np.r_[np.zeros(4000), np.ones(4000)].astype(np.int16)
    m = GaussianBayes.fit(X, y, names=("a", "b"), var_smoothing=0)
    far = np.array([[-200.0, 150.0], [80.0, -90.0]])  # hundreds of sigma from both classes
    codes, score = m.predict(far, reject_below=0.99)
    assert np.all(codes >= 0) and np.all(score > 0.99)  # the limitation: posterior ~1 far away
    codes, _ = m.predict(far, reject_sigma=4.0)
    assert codes.tolist() == [-1, -1]
    # fresh samples of a class are rejected at the chi-square tail rate P(chi2_2 > k^2)
    from scipy.stats import chi2

    fresh = rng.normal([0, 0], [1, 0.5], (200000, 2))
    for k in (2.0, 3.0):
        codes, _ = m.predict(fresh, reject_sigma=k)
        p = chi2.sf(k * k, df=2)  # the nearer class b only lowers the rate negligibly
        rate = float((codes == -1).mean())
        assert abs(rate - p) < 5 * np.sqrt(p * (1 - p) / fresh.shape[0]) + 2e-3, (k, rate, p)
    # the distance itself, by hand: c^T Sigma^-1 c for each class
    q = np.array([2.0, 1.0])
    d2 = m.mahalanobis_sq(q[None, :])[0]
    for k in range(2):
        c = q - m.means[k]
        assert d2[k] == pytest.approx(c @ np.linalg.inv(m.cov[k]) @ c, rel=1e-10)
    # reject_sigma = 0 changes nothing
    assert np.array_equal(m.predict(fresh[:1000])[0], m.predict(fresh[:1000], reject_sigma=0)[0])


def test_knn_subsample_keeps_the_rows_standardised_over_every_sample() -> None:
    """Only the kept rows are standardised (no copy of every frame), with the mean and scale
    of all of them: the references are those of standardising everything, then subsampling."""
    from lmaps.sensing.knn import KNearest, balanced_subsample

    rng = np.random.default_rng(2)
    X = rng.normal(3.0, [1.0, 5.0, 0.1], size=(5000, 3))
    y = rng.integers(0, 3, 5000).astype(np.int16)
    m = KNearest.fit(X, y, names=("a", "b", "c"), max_reference=600, seed=9)
    keep = balanced_subsample(y, 3, 600, np.random.default_rng(9))
    expected = ((X - X.mean(axis=0)) / X.std(axis=0))[keep]
    np.testing.assert_array_equal(m.reference, expected.astype(np.float32))
    np.testing.assert_array_equal(m.ref_codes, y[keep])
