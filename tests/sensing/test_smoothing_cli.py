"""`lmaps classify force apply --smooth`: the model's chain in the file, block-wise filtering
equal to filtering the whole stream, forward-backward equal to the core, refusals."""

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
from lmaps.formats.session import Session, write_session
from lmaps.formats.timeline_file import read_timeline
from lmaps.sensing.hmm import ContactChain

from .signals import FORCE_CLASSES, force_signal, segments

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("smooth")
    for i in range(2):
        f = segments(FORCE_CLASSES, 12, 0.5, 20 + i)
        write_session(d / f"s{i}.h5", Session(force=force_signal(f, 20 + i)), Provenance("test"))
        write_intervals_csv(d / f"f{i}.csv", f)
    r = runner.invoke(
        app, ["classify", "force", "train", str(d / "s0.h5"), "--labels", str(d / "f0.csv"), "-o", str(d / "m.h5")]
    )
    assert r.exit_code == 0, r.output
    return d


def _apply(data: Path, out: Path, *extra: str) -> None:
    r = runner.invoke(
        app, ["classify", "force", "apply", str(data / "m.h5"), str(data / "s1.h5"), "-o", str(out), *extra]
    )
    assert r.exit_code == 0, r.output


def test_the_model_file_holds_the_chain_of_its_training_labels(data: Path) -> None:
    from lmaps.formats.labels_file import read_intervals

    clf = read_model(data / "m.h5", "force").classifier
    want = ContactChain.from_intervals([read_intervals(data / "f0.csv")], clf.model.names)
    assert clf.chain is not None
    np.testing.assert_allclose(clf.chain.rates, want.rates)


@pytest.mark.parametrize("mode", ["forward", "forward-backward"])
def test_apply_smooths_as_the_classifier_does_on_the_whole_stream(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    import lmaps.workflow.classify_apply as step
    from lmaps.formats.session import read_session

    monkeypatch.setattr(step, "FORCE_BLOCK_ROWS", 97)  # many blocks: the filter's state carried across
    out = tmp_path / "t.h5"
    _apply(data, out, "--smooth", mode)
    got = read_timeline(out)
    clf = read_model(data / "m.h5", "force").classifier
    want = clf.classify(read_session(data / "s1.h5").force, mode)
    np.testing.assert_array_equal(got.timeline.codes, want.codes)
    np.testing.assert_allclose(got.timeline.score, want.score, rtol=1e-5)
    assert got.provenance.parameters["smooth"] == mode
    plain = tmp_path / "p.h5"
    _apply(data, plain)
    assert not np.array_equal(read_timeline(plain).timeline.codes, got.timeline.codes)  # it does something


def test_smoothing_is_refused_for_a_model_without_a_chain_and_an_unknown_mode(data: Path, tmp_path: Path) -> None:
    old = tmp_path / "old.h5"
    old.write_bytes((data / "m.h5").read_bytes())
    with h5py.File(old, "a") as f:
        del f["bayes/chain_rates"]
    out = tmp_path / "t.h5"
    r = runner.invoke(
        app, ["classify", "force", "apply", str(old), str(data / "s1.h5"), "-o", str(out), "--smooth", "forward"]
    )
    assert r.exit_code == 2 and "retrain it" in r.output and len(r.output.strip().splitlines()) == 1
    assert not out.exists()
    r = runner.invoke(
        app, ["classify", "force", "apply", str(old), str(data / "s1.h5"), "-o", str(out), "--smooth", "sticky"]
    )
    assert r.exit_code == 2 and not out.exists()
