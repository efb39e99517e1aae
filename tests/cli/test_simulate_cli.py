from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.map_file import read_map, read_timeline, write_volume
from lmaps.formats.provenance import Provenance

runner = CliRunner()


def test_simulate_then_score_json(tmp_path: Path) -> None:
    run = tmp_path / "run.h5"
    r = runner.invoke(
        app,
        [
            "simulate",
            "--path",
            "raster",
            "--exploration",
            "partial",
            "--contacts",
            "50",
            "--opt",
            "2",
            "-o",
            str(run),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    sim = json.loads(r.stdout)
    assert sim["contacts"] == 50 and sim["level"] == "opt2"
    r = runner.invoke(app, ["score", str(run), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["ptm"]["correct"] == sim["ptm"]["correct"] and s["tfm"]["incorrect"] == sim["tfm"]["incorrect"]
    assert s["ptm"]["incorrect"] == 0  # Opt 2 on a raster keeps the PTM exact before the dura is reached
    mf = read_map(run)
    assert mf.map.settings.level == "opt2" and set(mf.volumes) == {"initial", "final"}
    tl = read_timeline(run)
    assert tl["positions_mm"].shape == (len(tl["times_s"]), 3)
    assert mf.provenance.parameters["exploration"] == "partial"


def test_score_with_a_separate_truth_and_bad_truths(tmp_path: Path) -> None:
    run = tmp_path / "run.h5"
    assert (
        runner.invoke(app, ["simulate", "--path", "brownian", "--seed", "1", "-o", str(run)]).exit_code == 0
    )
    mf = read_map(run)
    truth = tmp_path / "truth.h5"
    write_volume(truth, mf.map.grid, mf.map.labels, {"final": mf.volumes["final"]}, Provenance.capture({}))
    r = runner.invoke(app, ["score", str(run), "--truth", str(truth), "--json"])
    assert r.exit_code == 0, r.output
    assert set(json.loads(r.stdout)) == {"tfm"}
    small = tmp_path / "small.h5"
    from lmaps.mapping.grid import Grid

    write_volume(
        small,
        Grid((0, 0, 0), 1.0, (4, 4, 4)),
        mf.map.labels,
        {"final": np.ones((4, 4, 4), np.uint8)},
        Provenance.capture({}),
    )
    r = runner.invoke(app, ["score", str(run), "--truth", str(small)])
    assert r.exit_code == 2 and "does not match" in r.output


def test_simulate_on_a_given_environment_and_path(tmp_path: Path) -> None:
    from lmaps.simulation.environment import layered_block

    env = layered_block((10.0, 10.0, 10.0), 1.0, (("empty", 4.0), ("bone", 6.0)))
    vol = tmp_path / "ct.h5"
    write_volume(vol, env.grid, env.labels, {"initial": env.volume}, Provenance.capture({}))
    path = tmp_path / "path.csv"
    xs = np.arange(0.5, 10, 1.0)
    path.write_text("x,y,z\n" + "".join(f"{x},5.5,6.5\n" for x in xs))
    r = runner.invoke(
        app,
        [
            "simulate",
            "--path",
            "file",
            "--path-file",
            str(path),
            "--environment",
            str(vol),
            "--exploration",
            "path",
            "-o",
            str(tmp_path / "run.h5"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["steps"] == xs.size
    path.write_text("x,y\n1,2\n")
    r = runner.invoke(
        app, ["simulate", "--path", "file", "--path-file", str(path), "-o", str(tmp_path / "x.h5")]
    )
    assert r.exit_code == 3 and "x, y, z" in r.output


@pytest.mark.slow
def test_experiment_paper_writes_the_report(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    r = runner.invoke(
        app, ["experiment", "paper", "--out", str(out), "--seeds", "2", "--no-sensitivity", "--quiet"]
    )
    assert r.exit_code == 0, r.output
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 48  # 2 paths x 2 explorations x 6 columns (the paper's four, Opt 1+2+3, votes) x 2 views
    keys = {
        "path",
        "exploration",
        "level",
        "view",
        "correct",
        "incorrect",
        "paper_correct",
        "paper_incorrect",
    }
    assert all(keys <= set(row) for row in rows)
    assert all("correct_sd" in row for row in rows if row["path"] == "brownian")
    page = (out / "report.html").read_text()
    assert "data:image/png;base64," in page and "Table 3" in page and "Table 4" in page
    assert "src='fig" not in page  # self-contained
    md = (out / "report.md").read_text()
    assert "| PTM (partial) |" in md
