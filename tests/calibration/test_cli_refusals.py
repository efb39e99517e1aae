"""`lmaps calibrate` and `lmaps compliance` refuse bad input in one line, before writing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from calib_truth import approach_logs, pivot_poses
from typer.testing import CliRunner

from lmaps.calibration.compliance import ComplianceEstimate
from lmaps.cli.main import app
from lmaps.errors import CalibrationError
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.types import PoseLog

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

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


def _milling_like_session(path: Path) -> Path:
    """Approaches whose deflection is unrelated to the force (a tool that is not held by a
    rigid obstacle): the same forces, 0.5 mm of noise on the commanded positions."""
    force, poses, _ = approach_logs()
    rng = np.random.default_rng(0)
    pos = poses.position.copy()
    pos += rng.normal(0.0, 0.5, pos.shape)
    noisy = PoseLog(poses.t_ns, pos, poses.orientation, frame_id=poses.frame_id,
                    child_frame_id=poses.child_frame_id)
    write_session(path, Session(force=force, pose=noisy), Provenance("test"))
    return path


def test_compliance_degenerate_fit_is_refused_unless_accepted(tmp_path: Path) -> None:
    s = _milling_like_session(tmp_path / "s.h5")
    out = tmp_path / "c.h5"
    res = runner.invoke(app, ["compliance", "estimate", str(s), "-o", str(out)])
    assert res.exit_code == 4, res.output
    assert "degenerate fit" in res.output and "below 0.9" in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert not out.exists()
    res = runner.invoke(app, ["compliance", "estimate", str(s), "-o", str(out), "--min-r2", "0",
                              "--json"])
    assert res.exit_code == 0, res.output
    assert out.exists()
    assert min(json.loads(res.stdout)["r2"]) < 0.9


def test_compliance_good_fit_passes_the_r2_check(tmp_path: Path) -> None:
    s = _compliance_session(tmp_path / "s.h5")
    res = runner.invoke(app, ["compliance", "estimate", str(s), "--json"])
    assert res.exit_code == 0, res.output
    assert min(json.loads(res.stdout)["r2"]) > 0.99


def test_library_min_r2_check() -> None:
    force, poses, _ = approach_logs()
    est = ComplianceEstimate.from_logs(force, poses)
    assert est.r2.min() > 0.99
    with pytest.raises(CalibrationError, match="degenerate fit"):
        ComplianceEstimate.from_logs(force, poses, min_r2=1.0 + 1e-12)


def test_repeatability_refuses_mixed_flange_frames(tmp_path: Path) -> None:
    from lmaps.calibration.tool import ToolModel
    from lmaps.formats.tool_file import write_tool

    a, b = tmp_path / "tool_a.h5", tmp_path / "tool_b.h5"
    write_tool(a, ToolModel(np.array([0.0, 0.0, 180.0]), flange_frame="flange"), Provenance("t"))
    write_tool(b, ToolModel(np.array([0.0, 0.0, 180.01]), flange_frame="tool0"), Provenance("t"))
    res = runner.invoke(app, ["calibrate", "repeatability", str(a), str(b)])
    assert res.exit_code == 2, res.output
    assert "different flange frames" in res.output and "'tool0'" in res.output
    # the same frame is fine
    write_tool(b, ToolModel(np.array([0.0, 0.0, 180.01]), flange_frame="flange"), Provenance("t"))
    res = runner.invoke(app, ["calibrate", "repeatability", str(a), str(b)])
    assert res.exit_code == 0, res.output


def test_repeatability_refuses_a_session_of_another_frame(tmp_path: Path) -> None:
    from lmaps.calibration.tool import ToolModel
    from lmaps.formats.tool_file import write_tool

    s = _pivot_session(tmp_path / "s.h5")  # frames as calib_truth gives them
    a = tmp_path / "tool_a.h5"
    write_tool(a, ToolModel(np.array([0.0, 0.0, 180.0]), flange_frame="other"), Provenance("t"))
    res = runner.invoke(app, ["calibrate", "repeatability", str(a), str(s)])
    assert res.exit_code == 2, res.output
    assert "different flange frames" in res.output


def test_library_repeatability_frames() -> None:
    from lmaps.calibration.pivot import PivotRepeatability
    from lmaps.errors import InputError

    off = [[0.0, 0.0, 1.0], [0.0, 0.0, 1.1]]
    with pytest.raises(InputError, match="different flange frames"):
        PivotRepeatability.from_offsets(off, [("a", "flange"), ("b", "tool0")])
    assert PivotRepeatability.from_offsets(off, [("a", "flange"), ("b", "")]).max_change_mm > 0
