"""The compliance steps called from Python: estimate on the sample recording against its
truth, apply, show, refusals, and the CLI run from ``options.to_argv()``."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.calibration.tool import ToolModel
from lmaps.cli.main import app
from lmaps.errors import FormatError, InputError
from lmaps.formats.compliance_file import read_compliance_file
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, read_session, write_session
from lmaps.formats.tool_file import write_tool
from lmaps.formats.truth_file import read_truth
from lmaps.types import PoseLog
from lmaps.workflow.compliance import (
    ApplyComplianceOptions,
    ComplianceOptions,
    ComplianceResult,
    ShowComplianceOptions,
    apply_compliance,
    estimate_compliance,
    show_compliance,
)

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "compliance"
runner = CliRunner()
# what the pipeline report reads from the estimate
REPORT_KEYS = ("compliance_mm_per_n", "r2", "offdiag_ratio_max", "error_before_mm", "error_after_mm")


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The sample compliance recording, ingested (force, pose, labels), and a tool file
    with the true tip offset."""
    folder = tmp_path_factory.mktemp("compliance")
    session, tool = folder / "session.h5", folder / "tool.h5"
    res = runner.invoke(app, ["ingest", str(SAMPLE / "recording.mcap"), "-o", str(session), "--quiet"])
    assert res.exit_code == 0, res.output
    write_tool(tool, ToolModel(read_truth(SAMPLE / "truth.h5").tip_offset_mm), Provenance("truth"))
    return session, tool


@pytest.fixture(scope="module")
def estimated(
    sample: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory
) -> tuple[ComplianceOptions, ComplianceResult]:
    session, tool = sample
    folder = tmp_path_factory.mktemp("estimate")
    options = ComplianceOptions(session=session, tool=tool, output=folder / "c.h5", plot=folder / "fit.png")
    return options, estimate_compliance(options)


def test_estimate_on_the_sample_recording_recovers_the_true_compliance(
    estimated: tuple[ComplianceOptions, ComplianceResult],
) -> None:
    options, r = estimated
    truth = read_truth(SAMPLE / "truth.h5")
    # the synthetic tool stiffens by 3 % at 30 N: the linear fit lies within 5 % of the truth
    np.testing.assert_allclose(r.compliance_mm_per_n, np.diag(truth.compliance_mm_per_n), rtol=0.05)
    assert r.approaches_used == r.approaches_found == 6
    assert r.error_after_mm < 0.1 < 1.0 < r.error_before_mm
    assert all(v is not None and v > 0.99 for v in r.r2)
    doc = r.to_json()
    assert set(REPORT_KEYS) <= set(doc) and doc["compliance_file"] == str(options.output)
    assert options.plot is not None and options.plot.stat().st_size > 1000
    cf = read_compliance_file(options.output)  # type: ignore[arg-type]
    np.testing.assert_array_equal(np.diag(cf.compliance.matrix_mm_per_n), r.compliance_mm_per_n)
    assert cf.provenance.command_line == options.command_line()
    assert [p for p, _ in cf.provenance.inputs] == [str(options.session), str(options.tool)]


def test_estimate_options_round_trip_through_the_cli(
    estimated: tuple[ComplianceOptions, ComplianceResult], tmp_path: Path
) -> None:
    options, r = estimated
    cli_options = dataclasses.replace(options, output=tmp_path / "cli.h5", plot=None)
    argv = cli_options.to_argv()
    assert argv[:3] == ("lmaps", "compliance", "estimate") and "--tool" in argv
    res = runner.invoke(app, [*argv[1:], "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == {**r.to_json(), "compliance_file": str(tmp_path / "cli.h5")}
    py, cli = read_compliance_file(options.output), read_compliance_file(tmp_path / "cli.h5")  # type: ignore[arg-type]
    np.testing.assert_array_equal(py.compliance.matrix_mm_per_n, cli.compliance.matrix_mm_per_n)
    assert cli.provenance.command_line == cli_options.command_line()


def test_estimate_full_model_within_the_labelled_runs(sample: tuple[Path, Path]) -> None:
    session, tool = sample
    options = ComplianceOptions(session=session, tool=tool, model="full", label="obstacle", min_r2=0.5)
    assert options.to_argv()[4:] == ("--tool", str(tool), "--model", "full", "--label", "obstacle", "--min-r2", "0.5")
    r = estimate_compliance(options)
    assert r.model == "full" and r.offdiag_ratio_max is not None and r.offdiag_ratio_max < 0.05
    assert "compliance_file" not in r.to_json()
    truth = np.diag(read_truth(SAMPLE / "truth.h5").compliance_mm_per_n)
    np.testing.assert_allclose(r.compliance_mm_per_n, truth, rtol=0.05)


def test_a_session_whose_audio_lacks_its_sample_rate_still_estimates(
    sample: tuple[Path, Path], estimated: tuple[ComplianceOptions, ComplianceResult], tmp_path: Path
) -> None:
    session, tool = sample
    damaged = tmp_path / "no-rate.h5"
    shutil.copy(session, damaged)
    with h5py.File(damaged, "a") as f:
        f.create_group("audio").create_dataset("samples", data=np.zeros(100, np.float32))
    with pytest.raises(FormatError, match="sample_rate"):
        read_session(damaged)
    r = estimate_compliance(ComplianceOptions(session=damaged, tool=tool))
    assert r.compliance_mm_per_n == estimated[1].compliance_mm_per_n


@pytest.mark.parametrize(
    ("change", "error", "message"),
    [
        ({"model": "isotropic"}, InputError, "--model must be one of diagonal, full"),
        ({"f_max": -1.0}, InputError, "--f-max must be a non-negative"),
        ({"contact_threshold": float("nan")}, InputError, "--contact-threshold"),
        ({"min_samples": 1}, InputError, "--min-samples must be at least 2"),
        ({"min_r2": float("nan")}, InputError, "--min-r2 must be a finite number"),
        ({"min_r2": 1.5}, InputError, "--min-r2 must be at most 1"),
        ({"tool": Path("missing-tool.h5")}, InputError, "no such tool file"),
        ({"session": Path("missing.h5")}, InputError, "no such session file"),
        ({"label": "contact"}, InputError, "contact"),
    ],
)
def test_estimate_refuses_bad_options(
    sample: tuple[Path, Path], change: dict[str, object], error: type[Exception], message: str
) -> None:
    options = dataclasses.replace(ComplianceOptions(session=sample[0]), **change)  # type: ignore[arg-type]
    with pytest.raises(error, match=message):
        estimate_compliance(options)


def test_estimate_refuses_missing_streams_and_output_folders(sample: tuple[Path, Path], tmp_path: Path) -> None:
    poses_only = tmp_path / "poses.h5"
    pose = PoseLog(np.zeros(1, np.int64), np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]]))
    write_session(poses_only, Session(pose=pose), Provenance("test"))
    with pytest.raises(FormatError, match="no 'force' stream"):
        estimate_compliance(ComplianceOptions(session=poses_only))
    png = tmp_path / "fit.png"
    with pytest.raises(FormatError, match=r"--output .* does not exist"):
        estimate_compliance(ComplianceOptions(session=sample[0], output=tmp_path / "no" / "c.h5", plot=png))
    assert not png.exists()


def test_apply_corrects_the_poses_and_matches_the_cli(
    sample: tuple[Path, Path], estimated: tuple[ComplianceOptions, ComplianceResult], tmp_path: Path
) -> None:
    session = sample[0]
    comp = estimated[0].output
    assert comp is not None
    options = ApplyComplianceOptions(session=session, compliance=comp, output=tmp_path / "py.h5")
    r = apply_compliance(options)
    before, after = read_session(session), read_session(tmp_path / "py.h5")
    assert before.pose is not None and after.pose is not None
    shift = np.linalg.norm(after.pose.position - before.pose.position, axis=1)
    assert r.poses == before.pose.t_ns.size and r.max_correction_mm == pytest.approx(shift.max())
    assert 1.0 < r.max_correction_mm < 3.0  # ~2 mm at 30 N laterally
    np.testing.assert_array_equal(after.pose.orientation, before.pose.orientation)
    assert after.labels is not None and after.force is not None  # the other streams are kept
    cli_options = dataclasses.replace(options, output=tmp_path / "cli.h5")
    res = runner.invoke(app, [*cli_options.to_argv()[1:], "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == {**r.to_json(), "output": str(tmp_path / "cli.h5")}
    with pytest.raises(InputError, match="no such compliance file"):
        apply_compliance(dataclasses.replace(options, compliance=tmp_path / "missing.h5"))


def test_show_compliance_holds_the_fit(estimated: tuple[ComplianceOptions, ComplianceResult]) -> None:
    options, r = estimated
    assert options.output is not None
    info = show_compliance(ShowComplianceOptions(compliance_file=options.output))
    assert info.command_line == options.command_line() and info.fit is not None
    doc = info.to_json()
    assert doc["fit"] == {k: v for k, v in r.to_json().items() if k != "compliance_file"}
    res = runner.invoke(app, [*ShowComplianceOptions(compliance_file=options.output).to_argv()[1:], "--json"])
    assert json.loads(res.stdout) == doc
