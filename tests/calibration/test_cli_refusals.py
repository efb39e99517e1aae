"""`lmaps calibrate` and `lmaps compliance` refuse bad input in one line, before writing."""

from __future__ import annotations

from pathlib import Path

import pytest
from calib_truth import approach_logs, pivot_poses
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


def _compliance_session(path: Path) -> Path:
    force, poses, _ = approach_logs()
    write_session(path, Session(force=force, pose=poses), Provenance("test"))
    return path


@pytest.mark.parametrize("option", ["--plot", "-o"])
def test_pivot_missing_folder_writes_nothing(tmp_path: Path, option: str) -> None:
    s = _pivot_session(tmp_path / "s.h5")
    out, plot = tmp_path / "tool.h5", tmp_path / "p.png"
    args = {"-o": str(out), "--plot": str(plot)}
    args[option] = str(tmp_path / "nodir" / "x")
    res = runner.invoke(app, ["calibrate", "pivot", str(s), *[x for kv in args.items() for x in kv]])
    assert res.exit_code == 3, res.output
    assert "nodir does not exist" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]


@pytest.mark.parametrize("option", ["--plot", "-o"])
def test_compliance_missing_folder_writes_nothing(tmp_path: Path, option: str) -> None:
    s = _compliance_session(tmp_path / "s.h5")
    out, plot = tmp_path / "c.h5", tmp_path / "p.png"
    args = {"-o": str(out), "--plot": str(plot)}
    args[option] = str(tmp_path / "nodir" / "x")
    res = runner.invoke(app, ["compliance", "estimate", str(s),
                              *[x for kv in args.items() for x in kv]])
    assert res.exit_code == 3, res.output
    assert "nodir does not exist" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]
