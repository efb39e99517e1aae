"""`lmaps calibrate` and `lmaps compliance` refuse bad input in one line, before writing."""

from __future__ import annotations

from pathlib import Path

from calib_truth import pivot_poses
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session

runner = CliRunner()


def _pivot_session(path: Path) -> Path:
    log, _ = pivot_poses()
    write_session(path, Session(pose=log), Provenance("test"))
    return path


def test_negative_seed_is_a_usage_error(tmp_path: Path) -> None:
    s = _pivot_session(tmp_path / "s.h5")
    out = tmp_path / "tool.h5"
    res = runner.invoke(app, ["calibrate", "pivot", str(s), "-o", str(out), "--bootstrap", "5",
                              "--seed", "-1"])
    assert res.exit_code == 2, res.output
    assert "--seed" in res.output
    assert not out.exists()
