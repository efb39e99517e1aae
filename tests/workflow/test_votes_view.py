"""`lmaps map view --view votes` and `lmaps register --view votes`: the reading votes of a map
file from the entries that built it (its /timeline), equal to the core's; refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.map_file import read_volumes, write_map
from lmaps.formats.provenance import Provenance
from lmaps.mapping.votes import count_votes, vote_labels
from lmaps.mapping.voxel_map import MapSettings, VoxelMap
from lmaps.simulation.experiment import PaperSetup
from lmaps.simulation.miller import SensorModel, SimulationRun, simulate

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()


def _map(path: Path, with_timeline: bool = True) -> tuple[VoxelMap, SimulationRun]:
    setup = PaperSetup(block_mm=(16.0, 16.0, 16.0), air_mm=6.0, bone_mm=4.0, contacts=40)
    env = setup.environment()
    run = simulate(env, setup.path("brownian", 3), shapes=setup.shapes, sensor=SensorModel(seed=3),
                   exploration="partial", contacts=setup.contacts, dt_s=setup.dt_s, max_steps=20_000)
    m = VoxelMap(env.grid, env.labels, MapSettings.from_level("opt1+2", setup.shapes))
    m.insert_batch(run.readings, run.times, run.map_positions, run.directions)
    timeline = {"times_s": run.times, "positions_mm": run.map_positions, "directions": run.directions,
                "labels": np.asarray(run.readings, np.uint8)} if with_timeline else None
    write_map(path, m, Provenance.capture({}), timeline=timeline)
    return m, run


def test_map_view_votes_equals_the_core_on_the_map_timeline(tmp_path: Path) -> None:
    m, run = _map(tmp_path / "m.h5")
    out = tmp_path / "v.h5"
    r = runner.invoke(app, ["map", "view", str(tmp_path / "m.h5"), "--view", "votes", "-o", str(out)])
    assert r.exit_code == 0, r.output
    got = read_volumes(out)[2]["votes"]
    votes = count_votes(m.stencils, len(m.labels.names), run.readings, run.map_positions, run.directions)
    want = vote_labels(votes, m.labels)
    np.testing.assert_array_equal(np.asarray(got).reshape(-1), want)
    assert (want != 0).sum() > 100


def test_votes_need_the_timeline_and_bad_views_name_votes(tmp_path: Path) -> None:
    _map(tmp_path / "m.h5", with_timeline=False)
    out = tmp_path / "v.h5"
    r = runner.invoke(app, ["map", "view", str(tmp_path / "m.h5"), "--view", "votes", "-o", str(out)])
    assert r.exit_code == 3 and "lmaps build" in r.output and len(r.output.strip().splitlines()) == 1
    assert not out.exists()
    r = runner.invoke(app, ["map", "view", str(tmp_path / "m.h5"), "--view", "vote", "-o", str(out)])
    assert r.exit_code == 2 and "votes" in r.output


def test_stored_votes_give_the_view_the_timeline_gives_and_damaged_ones_are_refused(tmp_path: Path) -> None:
    import h5py

    from lmaps.formats.map_file import read_votes

    m, run = _map(tmp_path / "counted.h5")
    votes = count_votes(m.stencils, len(m.labels.names), run.readings, run.map_positions, run.directions)
    write_map(tmp_path / "stored.h5", m, Provenance.capture({}), votes=votes)  # votes, no timeline
    back = read_votes(tmp_path / "stored.h5")
    assert back is not None and back.entries == run.steps
    np.testing.assert_array_equal(back.counts, votes.counts)
    np.testing.assert_array_equal(back.cut_reading, votes.cut_reading)
    np.testing.assert_array_equal(back.seen, votes.seen)
    assert back.cut_entry is not None and votes.cut_entry is not None
    np.testing.assert_array_equal(back.cut_entry, votes.cut_entry)
    views = []
    for name in ("counted", "stored"):
        out = tmp_path / f"v-{name}.h5"
        r = runner.invoke(app, ["map", "view", str(tmp_path / f"{name}.h5"), "--view", "votes", "-o", str(out)])
        assert r.exit_code == 0, r.output
        views.append(np.asarray(read_volumes(out)[2]["votes"]))
    np.testing.assert_array_equal(views[0], views[1])
    with h5py.File(tmp_path / "stored.h5", "r+") as f:
        f["votes/voxel"][0] = m.grid.n_voxels + 5  # beyond the grid
    out = tmp_path / "v-bad.h5"
    r = runner.invoke(app, ["map", "view", str(tmp_path / "stored.h5"), "--view", "votes", "-o", str(out)])
    assert r.exit_code == 3 and "/votes/voxel" in r.output and len(r.output.strip().splitlines()) == 1
    assert not out.exists()


def test_the_kept_cut_entries_read_back_and_damaged_ones_are_refused(tmp_path: Path) -> None:
    import h5py

    from lmaps.errors import FormatError
    from lmaps.formats.map_file import read_cut_entries
    from lmaps.mapping.votes import VoteCounter

    m, run = _map(tmp_path / "m.h5")
    votes = count_votes(m.stencils, len(m.labels.names), run.readings, run.map_positions, run.directions)
    oracle = VoteCounter(m.stencils, len(m.labels.names))
    oracle.add(run.readings, run.map_positions, run.directions, method="numpy")
    write_map(tmp_path / "stored.h5", m, Provenance.capture({}), votes=votes)
    got = read_cut_entries(tmp_path / "stored.h5")
    assert got is not None and got[1] == run.steps
    np.testing.assert_array_equal(got[0], oracle.cut_entries())
    assert read_cut_entries(tmp_path / "m.h5") is None  # no /votes: counted again where needed
    with h5py.File(tmp_path / "stored.h5", "r+") as f:
        f["votes/cut_entry"][0] = run.steps  # an entry beyond those counted
    with pytest.raises(FormatError, match="cut_entry holds entries outside"):
        read_cut_entries(tmp_path / "stored.h5")

