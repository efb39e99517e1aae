"""Round trips of the tool file."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from calib_truth import TIP, pivot_poses

from lmaps.calibration.pivot import PivotCalibration
from lmaps.calibration.tool import ToolModel
from lmaps.errors import FormatError
from lmaps.formats.provenance import Provenance
from lmaps.formats.tool_file import read_tool, read_tool_file, write_tool


def test_tool_file_round_trip_keeps_the_calibration(tmp_path: Path) -> None:
    log, _ = pivot_poses(n=50, noise_mm=0.02, seed=1)
    cal = PivotCalibration.from_poses(log, blueprint_mm=TIP + 1.0, bootstrap=50)
    path = tmp_path / "tool.h5"
    write_tool(path, cal.tool(name="miller"), Provenance.capture({"k": 1}, command_line="t"), cal)
    tf = read_tool_file(path)
    assert tf.tool.name == "miller"
    assert tf.tool.flange_frame == "flange"
    np.testing.assert_array_equal(tf.tool.tip_offset_mm, cal.tip_offset_mm)
    back = tf.calibration
    assert back is not None
    for name in ("tip_offset_mm", "pivot_mm", "residuals_mm", "used", "covariance_mm2",
                 "bootstrap_std_mm"):
        np.testing.assert_array_equal(getattr(back, name), getattr(cal, name))
    assert back.rms_mm == cal.rms_mm
    assert back.spread.span_deg == cal.spread.span_deg
    assert back.blueprint is not None and cal.blueprint is not None
    assert back.blueprint.improvement_mm == cal.blueprint.improvement_mm
    assert tf.provenance.command_line == "t"
    assert tf.provenance.parameters == {"k": 1}
    with h5py.File(path) as f:
        assert f["tip_offset_mm"].attrs["units"] == "mm"
        assert f.attrs["lmaps_format"] == "tool"


def test_blueprint_only_tool_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "bp.h5"
    write_tool(path, ToolModel.from_blueprint([0, 0, 150.0]), Provenance("t"))
    tf = read_tool_file(path)
    assert tf.calibration is None
    np.testing.assert_array_equal(read_tool(path).tip_offset_mm, [0, 0, 150.0])


def test_newer_tool_version_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "tool.h5"
    write_tool(path, ToolModel.from_blueprint([0, 0, 1.0]), Provenance("t"))
    with h5py.File(path, "a") as f:
        f.attrs["lmaps_format_version"] = 99
    with pytest.raises(FormatError, match="newer"):
        read_tool(path)


def test_other_file_kind_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "x.h5"
    with h5py.File(path, "w") as f:
        f.attrs["lmaps_format"] = "session"
        f.attrs["lmaps_format_version"] = 1
    with pytest.raises(FormatError, match="expected an lmaps 'tool' file"):
        read_tool(path)


@pytest.mark.parametrize(("where", "attr"), [
    ("pivot/blueprint_mm", "improvement_mm"),
    ("pivot/blueprint_mm", "blueprint_rms_mm"),
    ("pivot", "sigma_mm"),
])
def test_missing_pivot_attribute_is_a_format_error_naming_the_file(tmp_path: Path, where: str,
                                                                   attr: str) -> None:
    log, _ = pivot_poses(n=30, noise_mm=0.02, seed=2)
    cal = PivotCalibration.from_poses(log, blueprint_mm=TIP + 1.0)
    path = tmp_path / "tool.h5"
    write_tool(path, cal.tool(), Provenance("t"), cal)
    with h5py.File(path, "a") as f:
        del f[where].attrs[attr]
    with pytest.raises(FormatError, match=rf"{path}: tool file /{where} lacks attribute '{attr}'"):
        read_tool_file(path)


def test_cli_reports_a_damaged_tool_file_without_a_traceback(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from lmaps.cli.main import app

    log, _ = pivot_poses(n=30, seed=2)
    cal = PivotCalibration.from_poses(log, blueprint_mm=TIP + 1.0)
    path = tmp_path / "tool.h5"
    write_tool(path, cal.tool(), Provenance("t"), cal)
    with h5py.File(path, "a") as f:
        del f["pivot/blueprint_mm"].attrs["improvement_mm"]
    res = CliRunner().invoke(app, ["calibrate", "show", str(path)])
    assert res.exit_code == 3
    assert "lacks attribute 'improvement_mm'" in res.stderr
    assert "Traceback" not in res.output
    assert not isinstance(res.exception, KeyError)
