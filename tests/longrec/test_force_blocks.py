"""The force classifier over a session read in blocks (issue 21): the features of a stream
read in blocks are those of the whole stream bit for bit (the mean summed as numpy sums it,
the cumulative sums and the window carried across block edges), and ``classify force apply``
writes the timeline of the one-shot path (the same arrays, dtypes and attributes), on
synthetic streams in tiny blocks and on the sample_data sessions."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lmaps.errors import FormatError, InputError
from lmaps.formats.model_file import read_model
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, read_session, write_session
from lmaps.formats.timeline_file import read_timeline, write_timeline
from lmaps.sensing.classifiers import ForceClassifier
from lmaps.sensing.features import (
    Features,
    ForceFeatureConfig,
    concat_features,
    force_features,
    iter_force_features,
)
from lmaps.sensing.timeline import Intervals
from lmaps.types import ForceLog, PoseLog
from lmaps.workflow import classify_apply
from lmaps.workflow.classify import ApplyOptions, TrainOptions, apply_classifier, train_classifier

from .common import assert_same_datasets

# exhaustive block-wise == one-shot sweeps; the default suite runs the block-wise paths
# through every step and the sample-data regression (tests/workflow)
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_data"
SETS = [("force",), ("force", "torque"), ("axes",), ("torque", "axes", "force")]


def stream(n: int, seed: int = 0) -> ForceLog:
    """A force stream at a varying rate (1-40 ms), with repeated time stamps and gaps longer
    than the window, and an offset so that centring matters."""
    rng = np.random.default_rng(seed)
    dt = rng.integers(1_000_000, 40_000_000, n)
    dt[rng.random(n) < 0.05] = 0
    dt[rng.random(n) < 0.01] = 500_000_000
    t = (1_700_000_000_000_000_000 + np.cumsum(dt)).astype(np.int64)
    return ForceLog(t, rng.normal(size=(n, 3)) * 5.0 + 30.0, rng.normal(size=(n, 3)) * 0.2)


def in_blocks(log: ForceLog, size: int) -> Callable[[], Iterator[ForceLog]]:
    def blocks() -> Iterator[ForceLog]:
        for i in range(0, log.t_ns.size, size):
            yield ForceLog(log.t_ns[i:i + size], log.force[i:i + size], log.torque[i:i + size])
    return blocks


def assert_same_features(a: Features, b: Features) -> None:
    for name in ("t_ns", "t_from_ns", "t_to_ns", "values", "valid", "clipped"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    assert a.columns == b.columns


@pytest.mark.parametrize("sets", SETS)
@pytest.mark.parametrize("n", [1, 2, 3, 129, 3000])
def test_force_features_over_blocks_equal_the_whole_stream(sets: tuple[str, ...], n: int) -> None:
    log = stream(n, n)
    cfg = ForceFeatureConfig(0.1, sets)
    whole = force_features(log, cfg)
    for size in sorted({1, 2, 7, 128, 1000, n}):
        parts = list(iter_force_features(in_blocks(log, size), n, cfg))
        assert len(parts) == -(-n // size)
        assert_same_features(concat_features(parts), whole)


def test_the_mean_is_numpys_pairwise_sum_not_a_running_one() -> None:
    """A stream whose |F| a running sum would centre differently in the last bit: the
    block-wise features still equal the one-shot ones (long window: the centring matters)."""
    log = stream(20_000, 5)
    x = np.linalg.norm(log.force, axis=1)
    assert np.add.reduce(x) != np.cumsum(x)[-1]  # pairwise and running sums differ here
    cfg = ForceFeatureConfig(30.0)
    parts = list(iter_force_features(in_blocks(log, 333), 20_000, cfg))
    assert_same_features(concat_features(parts), force_features(log, cfg))


def test_empty_blocks_and_a_wrong_length() -> None:
    log = stream(50)

    def blocks() -> Iterator[ForceLog]:
        empty = ForceLog(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
        yield empty
        yield from in_blocks(log, 20)()
        yield empty

    parts = list(iter_force_features(blocks, 50))
    assert [len(p) for p in parts] == [20, 20, 10]
    assert_same_features(concat_features(parts), force_features(log))
    assert list(iter_force_features(lambda: iter(()), 0)) == []
    with pytest.raises(ValueError, match="more than the 49 samples announced"):
        list(iter_force_features(blocks, 49))
    with pytest.raises(ValueError, match="50 samples, 51 announced"):
        list(iter_force_features(blocks, 51))


def _model(tmp: Path, log: ForceLog) -> Path:
    """A three-class force model trained on thirds of the stream by time."""
    t0, t1 = int(log.t_ns[0]), int(log.t_ns[-1]) + 1
    edges = np.linspace(t0, t1, 4).astype(np.int64)
    truth = Intervals(edges[:-1], edges[1:], np.arange(3, dtype=np.int16), ("air", "bone", "dura"))
    log = ForceLog(log.t_ns, log.force + np.repeat([[0.0, 0, 0], [9, 0, 0], [30, 0, 0]],
                                                    -(-log.t_ns.size // 3), axis=0)[:log.t_ns.size],
                   log.torque)
    clf, _ = ForceClassifier.train([log], [truth], config=ForceFeatureConfig(0.1, ("force", "torque")))
    from lmaps.formats.model_file import write_model

    path = tmp / "m.h5"
    write_model(path, clf, Provenance("test"), training={"classes": list(clf.model.names)})
    return path


def _one_shot(model: Path, session: Path, out: Path, **reject: float) -> None:
    """The timeline of the path before issue 21: the whole stream featurised and classified."""
    clf = read_model(model, "force").classifier
    assert isinstance(clf, ForceClassifier)
    clf = replace(clf, **reject)
    tl = clf.classify(read_session(session, streams=("force",)).require("force"))
    write_timeline(out, tl, "force", Provenance("test"))


@pytest.mark.parametrize(("size", "reject"), [(7, {}), (64, {"reject_below": 0.9, "reject_sigma": 2.0}),
                                            (1 << 16, {"reject_sigma": 1.5})])
def test_apply_in_blocks_writes_the_one_shot_timeline(tmp_path: Path, size: int, reject: dict[str, float],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    log = stream(400, 1)
    session = tmp_path / "s.h5"
    write_session(session, Session(force=log), Provenance("test"))
    model = _model(tmp_path, log)
    monkeypatch.setattr(classify_apply, "FORCE_BLOCK_ROWS", size)
    out = tmp_path / "blocks.h5"
    res = apply_classifier(ApplyOptions("force", model, session, out, reject=reject.get("reject_below"),
                                        reject_sigma=reject.get("reject_sigma", 0.0)))
    _one_shot(model, session, tmp_path / "one.h5", **reject)
    assert_same_datasets(out, tmp_path / "one.h5")
    tl = read_timeline(tmp_path / "one.h5").timeline
    assert res.results == len(tl) == 400 and res.labels == tl.names
    assert res.counts == dict(zip(tl.names, np.bincount(tl.codes, minlength=4).tolist(), strict=True))
    assert sum(v > 0 for v in res.counts.values()) >= 3  # the classes are told apart
    assert read_timeline(out).provenance.parameters.get("reject_sigma") == reject.get("reject_sigma")


def test_apply_refuses_an_empty_or_missing_force_stream(tmp_path: Path) -> None:
    model = _model(tmp_path, stream(300))
    empty = tmp_path / "empty.h5"
    write_session(empty, Session(force=ForceLog(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))),
                  Provenance("test"))
    with pytest.raises(InputError, match="the force stream is empty"):
        apply_classifier(ApplyOptions("force", model, empty, tmp_path / "o.h5"))
    none = tmp_path / "none.h5"
    pose = PoseLog(np.arange(3, dtype=np.int64), np.zeros((3, 3)), np.tile([0.0, 0, 0, 1], (3, 1)))
    write_session(none, Session(pose=pose), Provenance("test"))
    with pytest.raises(FormatError, match="session has no 'force' stream"):
        apply_classifier(ApplyOptions("force", model, none, tmp_path / "o.h5"))
    assert not (tmp_path / "o.h5").exists()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["milling-brownian", "milling-raster"])
def test_apply_on_the_sample_sessions_in_blocks(name: str, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    src = SAMPLES / name
    session = tmp_path / "s.h5"
    subprocess.run([str(Path(sys.executable).parent / "lmaps"), "ingest", str(src / "recording.mcap"),
                    "-o", str(session), "--quiet"], check=True, capture_output=True)
    model = tmp_path / "m.h5"
    train_classifier(TrainOptions(sensor="force", sessions=(session,), labels=(src / "truth.h5",),
                                  output=model))
    _one_shot(model, session, tmp_path / "one.h5")
    n = read_timeline(tmp_path / "one.h5").timeline.t_ns.size
    assert n > 500
    for size in (3, 37, n - 1, 1 << 16):
        monkeypatch.setattr(classify_apply, "FORCE_BLOCK_ROWS", size)
        apply_classifier(ApplyOptions("force", model, session, tmp_path / f"b{size}.h5"))
        assert_same_datasets(tmp_path / f"b{size}.h5", tmp_path / "one.h5")
