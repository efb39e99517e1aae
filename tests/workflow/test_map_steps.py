"""The map steps (info, query, view) called from Python, and their command lines through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import FormatError, InputError
from lmaps.formats.map_file import read_volumes, write_map
from lmaps.formats.provenance import Provenance
from lmaps.mapping.grid import Grid
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.workflow.maps import (
    MapInfoOptions,
    MapQueryOptions,
    MapViewOptions,
    map_info,
    map_query,
    map_view,
)

runner = CliRunner()

# The keys `lmaps map info --json` has always printed.
INFO_KEYS = {
    "grid", "labels", "settings", "voxels_known", "runs", "runs_per_known_voxel", "history_bytes",
    "time_s", "views", "insert_report", "volumes", "provenance",
}


@pytest.fixture
def a_map(tmp_path: Path) -> tuple[Path, VoxelMap]:
    """Bone at t=0 around (6.5, 6.5, 6.5), then dura one voxel along +x at t=1 (1 mm voxels)."""
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (12, 12, 12)))
    m.insert(2, 0.0, (6.5, 6.5, 6.5), (1, 0, 0))
    m.insert(3, 1.0, (7.5, 6.5, 6.5), (1, 0, 0))
    path = tmp_path / "m.h5"
    write_map(path, m, Provenance.capture({}, command_line="lmaps build ..."))
    return path, m


def cli_json(argv: tuple[str, ...]) -> dict[str, object]:
    assert argv[0] == "lmaps"
    r = runner.invoke(app, [*argv[1:], "--json"])
    assert r.exit_code == 0, r.output
    out: dict[str, object] = json.loads(r.stdout)
    return out


def test_map_info_counts_what_the_map_holds(a_map: tuple[Path, VoxelMap]) -> None:
    path, m = a_map
    r = map_info(MapInfoOptions(map=path))
    h = m.histories()
    assert r.grid.shape == (12, 12, 12) and r.grid.voxels == 1728
    assert [lab.name for lab in r.labels] == ["unknown", "empty", "bone", "dura"]
    assert r.voxels_known == int(h.known().sum()) and r.runs == h.n_runs
    assert r.settings.level == "opt1+2" and r.time_s.first == 0.0 and r.time_s.last == 1.0
    for view in ("first", "ptm", "tfm"):
        assert sum(r.views[view].values()) == 1728
        assert r.views[view]["unknown"] == 1728 - r.voxels_known
    assert r.views["first"]["bone"] > 0 and r.views["tfm"]["dura"] > 0
    assert r.insert_report.entries == 2 and r.provenance.command_line == "lmaps build ..."
    assert set(r.to_json()) == INFO_KEYS
    assert MapInfoOptions(map=path).to_argv() == ("lmaps", "map", "info", str(path))
    assert cli_json(MapInfoOptions(map=path).to_argv()) == json.loads(json.dumps(r.to_json()))


def test_map_query_gives_the_label_of_each_projection(a_map: tuple[Path, VoxelMap]) -> None:
    path, _ = a_map
    first = map_query(MapQueryOptions(map=path, at=(7.0, 6.5, 6.5), mode="first"))
    assert (first.label, first.code, first.shape, first.time_s) == ("bone", 2, "tool", 1.0)
    assert first.voxels > 0 and first.clipped == 0
    # at t=0.5 only the bone entry exists; the hierarchy puts bone above everything else
    early = map_query(MapQueryOptions(map=path, at=(6.5, 6.5, 6.5), time=0.5))
    assert early.label == "bone" and early.time_s == 0.5
    active = map_query(MapQueryOptions(map=path, at=(7.5, 6.5, 6.5), direction=(1.0, 0.0, 0.0), mode="last"))
    assert active.shape == "active" and active.label == "dura"
    options = MapQueryOptions(map=path, at=(7.5, 6.5, 6.5), direction=(1.0, 0.0, 0.0), mode="last")
    assert options.to_argv() == (
        "lmaps", "map", "query", str(path), "--at", "7.5,6.5,6.5", "--direction", "1.0,0.0,0.0", "--mode", "last",
    )
    assert cli_json(options.to_argv()) == active.to_json()


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"fusion": "mean"}, "unknown fusion 'mean'"),
        ({"direction": (0.0, 0.0, 0.0)}, "must not be zero"),
        ({"direction": (np.nan, 0.0, 0.0)}, "must be finite"),
        ({"time": float("inf")}, "finite number of seconds"),
        ({"at": (900.0, 900.0, 900.0)}, r"--at 900,900,900: the tool there lies wholly outside"),
        ({"mode": "sideways"}, "unknown projection"),
    ],
)
def test_map_query_refuses_bad_options(a_map: tuple[Path, VoxelMap], kw: dict[str, object], message: str) -> None:
    path, _ = a_map
    options = {"map": path, "at": (6.5, 6.5, 6.5), **kw}
    with pytest.raises(InputError, match=message):
        map_query(MapQueryOptions(**options))  # type: ignore[arg-type]


def test_map_view_writes_the_projection_and_its_command_line(a_map: tuple[Path, VoxelMap], tmp_path: Path) -> None:
    path, m = a_map
    options = MapViewOptions(map=path, view="ptm", output=tmp_path / "ptm.h5")
    r = map_view(options)
    assert r.output == tmp_path / "ptm.h5" and r.to_json() == {"output": str(tmp_path / "ptm.h5"), "view": "ptm"}
    grid, labels, vols = read_volumes(r.output)
    assert grid == m.grid and labels == m.labels and set(vols) == {"ptm"}
    np.testing.assert_array_equal(vols["ptm"].ravel(), project(m.histories(), "ptm"))
    assert sum(r.counts.values()) == m.grid.n_voxels and r.counts["bone"] == int((vols["ptm"] == 2).sum())
    import h5py

    with h5py.File(r.output) as f:
        assert f.attrs["command_line"] == options.command_line()
    assert options.to_argv() == ("lmaps", "map", "view", str(path), "--view", "ptm", "-o", str(tmp_path / "ptm.h5"))
    at_options = MapViewOptions(map=path, view="at", time=0.5, output=tmp_path / "at.h5")
    res = runner.invoke(app, list(at_options.to_argv()[1:]))
    assert res.exit_code == 0 and res.stdout.strip() == str(tmp_path / "at.h5")
    _, _, at = read_volumes(tmp_path / "at.h5")
    np.testing.assert_array_equal(at["at"].ravel(), project(m.histories(), "at", 0.5))


def test_map_view_refuses_an_unknown_view_and_overwriting_its_input(
    a_map: tuple[Path, VoxelMap], tmp_path: Path
) -> None:
    path, _ = a_map
    with pytest.raises(InputError, match="unknown projection 'sideways'"):
        map_view(MapViewOptions(map=path, view="sideways", output=tmp_path / "x.h5"))
    with pytest.raises(FormatError, match="overwrite an input"):
        map_view(MapViewOptions(map=path, output=path))
    assert not (tmp_path / "x.h5").exists()
    with pytest.raises(FormatError, match="no such file"):
        map_info(MapInfoOptions(map=tmp_path / "missing.h5"))
