"""Calibration figures: valid PNGs, written atomically (never half a file)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from calib_truth import TOOL_OFFSET, approach_logs, pivot_poses
from typer.testing import CliRunner

from lmaps.calibration.compliance import ComplianceEstimate
from lmaps.calibration.pivot import PivotCalibration
from lmaps.calibration.tool import ToolModel
from lmaps.cli.main import app
from lmaps.errors import FormatError
from lmaps.formats.calibration_plots import compliance_fit_png, pivot_residuals_png
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _pivot() -> PivotCalibration:
    log, _ = pivot_poses(n=40, noise_mm=0.02)
    return PivotCalibration.from_poses(log)


def _compliance() -> ComplianceEstimate:
    force, poses, _ = approach_logs(approaches=4)
    return ComplianceEstimate.from_logs(force, poses, tool=ToolModel(TOOL_OFFSET))


@pytest.mark.parametrize("kind", ["pivot", "compliance"])
def test_plot_is_a_png_and_no_temporary_is_left(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "fig.png"
    if kind == "pivot":
        assert pivot_residuals_png(_pivot(), path) == path
    else:
        assert compliance_fit_png(_compliance(), path) == path
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


@pytest.mark.parametrize("kind", ["pivot", "compliance"])
def test_failed_plot_leaves_the_old_file_intact(tmp_path: Path, kind: str,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    def half_then_fail(self: Any, fname: Any, **kwargs: Any) -> None:
        Path(fname).write_bytes(PNG_MAGIC)  # half a file, then the disk is full
        raise OSError("no space left on device")

    monkeypatch.setattr(Figure, "savefig", half_then_fail)
    path = tmp_path / "fig.png"
    path.write_bytes(b"old figure")
    with pytest.raises(OSError, match="no space"):
        if kind == "pivot":
            pivot_residuals_png(_pivot(), path)
        else:
            compliance_fit_png(_compliance(), path)
    assert path.read_bytes() == b"old figure"
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_plot_into_a_missing_folder_is_a_format_error(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="does not exist"):
        pivot_residuals_png(_pivot(), tmp_path / "nope" / "fig.png")


def test_cli_plots_go_through_the_atomic_writer(tmp_path: Path) -> None:
    log, _ = pivot_poses(n=40)
    s = tmp_path / "s.h5"
    write_session(s, Session(pose=log), Provenance("test"))
    res = CliRunner().invoke(app, ["calibrate", "pivot", str(s), "--plot",
                                   str(tmp_path / "nope" / "res.png")])
    assert res.exit_code == 3, res.output
    assert "does not exist" in res.stderr
    force, poses, _ = approach_logs(approaches=4)
    c = tmp_path / "c.h5"
    write_session(c, Session(force=force, pose=poses), Provenance("test"))
    png = tmp_path / "fit.png"
    res = CliRunner().invoke(app, ["compliance", "estimate", str(c), "--plot", str(png)])
    assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == PNG_MAGIC
