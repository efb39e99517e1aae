"""The synth steps called from Python, their command lines through the CLI, and a milling
truth.h5 as the score step's truth (what the pipeline does with each milling map)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import FormatError, InputError, LmapsError
from lmaps.formats._hdf5 import file_kind
from lmaps.formats.map_file import read_grid, read_volumes, write_map
from lmaps.formats.provenance import Provenance
from lmaps.formats.truth_file import read_truth, truth_kind
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.workflow.score import ScoreOptions, score
from lmaps.workflow.synth import SynthComplianceOptions, SynthMillingOptions, SynthPivotOptions, synth

runner = CliRunner()
SMALL = ("path.lower_mm=[8.0, 8.0, 9.5]", "path.upper_mm=[10.0, 9.0, 11.0]")


@pytest.fixture(scope="module")
def milling(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "milling"
    r = synth(SynthMillingOptions(output=out, seed=5, sets=SMALL, path="raster"))
    assert [f.name for f in r.files] == ["recording.mcap", "audio.flac", "audio.flac.json", "truth.h5"]
    return out


def test_synth_pivot_writes_the_same_bytes_as_its_command_line(tmp_path: Path) -> None:
    options = SynthPivotOptions(output=tmp_path / "a", seed=3, sets=("pivot.poses=8",))
    r = synth(options)
    assert (r.kind, r.seed, r.output) == ("pivot", 3, tmp_path / "a")
    assert all(f.is_file() for f in r.files) and {f.name for f in r.files} == {"recording.mcap", "truth.h5"}
    assert r.topics.audio is None and r.topics.tf == "/tf"
    assert set(r.to_json()) == {"kind", "seed", "output", "files", "topics"}
    other = dataclasses.replace(options, output=tmp_path / "b")
    argv = other.to_argv()
    assert argv == ("lmaps", "synth", "pivot", "-o", str(tmp_path / "b"), "--seed", "3", "--set", "pivot.poses=8")
    res = runner.invoke(app, [*argv[1:], "--json"])
    assert res.exit_code == 0, res.output
    moved = dataclasses.replace(r, output=other.output, files=tuple(other.output / f.name for f in r.files))
    assert json.loads(res.stdout) == json.loads(json.dumps(moved.to_json()))
    for name in ("recording.mcap", "truth.h5"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    t = read_truth(tmp_path / "a" / "truth.h5")
    assert t.kind == "pivot" and truth_kind(tmp_path / "a" / "truth.h5") == "pivot"


@pytest.mark.parametrize(
    ("options", "error", "message"),
    [
        (SynthPivotOptions(output=Path("x"), seed=-1), InputError, "--seed must be a non-negative"),
        (SynthMillingOptions(output=Path("x"), path="spiral"), InputError, "--path: expected raster or brownian"),
        (SynthPivotOptions(output=Path("x"), sets=("pivot.nope=1",)), InputError, "unknown parameter 'pivot.nope'"),
        (SynthPivotOptions(output=Path("x"), sets=("novalue",)), InputError, "expected SECTION.KEY=VALUE"),
        (SynthComplianceOptions(output=Path("x"), config=Path("missing.toml")), FormatError, "no such file"),
    ],
)
def test_synth_refuses_bad_options_before_writing(
    tmp_path: Path, options: SynthPivotOptions, error: type[LmapsError], message: str
) -> None:
    options = dataclasses.replace(options, output=tmp_path / "out")
    if options.config is not None:
        options = dataclasses.replace(options, config=tmp_path / options.config)
    with pytest.raises(error, match=message):
        synth(options)
    assert not (tmp_path / "out").exists()


def test_a_milling_truth_is_the_truth_of_a_map_on_its_grid(milling: Path, tmp_path: Path) -> None:
    truth = milling / "truth.h5"
    assert file_kind(truth) == "truth" and truth_kind(truth) == "milling"
    assert file_kind(milling / "recording.mcap") is None and truth_kind(milling / "recording.mcap") is None
    with pytest.raises(FormatError, match="is a folder"):
        file_kind(milling)
    grid, labels = read_grid(truth)
    _, _, vols = read_volumes(truth)
    m = VoxelMap(grid, labels)
    # one entry in the air above the block: every voxel it knows is empty at the start
    top = grid.origin + grid.extent_mm * np.array([0.5, 0.5, 1.0]) - np.array([0.0, 0.0, 0.5])
    m.insert(1, 0.0, top, (1.0, 0.0, 0.0))
    write_map(tmp_path / "map.h5", m, Provenance.capture({}))
    r = score(ScoreOptions(map=tmp_path / "map.h5", truth=truth))
    ptm, tfm = r.pair()
    known = int(m.histories().known().sum())
    assert ptm.known == known and ptm.correct == int((vols["initial"].ravel()[m.histories().known()] == 1).sum())
    assert r.truth == truth and tfm.total == grid.n_voxels
    other = VoxelMap(grid.__class__(grid.origin_mm, 1.0, (4, 4, 4)), labels)
    write_map(tmp_path / "coarse.h5", other, Provenance.capture({}))
    with pytest.raises(InputError, match=f"{truth}: truth grid .* does not match the grid of {tmp_path / 'coarse.h5'}"):
        score(ScoreOptions(map=tmp_path / "coarse.h5", truth=truth))
