from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.mapping.labels import EMPTY, UNKNOWN
from lmaps.simulation.environment import layered_block
from lmaps.simulation.experiment import (
    PaperSetup,
    build_maps,
    check_conclusions,
    run_experiment,
    score_run,
    summarise,
)
from lmaps.simulation.miller import SensorModel, simulate, true_readings_and_removal
from lmaps.simulation.paper_tables import PAPER
from lmaps.simulation.paths import brownian_path, raster_path

SMALL = PaperSetup(
    block_mm=(12.0, 12.0, 12.0), air_mm=4.0, bone_mm=3.0, contacts=30, brownian_max_steps=200_000
)


def test_layered_block_has_the_stated_layers() -> None:
    env = layered_block()
    assert env.counts() == {"unknown": 0, "empty": 20 * 1600, "bone": 6 * 1600, "dura": 14 * 1600}
    assert env.volume[0, 0, -1] == EMPTY and env.volume[0, 0, 0] == env.labels.code("dura")


@pytest.mark.parametrize(
    ("kind", "expl"),
    [("raster", "partial"), ("raster", "complete"), ("brownian", "partial"), ("brownian", "complete")],
)
def test_step_loop_equals_the_vectorised_oracle(kind: str, expl: str) -> None:
    env = SMALL.environment()
    run = simulate(env, SMALL.path(kind, 5), shapes=SMALL.shapes, exploration=expl, contacts=SMALL.contacts)
    readings, removal = true_readings_and_removal(env, run.positions, SMALL.shapes)
    np.testing.assert_array_equal(readings, run.true_readings)
    material = env.material.ravel()
    np.testing.assert_array_equal(np.minimum(removal, run.steps)[material], run.removal_step[material])


def test_stopping_rules() -> None:
    env = SMALL.environment()
    part = simulate(env, SMALL.path("raster"), shapes=SMALL.shapes, exploration="partial", contacts=30)
    assert part.stopped == "partial" and part.contacts == 30 and part.readings[-1] != EMPTY
    done = simulate(env, SMALL.path("raster"), shapes=SMALL.shapes, exploration="complete")
    assert done.stopped == "complete"
    assert not np.any(done.final != EMPTY)  # the block is gone
    before = simulate(env, SMALL.path("raster")[: done.steps - 1], shapes=SMALL.shapes, exploration="path")
    assert np.any(before.final != EMPTY)  # one step earlier it was not


def test_paths_are_reproducible_and_inside_the_box() -> None:
    a = brownian_path((0, 0, 0), (10, 10, 10), 5000, step_mm=2.0, seed=3)
    b = brownian_path((0, 0, 0), (10, 10, 10), 5000, step_mm=2.0, seed=3)
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0 and a.max() <= 10
    assert abs(np.sqrt(np.mean(np.sum(np.diff(a[:2000], axis=0) ** 2, axis=1))) - 2.0) < 0.15
    r = raster_path((0, 0, 0), (10, 10, 4), line_offset_mm=1.6875, step_mm=2.0, layer_step_mm=2.0)
    ys = np.unique(r[:, 1])
    np.testing.assert_allclose(np.diff(ys)[:-1], 1.6875)
    assert np.all(np.linalg.norm(np.diff(r, axis=0), axis=1) <= 2.0 + 1e-9)  # no jumps


def test_misclassification_and_position_noise() -> None:
    env = SMALL.environment()
    n = len(env.labels)
    conf = np.full((n, n), 0.1)
    np.fill_diagonal(conf, 1 - 0.1 * (n - 1))
    run = simulate(
        env,
        SMALL.path("brownian", 1),
        shapes=SMALL.shapes,
        exploration="complete",
        sensor=SensorModel(confusion=conf, position_noise_mm=0.3, seed=2),
    )
    wrong = np.mean(run.readings != run.true_readings)
    assert abs(wrong - 0.3) < 0.03  # 3 of 4 off-diagonal cells of 0.1 each
    err = run.map_positions - run.positions
    assert abs(err.std() - 0.3) < 0.02
    with pytest.raises(InputError, match="confusion"):
        SensorModel(confusion=np.ones((3, 3)))


def test_scores_never_count_unknown_voxels() -> None:
    env = SMALL.environment()
    run = simulate(env, SMALL.path("raster"), shapes=SMALL.shapes, exploration="partial", contacts=30)
    for level, m in build_maps(env, run, SMALL.shapes).items():
        ptm, tfm = score_run(m, run)
        known = int(m.histories().known().sum())
        assert ptm.known == tfm.known == known < env.grid.n_voxels, level
        assert ptm.confusion[:, UNKNOWN].sum() == 0


def test_a_second_air_pass_makes_the_complete_tfm_exact() -> None:
    """After a complete exploration the block is empty; passing the same path again enters
    empty everywhere the shapes reach, so the Opt 1+2 TFM equals the final environment."""
    env = SMALL.environment()
    first = simulate(env, SMALL.path("raster"), shapes=SMALL.shapes, exploration="complete")
    twice = np.concatenate([first.positions, first.positions])
    run = simulate(env, twice, shapes=SMALL.shapes, exploration="path")
    m = build_maps(env, run, SMALL.shapes, ["opt1+2"])["opt1+2"]
    _, tfm = score_run(m, run)
    assert tfm.incorrect == 0 and tfm.correct == tfm.known > 0


def test_experiment_structure_on_a_small_grid() -> None:
    results = run_experiment(SMALL, seeds=2)
    rows = summarise(results)
    # paths x explorations x (the paper's four levels, Opt 1+2+3, votes) x views
    assert len(rows) == 2 * 2 * 6 * 2
    assert {r["level"] for r in rows} == {"none", "opt1", "opt2", "opt1+2", "opt1+2+3", "votes"}
    assert all(r["paper_correct"] is None for r in rows if r["level"] in ("opt1+2+3", "votes"))
    # Opt 3 only adds the cut's reading where nothing was entered, and the votes are a PTM of
    # Opt 1+2's map: both TFMs are Opt 1+2's
    for r in rows:
        if r["level"] in ("opt1+2+3", "votes") and r["view"] == "tfm":
            twin = next(x for x in rows if (x["path"], x["exploration"], x["view"], x["level"])
                        == (r["path"], r["exploration"], "tfm", "opt1+2"))
            assert (r["correct"], r["incorrect"]) == (twin["correct"], twin["incorrect"])
    total = SMALL.environment().grid.n_voxels
    for check in check_conclusions(rows, total):
        if "counted voxels agree" in check.claim or "voxels counted" in check.claim:
            assert check.holds, check
    brown = [r for r in rows if r["path"] == "brownian"]
    assert all("correct_sd" in r and r["runs"] == 2 for r in brown)


def test_paper_numbers_match_the_shared_tables() -> None:
    shared = Path(__file__).resolve().parents[3] / "shared" / "paper" / "tables.json"
    if not shared.exists():
        pytest.skip("shared/paper/tables.json is not beside this checkout")
    t = json.loads(shared.read_text())
    for path, key in (("brownian", "table3_brownian"), ("raster", "table4_horizontal_parallel")):
        for expl, short in (("partial", "partial"), ("complete", "complete")):
            for view in ("ptm", "tfm"):
                assert [tuple(x) for x in t[key][f"{view}_{short}"]] == PAPER[path][expl][view]


def test_setup_variants_change_the_environment() -> None:
    env = replace(SMALL, air_mm=6.0).environment()
    assert env.counts()["empty"] == 6 * 144
