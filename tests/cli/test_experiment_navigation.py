"""`lmaps experiment navigation` on a few small cases (the workflow with a small setup)."""

from __future__ import annotations

import importlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.simulation import navigation_loop as nl

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

# the module, not the function lmaps.workflow exports under the same name
en = importlib.import_module("lmaps.workflow.experiment_navigation")

runner = CliRunner()
SMALL = nl.NavigationSetup(
    block_mm=(14.0, 14.0, 16.0),
    voxel_mm=1.0,
    air_mm=5.0,
    bone_mm=4.0,
    window_mm=(3.0, 3.0, 11.0, 11.0),
    feed_mm_s=80.0,
    safety_mm=0.0,
)


@pytest.fixture
def small(monkeypatch: pytest.MonkeyPatch) -> None:
    def setup(self: en.ExperimentNavigationOptions) -> Any:
        return replace(SMALL, safety_mm=self.safety_mm, warning_mm=self.warning_mm)

    monkeypatch.setattr(en.ExperimentNavigationOptions, "setup", setup)


def test_results_json_rows_and_report(tmp_path: Path, small: None) -> None:
    out = tmp_path / "nav"
    r = runner.invoke(
        app,
        [
            "experiment",
            "navigation",
            "--out",
            str(out),
            "--seeds",
            "2",
            "--latency-ms",
            "0,20",
            "--registration-mm",
            "0,2",
            "--safety-mm",
            "0",
            "--quiet",
        ],
    )
    assert r.exit_code == 0, r.output
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 4 * 2 * 2 * 2  # none, plan, map, registered x seeds x latencies x errors
    keys = {
        "controller",
        "registration_mm",
        "seed",
        "latency_ms",
        "dura_removed",
        "bone_planned",
        "bone_removed",
        "bone_in_plan",
        "time_off_s",
        "false_cutoffs",
    }
    assert all(set(row) == keys for row in rows)
    assert {row["controller"] for row in rows} == {"none", "plan", "map", "registered"}
    assert all(isinstance(row[k], int) for row in rows for k in ("dura_removed", "bone_removed", "false_cutoffs"))
    assert all(row["dura_removed"] > 0 for row in rows if row["controller"] == "none")
    assert all(row["dura_removed"] == 0 for row in rows if row["controller"] == "plan" and row["registration_mm"] == 0)
    page = (out / "report.html").read_text()
    assert "targets, checked" in page and "data:image/png;base64" in page
    assert "2 mm, 20 ms: map removes" in r.stdout  # the checks printed
    assert (out / "fig-navigation-metrics.png").stat().st_size > 0


def test_json_summary(tmp_path: Path, small: None) -> None:
    r = runner.invoke(
        app,
        [
            "experiment",
            "navigation",
            "--out",
            str(tmp_path),
            "--seeds",
            "1",
            "--latency-ms",
            "20",
            "--registration-mm",
            "0",
            "--safety-mm",
            "0",
            "--json",
            "--quiet",
        ],
    )
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["targets"] == 2 and len(doc["checks"]) == 2 and "rows" not in doc  # 0 mm: map, registered
    assert [c["claim"].split(": ")[1].split()[0] for c in doc["checks"]] == ["map", "registered"]


def test_confusion_file(tmp_path: Path, small: None) -> None:
    c = tmp_path / "c.csv"
    np.savetxt(c, np.eye(4), delimiter=",")
    r = runner.invoke(
        app,
        [
            "experiment",
            "navigation",
            "--out",
            str(tmp_path / "o"),
            "--seeds",
            "1",
            "--latency-ms",
            "0",
            "--registration-mm",
            "0",
            "--safety-mm",
            "0",
            "--confusion-file",
            str(c),
            "--quiet",
        ],
    )
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--latency-ms", "-5"], "--latency-ms: -5.0 is not a finite number >= 0"),
        (["--latency-ms", "fast"], "give numbers separated by commas"),
        (["--registration-mm", "1,1"], "repeated"),
        (["--seeds", "0"], "--seeds must be at least 1"),
        (["--confusion", "1.5"], "--confusion must be a probability"),
        (["--safety-mm", "-1"], "safety margin must be a finite number >= 0"),
        (["--safety-mm", "4"], "must not be smaller than the safety margin"),
        (["--confusion-file", "nope.csv"], "no such file"),
    ],
)
def test_bad_input_one_line_exit_2(tmp_path: Path, args: list[str], message: str) -> None:
    r = runner.invoke(app, ["experiment", "navigation", "--out", str(tmp_path), *args])
    assert r.exit_code == 2, r.output
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_a_bad_confusion_matrix_is_refused(tmp_path: Path) -> None:
    c = tmp_path / "c.csv"
    np.savetxt(c, np.ones((3, 3)) / 3, delimiter=",")
    r = runner.invoke(app, ["experiment", "navigation", "--out", str(tmp_path / "o"), "--confusion-file", str(c)])
    assert r.exit_code == 2 and "4 x 4 matrix" in r.stderr, r.output
