"""`lmaps compliance` through the CLI runner, on sessions written by write_session."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from calib_truth import C_TRUE, TOOL_OFFSET, approach_logs
from typer.testing import CliRunner

from lmaps.calibration.tool import ToolModel, tip_positions
from lmaps.cli.main import app
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, read_session, write_session
from lmaps.formats.tool_file import write_tool
from lmaps.types import LabelLog

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()


def _files(tmp_path: Path, **kwargs: object) -> tuple[Path, Path, list[tuple[int, int]]]:
    force, poses, segs = approach_logs(**kwargs)  # type: ignore[arg-type]
    s = tmp_path / "s.h5"
    write_session(s, Session(force=force, pose=poses), Provenance("test"))
    tool = tmp_path / "tool.h5"
    write_tool(tool, ToolModel(TOOL_OFFSET), Provenance("test"))
    return s, tool, segs


def test_estimate_json_has_the_script_interface(tmp_path: Path) -> None:
    s, tool, _ = _files(tmp_path)
    out = tmp_path / "c.h5"
    res = runner.invoke(app, ["compliance", "estimate", str(s), "--tool", str(tool),
                              "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    np.testing.assert_allclose(doc["compliance_mm_per_n"], np.diag(C_TRUE), atol=1e-9)
    np.testing.assert_allclose(doc["matrix_mm_per_n"], C_TRUE, atol=1e-9)
    np.testing.assert_allclose(doc["r2"], 1.0, atol=1e-9)
    assert 1.0 < doc["error_before_mm"] < 2.5
    assert doc["error_after_mm"] < 1e-9
    assert doc["approaches_used"] == 10
    assert out.exists()


def test_estimate_full_model_with_plot(tmp_path: Path) -> None:
    s, tool, _ = _files(tmp_path, approaches=12)
    png = tmp_path / "fit.png"
    res = runner.invoke(app, ["compliance", "estimate", str(s), "--tool", str(tool),
                              "--model", "full", "--plot", str(png)])
    assert res.exit_code == 0, res.output
    assert "compliance  [0.06000, 0.05000, 0.02000] mm/N" in res.stdout
    assert png.stat().st_size > 1000


def test_estimate_with_a_label_topic(tmp_path: Path) -> None:
    force, poses, segs = approach_logs(approaches=5)
    t = np.array([x for seg in segs[:3] for x in seg], dtype=np.int64)
    codes = np.tile(np.array([1, 0], dtype=np.int16), 3)
    labels = LabelLog(t, codes, names=("idle", "approach"))
    s = tmp_path / "s.h5"
    write_session(s, Session(force=force, pose=poses, labels=labels), Provenance("test"))
    res = runner.invoke(app, ["compliance", "estimate", str(s), "--label", "approach", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["approaches_found"] == 3
    bad = runner.invoke(app, ["compliance", "estimate", str(s), "--label", "nope"])
    assert bad.exit_code == 2
    assert "not in the label table" in bad.stderr


def test_estimate_without_contact_exits_with_calibration_code(tmp_path: Path) -> None:
    force, poses, _ = approach_logs(approaches=2)
    force = type(force)(force.t_ns, force.force * 1e-3, force.torque)
    s = tmp_path / "s.h5"
    write_session(s, Session(force=force, pose=poses), Provenance("test"))
    res = runner.invoke(app, ["compliance", "estimate", str(s), "--json"])
    assert res.exit_code == 4
    assert "no contact found" in res.stderr


def test_estimate_without_force_is_a_format_error(tmp_path: Path) -> None:
    _, poses, _ = approach_logs(approaches=1)
    s = tmp_path / "s.h5"
    write_session(s, Session(pose=poses), Provenance("test"))
    res = runner.invoke(app, ["compliance", "estimate", str(s)])
    assert res.exit_code == 3
    assert "no 'force' stream" in res.stderr


def test_apply_corrects_the_pose_log(tmp_path: Path) -> None:
    s, tool, _ = _files(tmp_path, approaches=4)
    c = tmp_path / "c.h5"
    assert runner.invoke(app, ["compliance", "estimate", str(s), "--tool", str(tool),
                               "-o", str(c)]).exit_code == 0
    out = tmp_path / "corrected.h5"
    res = runner.invoke(app, ["compliance", "apply", str(s), "-c", str(c), "-o", str(out),
                              "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert 1.0 < doc["max_correction_mm"] < 2.5
    corrected = read_session(out)
    assert corrected.force is not None and corrected.pose is not None
    tips = tip_positions(corrected.pose, ToolModel(TOOL_OFFSET))
    # in free motion nothing moves; in contact the corrected tip stops at the obstacle
    free = np.linalg.norm(corrected.force.force, axis=1) == 0
    orig = read_session(s).pose
    assert orig is not None
    np.testing.assert_allclose(corrected.pose.position[free], orig.position[free])
    assert np.isfinite(tips).all()
    show = runner.invoke(app, ["compliance", "show", str(c), "--json"])
    assert show.exit_code == 0
    assert json.loads(show.stdout)["model"] == "diagonal"
