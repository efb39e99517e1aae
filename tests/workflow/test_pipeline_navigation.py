"""The pipeline with a navigation plan: power control replayed on every milling recording,
its summary in summary.json and the report, the decisions equal to the replay step run alone."""

from __future__ import annotations

import json
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import FormatError, InputError
from lmaps.formats.decisions_file import read_decisions
from lmaps.workflow.manifest import load_manifest
from lmaps.workflow.manifest_navigation import NavigationSpec, parse_navigation

SAMPLES = Path(__file__).resolve().parents[2] / "sample_data"
runner = CliRunner()
# the sample blocks' grids span x 450-470, y -10-10, z 80-92 mm: a working box inside them,
# deep enough for the 2 mm safety margin and the 2.25 mm tool radius
BOX = "box:451,-9,82,469,9,94"
MILLING = ("milling-raster", "milling-brownian")


def _no_truth_copy(dest: Path) -> Path:
    for folder in ("pivot", "compliance", *MILLING):
        (dest / folder).mkdir(parents=True)
        for f in (SAMPLES / folder).iterdir():
            if f.name != "truth.h5":
                shutil.copy(f, dest / folder / f.name)
    return dest


@pytest.fixture(scope="module")
def navigated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The pipeline on sample_data without its truth files, a manifest's [navigation] plan."""
    study = _no_truth_copy(tmp_path_factory.mktemp("study"))
    r = runner.invoke(app, ["pipeline", "--init", str(study)])  # the draft a user would start from
    assert r.exit_code == 0, r.output
    draft = (study / "lmaps.toml").read_text()
    (study / "lmaps.toml").write_text(f'[navigation]\nplan = "{BOX}"\nlatency_ms = 30.0\n\n{draft}')
    out = study.parent / "out"
    r = runner.invoke(app, ["pipeline", str(study), "-o", str(out), "--quiet", "--json"])
    assert r.exit_code == 0, r.output
    return out


pipeline = pytest.mark.slow  # whole pipelines: about 30 s


@pipeline
def test_every_milling_recording_gets_a_replay_in_summary_and_report(navigated: Path) -> None:
    summary = json.loads((navigated / "summary.json").read_text())
    page = (navigated / "report.html").read_text()
    for name in MILLING:
        nav = summary["sessions"][name]["navigation"]
        decisions, stored = read_decisions(navigated / name / "decisions.h5")
        assert {k: v for k, v in nav.items() if k != "output"} == stored
        states = sum(nav["states_s"].values())
        # each pose's state holds until the next pose, the last one for a pose period
        span = (decisions.t_ns[-1] - decisions.t_ns[0]) * 1e-9
        period = float(np.median(np.diff(decisions.t_ns))) * 1e-9
        assert states == pytest.approx(span + period, abs=1e-3 * period)
        assert nav["poses"] == decisions.t_ns.size
        assert 0 <= nav["risk_entries_prevented"] <= nav["risk_entries"]
        assert f"Navigation on {name}" in page
        assert (navigated / f"fig-{name}-navigation.png").stat().st_size > 10_000
    # no truth: the map learns of the dura from the contacts alone, and control stops most entries
    assert sum(summary["sessions"][n]["navigation"]["risk_entries"] for n in MILLING) > 0


@pipeline
def test_the_listed_replay_step_reruns_alone_to_the_same_decisions(navigated: Path, tmp_path: Path) -> None:
    steps = (navigated / "report.md").read_text().split("```")[-2].strip().splitlines()
    line = next(s for s in steps if s.startswith("lmaps navigate replay") and "milling-raster" in s)
    args = shlex.split(line)[1:]
    assert "--latency-ms" in args and args[args.index("--latency-ms") + 1] == "30.0"
    args[args.index("-o") + 1] = str(tmp_path / "again.h5")
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    a, _ = read_decisions(tmp_path / "again.h5")
    b, _ = read_decisions(navigated / "milling-raster" / "decisions.h5")
    assert np.array_equal(a.state, b.state) and np.array_equal(a.reason, b.reason)
    assert np.array_equal(a.risk_clearance_mm, b.risk_clearance_mm)


@pipeline
def test_a_plan_that_leaves_no_working_volume_fails_before_anything_is_written(tmp_path: Path) -> None:
    out = tmp_path / "out"
    # the sample truth's bone is 3 mm thick: the 2 mm margin and the tool radius leave nothing
    r = runner.invoke(
        app,
        ["pipeline", str(SAMPLES), "-o", str(out), "--quiet", "--plan", str(SAMPLES / "milling-raster" / "truth.h5")],
    )
    assert r.exit_code == 2
    assert "leave nothing of the working volume" in r.output and len(r.output.strip().splitlines()) == 1
    assert not out.exists()
    r = runner.invoke(app, ["pipeline", str(SAMPLES), "-o", str(out), "--quiet", "--plan", str(tmp_path / "none.nrrd")])
    assert r.exit_code == 3 and "does not exist" in r.output and not out.exists()


def test_the_navigation_table_is_read_and_checked(tmp_path: Path) -> None:
    (tmp_path / "plans").mkdir()
    (tmp_path / "plans" / "p.h5").write_bytes(b"")
    spec = parse_navigation({"plan": "plans/p.h5", "risk": ["dura", "nerve"], "safety": 1}, tmp_path, "m.toml")
    assert spec == NavigationSpec(str(tmp_path / "plans" / "p.h5"), risk=("dura", "nerve"), safety=1.0)
    assert parse_navigation({"plan": BOX}, tmp_path, "m.toml").outside_off  # the approach is OFF
    bad = [
        ({}, "needs a plan"),
        ({"plan": BOX, "margin": 2}, "unknown key 'margin'"),
        ({"plan": 3}, "navigation.plan"),
        ({"plan": BOX, "risk": "dura"}, "navigation.risk"),
        ({"plan": BOX, "risk": []}, "navigation.risk"),
        ({"plan": BOX, "safety": -1}, "navigation.safety"),
        ({"plan": BOX, "latency_ms": True}, "navigation.latency_ms"),
        ({"plan": BOX, "outside_off": "yes"}, "navigation.outside_off"),
    ]
    for table, message in bad:
        with pytest.raises(InputError, match=message):
            parse_navigation(table, tmp_path, "m.toml")
    with pytest.raises(FormatError, match="does not exist"):
        parse_navigation({"plan": "missing.nrrd"}, tmp_path, "m.toml")


def test_a_manifest_names_the_file_of_a_bad_navigation_table(tmp_path: Path) -> None:
    m = tmp_path / "lmaps.toml"
    m.write_text(
        '[navigation]\nplan = "box:0,0,0,1,1,1"\nsafety = "2"\n\n[[recording]]\nname = "a"\n'
        'role = "milling"\ninputs = ["a.mcap"]\n'
    )
    (tmp_path / "a.mcap").write_bytes(b"")
    with pytest.raises(InputError, match=r"lmaps\.toml: navigation\.safety: expected a number >= 0, got '2'"):
        load_manifest(m)


@pytest.mark.parametrize("voxel", ["0", "-1", "nan"])
def test_a_bad_voxel_size_is_refused_not_replaced(tmp_path: Path, voxel: str) -> None:
    out = tmp_path / "out"
    r = runner.invoke(app, ["pipeline", str(SAMPLES), "-o", str(out), "--quiet", f"--voxel={voxel}"])
    assert r.exit_code == 2 and "--voxel must be a positive number of mm" in r.output and not out.exists()
