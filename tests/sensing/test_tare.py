"""The per-recording tare: a known bias removed, the same numbers from a log and from a stream
read in blocks, and a model trained with it carried to the recordings it classifies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import InputError
from lmaps.formats.labels_file import write_intervals_csv
from lmaps.formats.model_file import read_model
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.sensing.features import ForceFeatureConfig, ForceStream, force_features, iter_force, tare_offsets
from lmaps.types import ForceLog

from .signals import FORCE_CLASSES, force_signal, segments

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()
BIAS = np.array([0.8, -1.3, 2.1])


def _biased(log: ForceLog, bias: np.ndarray) -> ForceLog:
    return ForceLog(log.t_ns, log.force + bias, log.torque + bias / 100, log.frame_id)


def test_the_tare_removes_a_known_bias() -> None:
    log = force_signal(segments(FORCE_CLASSES, 6, 0.5, 3), 3)
    cfg = ForceFeatureConfig(sets=("force", "axes"), tare_s=0.3)
    f0 = force_features(log, cfg).values
    f1 = force_features(_biased(log, BIAS), cfg).values
    np.testing.assert_allclose(f1, f0, atol=1e-9)  # both tared by their own first 0.3 s
    off, _ = tare_offsets([_biased(log, BIAS)], 0.3)
    first = log.t_ns < log.t_ns[0] + 300_000_000
    np.testing.assert_allclose(off, BIAS + log.force[first].mean(axis=0), rtol=1e-12)
    untared = force_features(_biased(log, BIAS), ForceFeatureConfig(sets=("force", "axes"))).values
    assert np.abs(untared - f0).max() > 0.5  # without it, the bias is in the features


@pytest.mark.parametrize("block", [7, 64, 100_000])
def test_a_stream_in_blocks_gives_the_logs_numbers(block: int) -> None:
    log = _biased(force_signal(segments(FORCE_CLASSES, 6, 0.5, 4), 4), BIAS)
    cfg = ForceFeatureConfig(sets=("force", "torque"), tare_s=0.5)

    def blocks() -> list[ForceLog]:
        n = log.t_ns.size
        return [
            ForceLog(log.t_ns[i : i + block], log.force[i : i + block], log.torque[i : i + block])
            for i in range(0, n, block)
        ]

    stream = ForceStream(log.t_ns.size, int(log.t_ns[-1]), blocks)
    got = np.concatenate([f.values for f in iter_force(stream, cfg)])
    np.testing.assert_array_equal(got, force_features(log, cfg).values)


def test_a_model_trained_with_a_tare_classifies_another_bias_as_none(tmp_path: Path) -> None:
    truth = segments(FORCE_CLASSES, 10, 0.5, 5)
    log = force_signal(truth, 5)
    write_intervals_csv(tmp_path / "f.csv", truth)
    for name, bias in (("a", BIAS), ("b", np.zeros(3)), ("c", -2 * BIAS)):
        write_session(tmp_path / f"{name}.h5", Session(force=_biased(log, bias)), Provenance("test"))
    m = tmp_path / "m.h5"
    train = ["classify", "force", "train", str(tmp_path / "a.h5"), "--labels", str(tmp_path / "f.csv")]
    r = runner.invoke(app, [*train, "--tare", "0.3", "--features", "force,axes", "-o", str(m)])
    assert r.exit_code == 0, r.output
    clf = read_model(m, "force").classifier
    assert clf.config.tare_s == 0.3
    from lmaps.formats.session import read_session

    b = clf.classify(read_session(tmp_path / "b.h5").force)
    c = clf.classify(read_session(tmp_path / "c.h5").force)
    assert np.mean(b.codes == c.codes) > 0.999  # the same recording under another bias
    r = runner.invoke(app, [*train, "--tare", "nan", "-o", str(tmp_path / "bad.h5")])
    assert r.exit_code == 2 and not (tmp_path / "bad.h5").exists()
    with pytest.raises(InputError, match="tare"):
        ForceFeatureConfig(tare_s=-1)
