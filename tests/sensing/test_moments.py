"""Training in blocks: the moments merged over any split are the one-shot estimates, and the
models trained on blocks (a long recording's) are the models trained on everything at once."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.formats.session_blocks import force_stream
from lmaps.sensing.bayes import GaussianBayes
from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier
from lmaps.sensing.features import AudioFeatureConfig, ForceFeatureConfig, ForceStream
from lmaps.sensing.knn import KNearest, balanced_subsample
from lmaps.sensing.moments import Moments
from lmaps.types import AudioLog, ForceLog

from .signals import AUDIO_CLASSES, FORCE_CLASSES, audio_signal, force_signal, segments

sk_decomposition = pytest.importorskip("sklearn.decomposition")


def _data(n: int, d: int, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = rng.integers(0, k, n).astype(np.int16)
    X = rng.normal(size=(k, d))[y] * 5 + rng.normal(size=(n, d)) * rng.uniform(0.1, 3.0, d) + 1e3
    return X, y


def _splits(n: int, cuts: list[int]) -> list[slice]:
    edges = [0, *sorted({c % (n + 1) for c in cuts}), n]
    return [slice(a, b) for a, b in itertools.pairwise(edges)]


def test_one_block_gives_numpys_estimates_bit_for_bit() -> None:
    X, y = _data(500, 4, 3, 0)
    m = Moments.of(X, y, 3)
    for c in range(3):
        xk = X[y == c]
        assert np.array_equal(m.means[c], xk.mean(axis=0))
        assert np.array_equal(m.variances()[c], xk.var(axis=0))
        np.testing.assert_allclose(m.scatter[c] / xk.shape[0], np.cov(xk.T, bias=True), rtol=1e-12)
    assert m.counts.tolist() == np.bincount(y, minlength=3).tolist()


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 300), d=st.integers(1, 5), k=st.integers(1, 4),
       cuts=st.lists(st.integers(0, 400), max_size=6), seed=st.integers(0, 10**6))
def test_merged_blocks_are_the_one_shot_moments(n: int, d: int, k: int, cuts: list[int], seed: int) -> None:
    X, y = _data(n, d, k, seed)
    whole = Moments.of(X, y, k)
    merged = Moments.zeros(k, d)
    for s in _splits(n, cuts):
        merged = merged + Moments.of(X[s], y[s], k)
    assert merged.counts.tolist() == whole.counts.tolist()
    np.testing.assert_allclose(merged.means, whole.means, rtol=1e-12)
    # the scatter relative to its own scale (the data sit at 1e3 from the origin: a naive
    # sum of squares would lose ~6 of the 16 digits here)
    tol = 1e-10 * max(1.0, float(np.abs(whole.scatter).max()))
    np.testing.assert_allclose(merged.scatter, whole.scatter, atol=tol)
    pooled = merged.pooled()
    assert pooled.counts[0] == n
    np.testing.assert_allclose(pooled.means[0], X.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(pooled.variances()[0], X.var(axis=0), rtol=1e-9, atol=1e-12)


def test_gaussian_bayes_from_block_moments_is_the_fit() -> None:
    X, y = _data(3000, 3, 3, 1)
    names = ("a", "b", "c")
    for cov in ("full", "diag"):
        one = GaussianBayes.fit(X, y, names=names, covariance=cov)  # type: ignore[arg-type]
        m = Moments.zeros(3, 3)
        for s in _splits(3000, [17, 900, 901, 2500]):
            m = m + Moments.of(X[s], y[s], 3)
        blocks = GaussianBayes.from_moments(m, names=names, covariance=cov)  # type: ignore[arg-type]
        np.testing.assert_allclose(blocks.means, one.means, rtol=1e-12)
        np.testing.assert_allclose(blocks.cov, one.cov, rtol=1e-9)
        assert np.array_equal(blocks.predict(X)[0], one.predict(X)[0])


def _blocks(X: np.ndarray, y: np.ndarray, cuts: list[int]):  # type: ignore[no-untyped-def]
    def gen() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for s in _splits(y.size, cuts):
            yield X[s], y[s]
    return gen


@pytest.mark.parametrize("pca", [0, 3])
def test_knn_fit_in_blocks_keeps_the_same_references(pca: int) -> None:
    X, y = _data(4000, 6, 3, 2)
    names = ("a", "b", "c")
    one = KNearest.fit(X, y, names=names, max_reference=700, seed=4, pca=pca)
    blocks = KNearest.fit_blocks(_blocks(X, y, [1, 999, 2000, 3999]), names=names, max_reference=700,
                                 seed=4, pca=pca)
    keep = balanced_subsample(y, 3, 700, np.random.default_rng(4))
    assert np.array_equal(blocks.ref_codes, y[keep])
    assert np.array_equal(one.ref_codes, blocks.ref_codes)
    np.testing.assert_allclose(blocks.reference, one.reference, rtol=1e-5, atol=1e-5)
    assert blocks.train_counts is not None and blocks.train_counts.tolist() == np.bincount(y).tolist()
    assert np.array_equal(blocks.predict(X)[0], one.predict(X)[0])


def test_principal_axes_are_sklearns_up_to_sign() -> None:
    X, _ = _data(2000, 6, 2, 3)
    m = KNearest.fit(X, np.zeros(2000, np.int16), names=("a",), pca=4)
    Z = (X - X.mean(axis=0)) / X.std(axis=0)
    ref = sk_decomposition.PCA(n_components=4, svd_solver="full").fit(Z).components_.T
    np.testing.assert_allclose(np.abs(m.components), np.abs(ref), atol=1e-8)
    big = np.argmax(np.abs(m.components), axis=0)
    assert (m.components[big, np.arange(4)] > 0).all()  # the sign rule


def test_blocks_that_change_between_passes_are_refused() -> None:
    X, y = _data(100, 2, 2, 4)
    calls = iter([[(X, y)], [(X[:50], y[:50])]])
    with pytest.raises(Exception, match="second time"):
        KNearest.fit_blocks(lambda: next(calls), names=("a", "b"))


def _force_blocks(log: ForceLog, size: int) -> ForceStream:
    def gen() -> Iterator[ForceLog]:
        for i in range(0, log.t_ns.size, size):
            yield ForceLog(log.t_ns[i:i + size], log.force[i:i + size], log.torque[i:i + size])
    return ForceStream(log.t_ns.size, int(log.t_ns[-1]), gen)


def test_force_classifier_trained_on_a_stream_is_the_one_trained_on_the_log() -> None:
    logs, truths = [], []
    for i in range(2):
        tr = segments(FORCE_CLASSES, 8, 0.5, i)
        logs.append(force_signal(tr, i))
        truths.append(tr)
    cfg = ForceFeatureConfig(0.1, ("force", "axes"))
    one, s1 = ForceClassifier.train(logs, truths, config=cfg)
    streamed, s2 = ForceClassifier.train([_force_blocks(lg, 777) for lg in logs], truths, config=cfg)
    assert s1 == s2 and s1.used > 0
    np.testing.assert_allclose(streamed.model.means, one.model.means, rtol=1e-10)
    np.testing.assert_allclose(streamed.model.cov, one.model.cov, rtol=1e-8)
    assert np.array_equal(streamed.model.counts, one.model.counts)


def test_audio_classifier_trained_on_blocks_is_the_one_trained_on_the_log() -> None:
    tr = segments(AUDIO_CLASSES, 4, 0.25, 10)
    log = audio_signal(tr, 0)

    class Track:  # an AudioBlocks read in uneven blocks
        sample_rate, t0_ns, n_samples = log.sample_rate, log.t0_ns, int(log.samples.size)

        def blocks(self) -> Iterator[np.ndarray]:
            for a, b in zip([0, 1000, 50_000], [1000, 50_000, self.n_samples], strict=True):
                yield log.samples[a:b]

    cfg = AudioFeatureConfig()
    one, s1 = AudioClassifier.train([log], [tr], config=cfg, max_reference=300, seed=1)
    blocks, s2 = AudioClassifier.train([Track()], [tr], config=cfg, max_reference=300, seed=1)
    assert s1 == s2
    assert np.array_equal(one.model.ref_codes, blocks.model.ref_codes)
    np.testing.assert_allclose(blocks.model.reference, one.model.reference, rtol=1e-5, atol=1e-5)
    assert isinstance(log, AudioLog)


def test_a_session_force_stream_reads_blocks_and_its_last_time(tmp_path: Path) -> None:
    tr = segments(FORCE_CLASSES, 3, 0.5, 2)
    log = force_signal(tr, 2)
    write_session(tmp_path / "s.h5", Session(force=log), Provenance("test"))
    s = force_stream(tmp_path / "s.h5", block=1000)
    assert s is not None and s.n_samples == log.t_ns.size and s.t_end_ns == int(log.t_ns[-1])
    got = list(s.blocks())
    assert [b.t_ns.size for b in got][:-1] == [1000] * (len(got) - 1)
    assert np.array_equal(np.concatenate([b.force for b in got]), log.force)
    again = list(s.blocks())  # from the start again
    assert again[0].t_ns[0] == log.t_ns[0] and len(again) == len(got)
    assert force_stream(tmp_path / "s.h5") is not None
    write_session(tmp_path / "a.h5", Session(audio=audio_signal(segments(AUDIO_CLASSES, 1, 0.25, 1))),
                  Provenance("test"))
    assert force_stream(tmp_path / "a.h5") is None
