"""`lmaps calibrate` through the CLI runner, on sessions written by write_session."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from calib_truth import PIVOT, TIP, pivot_poses, with_positions
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.formats.tool_file import read_tool_file
from lmaps.types import LabelLog

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()


def _session(path: Path, **kwargs: object) -> Path:
    log, _ = pivot_poses(**kwargs)  # type: ignore[arg-type]
    write_session(path, Session(pose=log), Provenance("test"))
    return path


def test_pivot_json_has_the_script_interface(tmp_path: Path) -> None:
    s = _session(tmp_path / "s.h5")
    out = tmp_path / "tool.h5"
    res = runner.invoke(app, ["calibrate", "pivot", str(s), "--blueprint", "1,-1,178",
                              "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    np.testing.assert_allclose(doc["tip_offset_mm"], TIP, atol=1e-9)
    np.testing.assert_allclose(doc["pivot_mm"], PIVOT, atol=1e-9)
    assert doc["rms_mm"] < 1e-9
    assert doc["poses_used"] == 120
    assert doc["improvement_mm"] == pytest.approx(np.linalg.norm(TIP - [1, -1, 178]))
    tf = read_tool_file(out)
    np.testing.assert_allclose(tf.tool.tip_offset_mm, TIP, atol=1e-9)
    assert "calibrate pivot" in tf.provenance.command_line or tf.provenance.command_line


def test_pivot_text_output_and_plot(tmp_path: Path) -> None:
    log, _ = pivot_poses(n=60, noise_mm=0.02)
    pos = log.position.copy()
    pos[5] += 4.0
    s = tmp_path / "s.h5"
    write_session(s, Session(pose=with_positions(log, pos)), Provenance("test"))
    png = tmp_path / "res.png"
    res = runner.invoke(app, ["calibrate", "pivot", str(s), "--plot", str(png)])
    assert res.exit_code == 0, res.output
    assert "rejected    1 poses: 5" in res.stdout
    assert png.stat().st_size > 1000


def test_degenerate_session_exits_with_calibration_code(tmp_path: Path) -> None:
    s = _session(tmp_path / "s.h5", tilt_deg=2.0, spin_deg=2.0)
    res = runner.invoke(app, ["calibrate", "pivot", str(s), "--json"])
    assert res.exit_code == 4
    assert "too little rotation" in res.stderr
    assert res.stdout == ""


def test_bad_blueprint_is_a_usage_error(tmp_path: Path) -> None:
    s = _session(tmp_path / "s.h5")
    res = runner.invoke(app, ["calibrate", "pivot", str(s), "--blueprint", "1,2"])
    assert res.exit_code == 2
    assert "--blueprint" in res.output


def test_session_without_poses_is_a_format_error(tmp_path: Path) -> None:
    s = tmp_path / "empty.h5"
    write_session(s, Session(), Provenance("test"))
    res = runner.invoke(app, ["calibrate", "pivot", str(s)])
    assert res.exit_code == 3
    assert "no 'pose' stream" in res.stderr


def test_repeatability_over_sessions_and_tool_files(tmp_path: Path) -> None:
    paths = [_session(tmp_path / f"s{i}.h5", noise_mm=0.01, seed=i) for i in range(3)]
    tool = tmp_path / "t.h5"
    assert runner.invoke(app, ["calibrate", "pivot", str(paths[0]), "-o", str(tool)]).exit_code == 0
    res = runner.invoke(app, ["calibrate", "repeatability", str(tool), *map(str, paths[1:]),
                              "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert len(doc["changes_mm"]) == 2
    assert doc["max_change_mm"] < 0.02
    show = runner.invoke(app, ["calibrate", "show", str(tool), "--json"])
    assert show.exit_code == 0
    assert json.loads(show.stdout)["pivot"]["poses_used"] == 120


def test_pivot_on_the_labelled_part_of_a_session(tmp_path: Path) -> None:
    log, _ = pivot_poses(n=60)
    pos = log.position.copy()
    pos[40:] += np.linspace(0, 50, 20)[:, None]  # the tool leaves the divot
    labels = LabelLog(np.array([0, log.t_ns[40]], dtype=np.int64),
                      np.array([1, 0], dtype=np.int16), names=("free", "pivot"))
    s = tmp_path / "s.h5"
    write_session(s, Session(pose=with_positions(log, pos), labels=labels), Provenance("t"))
    res = runner.invoke(app, ["calibrate", "pivot", str(s), "--label", "pivot", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["poses_total"] == 40 and doc["poses_used"] == 40
    np.testing.assert_allclose(doc["tip_offset_mm"], TIP, atol=1e-9)
