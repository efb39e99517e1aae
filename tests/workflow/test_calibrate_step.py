"""The calibration steps called from Python: pivot on the sample recording against its
truth, refusals, repeatability, tool files, and the CLI run from ``options.to_argv()``."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from lmaps.calibration.tool import ToolModel
from lmaps.cli.main import app
from lmaps.errors import CalibrationError, FormatError, InputError
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, read_session, write_session
from lmaps.formats.tool_file import read_tool_file, write_tool
from lmaps.formats.truth_file import read_truth
from lmaps.types import LabelLog, PoseLog
from lmaps.workflow.calibrate import (
    PivotOptions,
    RepeatabilityOptions,
    ShowToolOptions,
    calibrate_pivot,
    calibrate_repeatability,
    show_tool,
)

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "pivot"
TIP = np.array([1.5, -2.0, 180.0])
PIVOT = np.array([400.0, 50.0, -20.0])
runner = CliRunner()


@pytest.fixture(scope="module")
def sample_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sample pivot recording, ingested (poses and forces, no audio)."""
    out = tmp_path_factory.mktemp("pivot") / "session.h5"
    res = runner.invoke(app, ["ingest", str(SAMPLE / "recording.mcap"), "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    return out


def _poses(n: int = 80, tilt_deg: float = 25.0, spin_deg: float = 180.0, seed: int = 0) -> PoseLog:
    """Flange poses whose tip (TIP, flange frame) stays at PIVOT (base frame), no noise."""
    rng = np.random.default_rng(seed)
    tilt = rng.uniform(-1, 1, (n, 2)) * np.radians(tilt_deg)
    spin = rng.uniform(-1, 1, n) * np.radians(spin_deg)
    rot = Rotation.from_euler("x", 180, degrees=True) * Rotation.from_rotvec(np.c_[tilt, spin])
    return PoseLog(np.arange(n, dtype=np.int64) * 10_000_000, PIVOT - rot.apply(TIP), rot.as_quat())


def _session(path: Path, poses: PoseLog | None = None, labels: LabelLog | None = None) -> Path:
    write_session(path, Session(pose=_poses() if poses is None else poses, labels=labels), Provenance("test"))
    return path


def test_pivot_on_the_sample_recording_recovers_the_true_tip_offset(sample_session: Path, tmp_path: Path) -> None:
    truth = read_truth(SAMPLE / "truth.h5")
    tool, png = tmp_path / "tool.h5", tmp_path / "pivot.png"
    options = PivotOptions(session=sample_session, blueprint=(0.0, 0.0, 180.0), output=tool, plot=png)
    r = calibrate_pivot(options)
    np.testing.assert_allclose(r.tip_offset_mm, truth.tip_offset_mm, atol=0.05)
    np.testing.assert_allclose(r.pivot_mm, json.loads(truth.attrs["pivot_mm"]), atol=0.05)
    # the blueprint is 2.0 mm off the truth: the calibration corrects nearly all of it
    assert r.improvement_mm == pytest.approx(np.linalg.norm(truth.tip_offset_mm - truth.blueprint_offset_mm), abs=0.05)
    assert r.poses_used == r.poses_total > 1000
    assert png.stat().st_size > 1000
    tf = read_tool_file(tool)
    np.testing.assert_array_equal(tf.tool.tip_offset_mm, r.tip_offset_mm)
    assert tf.provenance.command_line == options.command_line()
    assert tf.provenance.inputs[0][0] == str(sample_session)
    doc = r.to_json()
    for key in ("tip_offset_mm", "pivot_mm", "rms_mm", "poses_used", "poses_total", "improvement_mm"):
        assert key in doc
    assert doc["tool_file"] == str(tool)


def test_a_session_whose_audio_lacks_its_sample_rate_still_calibrates(sample_session: Path, tmp_path: Path) -> None:
    damaged = tmp_path / "no-rate.h5"
    shutil.copy(sample_session, damaged)
    with h5py.File(damaged, "a") as f:
        g = f.create_group("audio")
        g.create_dataset("samples", data=np.zeros(100, np.float32))
    with pytest.raises(FormatError, match="sample_rate"):
        read_session(damaged)  # reading every stream fails: the step must not
    r = calibrate_pivot(PivotOptions(session=damaged))
    np.testing.assert_allclose(r.tip_offset_mm, read_truth(SAMPLE / "truth.h5").tip_offset_mm, atol=0.05)


def test_pivot_options_round_trip_through_the_cli(tmp_path: Path) -> None:
    session = _session(tmp_path / "s.h5")
    options = PivotOptions(
        session=session,
        blueprint=(1.0, -1.0, 178.0),
        output=tmp_path / "py.h5",
        name="burr-4.5",
        robust=False,
        min_poses=10,
        seed=3,
    )
    r = calibrate_pivot(options)
    cli_options = dataclasses.replace(options, output=tmp_path / "cli.h5")
    argv = cli_options.to_argv()
    assert argv[:3] == ("lmaps", "calibrate", "pivot") and "--no-robust" in argv and "--blueprint" in argv
    res = runner.invoke(app, [*argv[1:], "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc == {**r.to_json(), "tool_file": str(tmp_path / "cli.h5")}
    py, cli = read_tool_file(tmp_path / "py.h5"), read_tool_file(tmp_path / "cli.h5")
    np.testing.assert_array_equal(py.tool.tip_offset_mm, cli.tool.tip_offset_mm)
    np.testing.assert_allclose(cli.tool.tip_offset_mm, TIP, atol=1e-9)
    assert cli.tool.name == py.tool.name == "burr-4.5"
    assert py.calibration is not None and cli.calibration is not None
    np.testing.assert_array_equal(py.calibration.residuals_mm, cli.calibration.residuals_mm)
    assert cli.provenance.command_line == cli_options.command_line()


def test_pivot_without_blueprint_or_output_has_no_optional_keys(tmp_path: Path) -> None:
    doc = calibrate_pivot(PivotOptions(session=_session(tmp_path / "s.h5"))).to_json()
    assert not {"blueprint_offset_mm", "improvement_mm", "tool_file"} & set(doc)
    assert doc["poses_total"] == 80 and doc["rejected"] == []


def test_pivot_label_selects_the_poses_recorded_under_it(tmp_path: Path) -> None:
    good = _poses(60)
    junk = PoseLog(good.t_ns + 1_000_000_000, good.position + 50.0, good.orientation)
    both = PoseLog(
        np.r_[good.t_ns, junk.t_ns],
        np.r_[good.position, junk.position],
        np.r_[good.orientation, junk.orientation],
    )
    labels = LabelLog(np.array([0, 1_000_000_000], np.int64), np.array([0, 1], np.int16), ("hold", "move"))
    session = _session(tmp_path / "s.h5", both, labels)
    r = calibrate_pivot(PivotOptions(session=session, label="hold"))
    assert r.poses_total == 60
    np.testing.assert_allclose(r.tip_offset_mm, TIP, atol=1e-9)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"blueprint": (0.0, float("nan"), 180.0)}, "--blueprint must be 3 finite"),
        ({"reject_sigma": 0.05}, "--reject-sigma"),
        ({"min_poses": 2}, "--min-poses must be at least 3"),
        ({"min_rotation_deg": -1.0}, "--min-rotation-deg"),
        ({"bootstrap": -1}, "--bootstrap"),
        ({"seed": -2}, "--seed must be a non-negative integer"),
        ({"session": Path("missing.h5")}, "no such session file"),
    ],
)
def test_pivot_refuses_bad_options(tmp_path: Path, change: dict[str, object], message: str) -> None:
    options = dataclasses.replace(PivotOptions(session=_session(tmp_path / "s.h5")), **change)  # type: ignore[arg-type]
    with pytest.raises(InputError, match=message):
        calibrate_pivot(options)


def test_pivot_refuses_a_missing_output_folder_and_writes_nothing(tmp_path: Path) -> None:
    session = _session(tmp_path / "s.h5")
    png = tmp_path / "fig.png"
    with pytest.raises(FormatError, match=r"--output .*does not exist"):
        calibrate_pivot(PivotOptions(session=session, output=tmp_path / "nope" / "tool.h5", plot=png))
    assert not png.exists()


def test_pivot_refuses_a_session_without_poses_and_too_little_rotation(tmp_path: Path) -> None:
    empty = tmp_path / "empty.h5"
    write_session(empty, Session(), Provenance("test"))
    with pytest.raises(FormatError, match="no 'pose' stream"):
        calibrate_pivot(PivotOptions(session=empty))
    flat = _session(tmp_path / "flat.h5", _poses(tilt_deg=2.0, spin_deg=2.0))
    with pytest.raises(CalibrationError, match="too little rotation"):
        calibrate_pivot(PivotOptions(session=flat, output=tmp_path / "tool.h5"))
    assert not (tmp_path / "tool.h5").exists()


def test_repeatability_over_tool_files_and_a_session(tmp_path: Path) -> None:
    session = _session(tmp_path / "s.h5")
    tools = []
    for i, dz in enumerate((0.0, 0.3)):
        path = tmp_path / f"tool{i}.h5"
        write_tool(path, ToolModel(TIP + np.array([0.0, 0.0, dz])), Provenance("test"))
        tools.append(path)
    options = RepeatabilityOptions(inputs=(tools[0], session, tools[1]))
    r = calibrate_repeatability(options)
    np.testing.assert_allclose(r.tip_offsets_mm[1], TIP, atol=1e-9)
    assert r.max_change_mm == pytest.approx(0.3)
    np.testing.assert_allclose(r.mean_mm, TIP + np.array([0.0, 0.0, 0.1]), atol=1e-9)
    res = runner.invoke(app, [*options.to_argv()[1:], "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == r.to_json()


def test_repeatability_refuses_mixed_flange_frames_and_single_calibrations(tmp_path: Path) -> None:
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    write_tool(a, ToolModel(TIP, flange_frame="flange"), Provenance("test"))
    write_tool(b, ToolModel(TIP, flange_frame="tool0"), Provenance("test"))
    with pytest.raises(InputError, match="different flange frames"):
        calibrate_repeatability(RepeatabilityOptions(inputs=(a, b)))
    with pytest.raises(CalibrationError, match="at least 2"):
        calibrate_repeatability(RepeatabilityOptions(inputs=(a,)))
    with pytest.raises(InputError, match="at least 2"):
        calibrate_repeatability(RepeatabilityOptions(inputs=()))


def test_show_tool_with_and_without_its_calibration(tmp_path: Path) -> None:
    calibrated = tmp_path / "cal.h5"
    options = PivotOptions(session=_session(tmp_path / "s.h5"), output=calibrated, blueprint=(0.0, 0.0, 180.0))
    r = calibrate_pivot(options)
    info = show_tool(ShowToolOptions(tool_file=calibrated))
    assert info.pivot is not None and info.command_line == options.command_line()
    doc = info.to_json()
    assert doc["pivot"] == {k: v for k, v in r.to_json().items() if k != "tool_file"}
    res = runner.invoke(app, [*ShowToolOptions(tool_file=calibrated).to_argv()[1:], "--json"])
    assert json.loads(res.stdout) == doc
    bare = tmp_path / "bare.h5"
    write_tool(bare, ToolModel(TIP, name="drawing"), Provenance("by hand"))
    doc = show_tool(ShowToolOptions(tool_file=bare)).to_json()
    assert "pivot" not in doc and doc["name"] == "drawing" and doc["command_line"] == "by hand"
    with pytest.raises(InputError, match="no such tool file"):
        show_tool(ShowToolOptions(tool_file=tmp_path / "missing.h5"))
