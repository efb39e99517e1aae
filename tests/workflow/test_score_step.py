"""The simulate and score steps called from Python: a small run scored against known truth,
the score step's refusals (another grid, another label table), and the command lines."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import InputError
from lmaps.formats.map_file import read_map, write_map, write_volume
from lmaps.formats.provenance import Provenance
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.simulation.environment import layered_block
from lmaps.workflow.score import ScoreOptions, score
from lmaps.workflow.simulate import ExperimentPaperOptions, SimulateOptions, experiment_paper, simulate

runner = CliRunner()
SCORE_KEYS = {"correct", "incorrect", "known", "total", "known_share", "labels", "confusion"}
TOOL_RADIUS_MM = 4.5 / 2


def swept_voxels(grid: Grid, points: np.ndarray, radius: float) -> int:
    """Voxels whose centre lies within ``radius`` of any point (the naive tool shape)."""
    idx = np.indices(grid.shape).reshape(3, -1).T
    centres = grid.origin + (idx + 0.5) * grid.voxel_mm
    d = np.linalg.norm(centres[:, None, :] - points[None, :, :], axis=2)
    return int((d <= radius + 1e-9).any(axis=1).sum())


@pytest.fixture
def air_run(tmp_path: Path) -> tuple[SimulateOptions, np.ndarray]:
    """A 12 mm block, air above z = 4 mm, and a three-point path in air along x."""
    env = layered_block((12.0, 12.0, 12.0), 1.0, (("empty", 8.0), ("bone", 4.0)))
    write_volume(tmp_path / "env.h5", env.grid, env.labels, {"initial": env.volume}, Provenance.capture({}))
    points = np.array([[4.5, 6.5, 8.5], [5.5, 6.5, 8.5], [6.5, 6.5, 8.5]])
    (tmp_path / "path.csv").write_text("x,y,z\n" + "".join(f"{x},{y},{z}\n" for x, y, z in points))
    options = SimulateOptions(
        output=tmp_path / "run.h5",
        path="file",
        path_file=tmp_path / "path.csv",
        environment=tmp_path / "env.h5",
        exploration="path",
        opt="none",
    )
    return options, points


def test_a_run_in_air_maps_exactly_the_swept_tool_and_scores_it(air_run: tuple[SimulateOptions, np.ndarray]) -> None:
    options, points = air_run
    r = simulate(options)
    grid = Grid((0.0, 0.0, 0.0), 1.0, (12, 12, 12))
    known = swept_voxels(grid, points, TOOL_RADIUS_MM)
    assert known > 57  # one sphere of 4.5 mm at 1 mm voxels covers 57 voxel centres
    assert (r.steps, r.contacts, r.level) == (3, 0, "none")
    assert (r.ptm.correct, r.ptm.incorrect) == (known, 0) and (r.tfm.correct, r.tfm.incorrect) == (known, 0)
    mf = read_map(options.output)
    assert set(mf.volumes) == {"initial", "final"} and mf.provenance.command_line == options.command_line()
    s = score(ScoreOptions(map=options.output))
    assert s.ptm is not None and s.tfm is not None and s.truth == options.output
    assert (s.ptm.correct, s.ptm.incorrect, s.ptm.known, s.ptm.total) == (known, 0, known, 1728)
    assert s.ptm.known_share == pytest.approx(known / 1728)
    expected = np.zeros((4, 4), np.int64)
    expected[1, 1] = known  # every known voxel is empty in the truth and in the map
    np.testing.assert_array_equal(s.tfm.confusion, expected)
    out = s.to_json()
    assert set(out) == {"ptm", "tfm"} and set(out["ptm"]) == SCORE_KEYS


def test_simulate_and_score_command_lines_give_the_same_results(air_run: tuple[SimulateOptions, np.ndarray]) -> None:
    options, _ = air_run
    r = simulate(options)
    argv = options.to_argv()
    assert argv == (
        "lmaps", "simulate", "-o", str(options.output), "--path", "file", "--exploration", "path", "--opt", "none",
        "--path-file", str(options.path_file), "--environment", str(options.environment),
    )
    res = runner.invoke(app, [*argv[1:], "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == json.loads(json.dumps(r.to_json()))
    so = ScoreOptions(map=options.output)
    assert so.to_argv() == ("lmaps", "score", str(options.output))
    res = runner.invoke(app, [*so.to_argv()[1:], "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == json.loads(json.dumps(score(so).to_json()))


def test_simulate_refuses_bad_options(tmp_path: Path) -> None:
    for kw, message in (
        ({"misclassify": float("nan")}, "--misclassify must be a probability"),
        ({"seed": -1}, "--seed must be a non-negative"),
        ({"path": "spiral"}, "unknown path 'spiral'"),
        ({"path": "file"}, "--path file needs --path-file"),
        ({"opt": "3"}, "unknown optimisation level"),
        ({"voxel": 0.0}, "voxel_mm must be a positive number"),
    ):
        with pytest.raises(InputError, match=message):
            simulate(SimulateOptions(output=tmp_path / "x.h5", **kw))  # type: ignore[arg-type]
    assert not list(tmp_path.iterdir())


@pytest.fixture
def hand_map(tmp_path: Path) -> tuple[Path, VoxelMap]:
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (12, 12, 12)))
    m.insert(2, 0.0, (6.5, 6.5, 6.5), (1, 0, 0))
    m.insert(3, 1.0, (7.5, 6.5, 6.5), (1, 0, 0))
    write_map(tmp_path / "m.h5", m, Provenance.capture({}))
    return tmp_path / "m.h5", m


def test_score_counts_each_wrong_voxel(hand_map: tuple[Path, VoxelMap], tmp_path: Path) -> None:
    path, m = hand_map
    h = m.histories()
    ptm = project(h, "ptm").reshape(m.grid.shape)
    tfm = project(h, "tfm").reshape(m.grid.shape)
    final = tfm.copy()
    dura = np.flatnonzero(tfm.ravel() == 3)[:5]  # five voxels the map calls dura are bone in truth
    final.flat[dura] = 2
    final[final == 0] = 1  # unknown voxels are not counted, whatever the truth says there
    write_volume(tmp_path / "t.h5", m.grid, m.labels, {"initial": ptm, "final": final}, Provenance.capture({}))
    r = score(ScoreOptions(map=path, truth=tmp_path / "t.h5"))
    known = int(h.known().sum())
    assert r.ptm is not None and r.tfm is not None
    assert (r.ptm.correct, r.ptm.incorrect) == (known, 0)
    assert (r.tfm.correct, r.tfm.incorrect, r.tfm.known) == (known - 5, 5, known)
    assert r.tfm.confusion[2, 3] == 5 and r.tfm.confusion.sum() == known
    assert r.truth_volumes == ("initial", "final")
    so = ScoreOptions(map=path, truth=tmp_path / "t.h5")
    assert so.to_argv() == ("lmaps", "score", str(path), "--truth", str(tmp_path / "t.h5"))
    res = runner.invoke(app, [*so.to_argv()[1:], "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout) == json.loads(json.dumps(r.to_json()))


def test_score_uses_the_views_the_truth_has(hand_map: tuple[Path, VoxelMap], tmp_path: Path) -> None:
    path, m = hand_map
    vol = np.ones(m.grid.shape, np.uint8)
    write_volume(tmp_path / "final.h5", m.grid, m.labels, {"final": vol}, Provenance.capture({}))
    r = score(ScoreOptions(map=path, truth=tmp_path / "final.h5"))
    assert r.ptm is None and r.tfm is not None and set(r.to_json()) == {"tfm"}
    write_volume(tmp_path / "one.h5", m.grid, m.labels, {"ct": vol}, Provenance.capture({}))
    r = score(ScoreOptions(map=path, truth=tmp_path / "one.h5"))
    assert r.ptm is not None and r.tfm is not None and r.truth_volumes == ("ct", "ct")
    write_volume(tmp_path / "two.h5", m.grid, m.labels, {"a": vol, "b": vol}, Provenance.capture({}))
    with pytest.raises(InputError, match=r"name the truth volumes 'initial' and 'final'; found \['a', 'b'\]"):
        score(ScoreOptions(map=path, truth=tmp_path / "two.h5"))
    with pytest.raises(InputError, match="has no ground-truth volumes; give --truth"):
        score(ScoreOptions(map=path))


@pytest.mark.parametrize(
    ("grid", "labels", "message"),
    [
        (Grid((1.0, 0.0, 0.0), 1.0, (12, 12, 12)), None, r"truth grid .* does not match the grid of"),
        (Grid((0.0, 0.0, 0.0), 0.5, (12, 12, 12)), None, r"at 0\.5 mm .* does not match"),
        (Grid((0.0, 0.0, 0.0), 1.0, (12, 12, 11)), None, r"\(12, 12, 11\) .* does not match"),
        (None, LabelTable(("unknown", "empty", "dura", "bone"), (0, 1, 2, 3)), "same names with other codes"),
        (None, LabelTable.from_occupied(["bone", "cartilage"]), r"differ from the labels of .* \(other names\)"),
    ],
)
def test_score_refuses_a_truth_of_another_grid_or_label_table(
    hand_map: tuple[Path, VoxelMap], tmp_path: Path, grid: Grid | None, labels: LabelTable | None, message: str
) -> None:
    path, m = hand_map
    g, lab = grid or m.grid, labels or m.labels
    truth = tmp_path / "other.h5"
    write_volume(truth, g, lab, {"final": np.ones(g.shape, np.uint8)}, Provenance.capture({}))
    with pytest.raises(InputError, match=message) as err:
        score(ScoreOptions(map=path, truth=truth))
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"{truth}: ") and str(path) in text
    res = runner.invoke(app, ["score", str(path), "--truth", str(truth)])
    assert res.exit_code == 2 and res.output.count("\n") == 1 and res.output.startswith("error: ")


def test_experiment_paper_options_and_refusals(tmp_path: Path) -> None:
    options = ExperimentPaperOptions(out=tmp_path / "p", seeds=3, sensitivity=False)
    assert options.to_argv() == ("lmaps", "experiment", "paper", "--out", str(tmp_path / "p"), "--seeds", "3",
                                 "--no-sensitivity")
    with pytest.raises(InputError, match="--seeds must be at least 2"):
        experiment_paper(ExperimentPaperOptions(out=tmp_path / "p", seeds=1))
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="exists and is not a folder"):
        experiment_paper(ExperimentPaperOptions(out=tmp_path / "file"))
    # the command line parses: the same refusal through the CLI
    bad = ExperimentPaperOptions(out=tmp_path / "p", seeds=1, sensitivity=False, sensitivity_seeds=3)
    res = runner.invoke(app, list(bad.to_argv()[1:]))
    assert res.exit_code == 2 and "--seeds must be at least 2" in res.output
    assert not (tmp_path / "p").exists()


@pytest.mark.slow
def test_experiment_paper_on_two_processes_equals_one(tmp_path: Path) -> None:
    """The cases are seeded: on 2 local processes the results and the report's numbers are
    those of the serial run (only the recorded seconds and command line differ)."""
    one = experiment_paper(ExperimentPaperOptions(out=tmp_path / "one", seeds=2, sensitivity_seeds=1))
    two = experiment_paper(ExperimentPaperOptions(out=tmp_path / "two", seeds=2, sensitivity_seeds=1, jobs=2))
    assert one.rows == two.rows and len(one.rows) == 48  # 2 paths x 2 explorations x 6 columns x 2 views
    assert (one.conclusions_held, one.conclusions) == (two.conclusions_held, two.conclusions)
    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("one", "two"))
    assert a == b
    assert ExperimentPaperOptions(out=Path("p"), jobs=2).to_argv()[-2:] == ("--jobs", "2")
    with pytest.raises(InputError, match="--jobs 0"):
        experiment_paper(ExperimentPaperOptions(out=tmp_path / "z", jobs=0))
