"""The audio classifier's HMM: its emission measured on rows its model never saw, smoothing
that equals the whole track's block by block (apply and the TCP stream's filter), refusals."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.labels_file import write_intervals_csv
from lmaps.formats.model_file import read_model
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, read_session, write_session
from lmaps.formats.timeline_file import read_timeline
from lmaps.sensing.emission import BLOCK_S, emission_likelihoods, held_out_confusion
from lmaps.sensing.features import Features
from lmaps.sensing.timeline import Intervals

from .signals import AUDIO_CLASSES, audio_signal, segments

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()


def _rows(t_s: np.ndarray, y: np.ndarray) -> Features:
    """One block of 1-D features whose value is unique per row (a row's identity)."""
    t = (t_s * 1e9).astype(np.int64)
    v = np.arange(t.size, dtype=np.float64)[:, None] + 1000 * t_s[:, None]
    ok = np.ones(t.size, bool)
    return Features(t, t, t, v, ok, ~ok, ("x",))


@pytest.mark.parametrize("n_logs", [1, 3])
def test_the_emission_counts_only_rows_the_model_was_not_fitted_to(n_logs: int) -> None:
    # the "model" answers class 0 for a row it was fitted to and the true class otherwise:
    # any leak of a held-out row into its own fit shows as an answer 0 off the diagonal
    rng = np.random.default_rng(3)
    k, n = 3, 400
    logs, truths = [], []
    for _ in range(n_logs):
        t_s = np.sort(rng.uniform(0, 4 * BLOCK_S, n))
        y = rng.integers(0, k, n).astype(np.int16)
        logs.append((t_s, y))
        truths.append(Intervals(np.zeros(1, np.int64), np.ones(1, np.int64), np.zeros(1, np.int16), ("c",)))
    truth_of = {id(tr): lg for tr, lg in zip(truths, logs, strict=True)}

    def fit(blocks):  # type: ignore[no-untyped-def]
        seen = {float(v) for X, _ in blocks() for v in X[:, 0]}
        answer = {float(v): int(c) for (t_s, y) in logs for v, c in zip(_rows(t_s, y).values[:, 0], y, strict=True)}
        return lambda X: np.array([0 if float(v) in seen else answer[float(v)] for v in X[:, 0]], np.int16)

    conf = held_out_confusion(
        lambda log: [_rows(*log)], lambda f, tr: truth_of[id(tr)][1].copy(), logs, truths, k, fit
    )
    counts = np.zeros((k, k))
    for _, y in logs:
        np.add.at(counts, (y, y), 1)
    want = (counts + 1) / (counts + 1).sum(axis=1, keepdims=True)  # all held out: the diagonal, plus one
    np.testing.assert_allclose(conf, want)


def test_emission_likelihoods_are_no_evidence_where_there_is_no_answer() -> None:
    c = np.array([[0.9, 0.1], [0.2, 0.8]])
    e = emission_likelihoods(c, np.array([0, 1, -1, 1]), np.array([True, True, True, False]))
    np.testing.assert_allclose(e[:2], [[0.9, 0.2], [0.1, 0.8]])
    assert np.isnan(e[2:]).all()


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("asmooth")
    for i in range(3):
        a = segments(AUDIO_CLASSES, 8, 0.6, 40 + i)
        write_session(d / f"s{i}.h5", Session(audio=audio_signal(a, 40 + i)), Provenance("test"))
        write_intervals_csv(d / f"a{i}.csv", a)
    argv = ["classify", "audio", "train", str(d / "s0.h5"), str(d / "s1.h5"), "--labels", str(d / "a0.csv"),
            "--labels", str(d / "a1.csv"), "-o", str(d / "m.h5")]
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    return d


def test_the_model_file_holds_a_chain_and_an_emission_of_probabilities(data: Path) -> None:
    clf = read_model(data / "m.h5", "audio").classifier
    assert clf.chain is not None and clf.emission is not None
    assert clf.emission.shape == (4, 4) and np.allclose(clf.emission.sum(axis=1), 1.0)
    assert np.all(np.diag(clf.emission) > 0.5)  # the tones are told apart on the held-out recording


@pytest.mark.parametrize("mode", ["forward", "forward-backward"])
def test_audio_apply_smooths_as_the_classifier_does(data: Path, tmp_path: Path, mode: str) -> None:
    out = tmp_path / "t.h5"
    r = runner.invoke(app, ["classify", "audio", "apply", str(data / "m.h5"), str(data / "s2.h5"), "-o", str(out),
                            "--smooth", mode])
    assert r.exit_code == 0, r.output
    got = read_timeline(out).timeline
    clf = read_model(data / "m.h5", "audio").classifier
    log = read_session(data / "s2.h5").audio
    want = clf.classify(log, mode)
    np.testing.assert_array_equal(got.codes, want.codes)
    plain = clf.classify(log)
    assert got.codes.size == plain.codes.size and np.all(got.score <= 1.0)


def test_the_stream_filter_equals_the_whole_track_filtered_forward(data: Path) -> None:
    from lmaps.sensing.stream import AudioStream

    clf = read_model(data / "m.h5", "audio").classifier
    log = read_session(data / "s2.h5").audio
    stream = AudioStream(clf, log.sample_rate, int(log.t0_ns), "forward")
    samples = np.asarray(log.samples, np.float32)
    parts = [stream.feed(samples[i : i + 777]) for i in range(0, samples.size, 777)]
    got = np.concatenate([p.codes for p in parts])
    want = clf.classify(log, "forward")
    np.testing.assert_array_equal(got, want.codes[: got.size])
    np.testing.assert_allclose(np.concatenate([p.score for p in parts]), want.score[: got.size], rtol=1e-5)
    with pytest.raises(Exception, match="forward only"):
        AudioStream(clf, log.sample_rate, 0, "forward-backward")


def test_smoothing_is_refused_for_an_audio_model_without_a_chain(data: Path, tmp_path: Path) -> None:
    old = tmp_path / "old.h5"
    old.write_bytes((data / "m.h5").read_bytes())
    with h5py.File(old, "a") as f:
        del f["knn/chain_rates"], f["knn/emission"]
    out = tmp_path / "t.h5"
    r = runner.invoke(app, ["classify", "audio", "apply", str(old), str(data / "s2.h5"), "-o", str(out),
                            "--smooth", "forward"])
    assert r.exit_code == 2 and "retrain it" in r.output and len(r.output.strip().splitlines()) == 1
    assert not out.exists()
    r = runner.invoke(app, ["classify", "audio", "stream", str(data / "m.h5"), "--file", str(data / "s2.h5"),
                            "--smooth", "forward-backward", "--port", "0"])
    assert r.exit_code == 2 and "forward only" in r.output
