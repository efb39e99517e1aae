from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from lmaps import __version__
from lmaps.cli.main import app
from lmaps.formats.map_file import read_volumes, write_map
from lmaps.formats.provenance import Provenance
from lmaps.mapping.grid import Grid
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import VoxelMap

runner = CliRunner()


def make_map(path: Path) -> VoxelMap:
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (12, 12, 12)))
    m.insert(2, 0.0, (6.5, 6.5, 6.5), (1, 0, 0))
    m.insert(3, 1.0, (7.5, 6.5, 6.5), (1, 0, 0))
    write_map(path, m, Provenance.capture({}))
    return m


def test_version_and_fast_help() -> None:
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", "from lmaps.cli.main import run; run()", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert time.perf_counter() - t0 < 5  # generous: the point is no numpy/h5py at import
    assert "map" in out.stdout
    mods = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; import lmaps.cli.main; "
            "print(' '.join(sorted(m for m in ('numpy','h5py','scipy','mcap') if m in sys.modules)))",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert mods.stdout.strip() == ""


def test_map_info_json_has_the_stable_fields(tmp_path: Path) -> None:
    m = make_map(tmp_path / "m.h5")
    r = runner.invoke(app, ["map", "info", str(tmp_path / "m.h5"), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["grid"] == {
        "origin_mm": [0.0, 0.0, 0.0],
        "voxel_mm": 1.0,
        "shape": [12, 12, 12],
        "voxels": 1728,
    }
    assert info["voxels_known"] == int(m.histories().known().sum())
    assert info["runs"] == m.histories().n_runs


def test_map_query_and_view(tmp_path: Path) -> None:
    m = make_map(tmp_path / "m.h5")
    r = runner.invoke(
        app, ["map", "query", str(tmp_path / "m.h5"), "--at", "7,6.5,6.5", "--mode", "first", "--json"]
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["label"] == "bone"
    r = runner.invoke(
        app, ["map", "view", str(tmp_path / "m.h5"), "--view", "tfm", "-o", str(tmp_path / "v.h5")]
    )
    assert r.exit_code == 0, r.output
    _, _, vols = read_volumes(tmp_path / "v.h5")
    np.testing.assert_array_equal(vols["tfm"].ravel(), project(m.histories(), "tfm"))


def test_bad_input_is_one_line_and_nonzero(tmp_path: Path) -> None:
    r = runner.invoke(app, ["map", "info", str(tmp_path / "nope.h5")])
    assert r.exit_code == 3
    assert r.output.strip().count("\n") == 0 and "no such file" in r.output
    make_map(tmp_path / "m.h5")
    r = runner.invoke(app, ["map", "query", str(tmp_path / "m.h5"), "--at", "1,2"])
    assert r.exit_code != 0 and "Traceback" not in r.output
    r = runner.invoke(
        app, ["map", "view", str(tmp_path / "m.h5"), "--view", "sideways", "-o", str(tmp_path / "x.h5")]
    )
    assert r.exit_code == 2 and "unknown projection" in r.output
