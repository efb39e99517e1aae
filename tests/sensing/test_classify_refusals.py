"""`lmaps classify` refuses bad options and inputs in one line with the documented codes."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.labels_file import write_intervals_csv
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session

from .signals import AUDIO_CLASSES, FORCE_CLASSES, audio_signal, force_signal, segments

runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("refusals")
    for i in range(2):
        f = segments(FORCE_CLASSES, 8, 0.5, i)
        a = segments(AUDIO_CLASSES, 4, 0.25, 10 + i)
        write_session(d / f"s{i}.h5", Session(force=force_signal(f, i), audio=audio_signal(a, i)),
                      Provenance("test"))
        write_intervals_csv(d / f"f{i}.csv", f)
        write_intervals_csv(d / f"a{i}.csv", a)
        with h5py.File(d / f"truth{i}.h5", "w") as h:
            for ch, iv in (("audio_state", a), ("force_state", f)):
                g = h.create_group(f"intervals/{ch}")
                g["t_start_ns"], g["t_end_ns"], g["label"] = iv.t_start_ns, iv.t_end_ns, iv.codes
                g.attrs["names"] = json.dumps(list(iv.names))
    return d


def _ok(args: list[str]) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.stdout


def _fails(args: list[str], code: int, *needles: str) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == code, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    for n in needles:
        assert n in res.output, res.output
    return res.output


def test_audio_train_negative_seed_is_a_usage_error(data: Path) -> None:
    out = data / "neg.h5"
    _fails(["classify", "audio", "train", str(data / "s0.h5"), "--labels", str(data / "a0.csv"),
            "-o", str(out), "--seed", "-1"], 2, "--seed")
    assert not out.exists()
