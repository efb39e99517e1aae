from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from lmaps.errors import FormatError
from lmaps.formats.map_file import read_map, read_volumes, write_map, write_volume
from lmaps.formats.provenance import Provenance
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.voxel_map import MapSettings, VoxelMap


def sample_map() -> VoxelMap:
    rng = np.random.default_rng(11)
    m = VoxelMap(
        Grid((-5.0, 2.0, 0.5), 0.75, (14, 12, 10)),
        LabelTable.from_occupied(["bone", "dura", "nerve"]),
        MapSettings(True, False, ShapeSpec(3.0, 4.0, 2)),
    )
    n = 80
    p = rng.uniform([-5, 2, 0.5], [5.5, 11, 8], (n, 3))
    m.insert_batch(rng.integers(0, 5, n), np.sort(rng.uniform(0, 9, n)), p, rng.normal(size=(n, 3)))
    return m


def test_map_file_round_trip_is_exact(tmp_path: Path) -> None:
    m = sample_map()
    vol = np.zeros(m.grid.shape, dtype=np.uint8)
    vol[3:5] = 2
    prov = Provenance.capture({"voxel_mm": 0.75}, command_line="lmaps test")
    write_map(tmp_path / "m.h5", m, prov, {"initial": vol})
    back = read_map(tmp_path / "m.h5")
    assert back.map.grid == m.grid and back.map.labels == m.labels and back.map.settings == m.settings
    assert back.map.histories().equals(m.histories())
    assert back.map.report == m.report and back.map.t_last == m.t_last
    assert back.provenance == prov
    np.testing.assert_array_equal(back.volumes["initial"], vol)
    with h5py.File(tmp_path / "m.h5") as f:
        assert f["histories/t_first"].attrs["units"] == "s" and f["grid"].attrs["units"] == "mm"


def test_a_read_map_takes_further_entries_like_the_original(tmp_path: Path) -> None:
    m = sample_map()
    write_map(tmp_path / "m.h5", m, Provenance.capture({}))
    back = read_map(tmp_path / "m.h5").map
    more = (np.array([2, 3, 1]), np.array([10.0, 11.0, 12.0]), np.array([[0, 5, 3], [1, 5, 3], [2, 5, 3.0]]))
    m.insert_batch(*more, np.ones((3, 3)))
    back.insert_batch(*more, np.ones((3, 3)))
    assert back.histories().equals(m.histories())


def test_refuses_other_files_and_newer_versions(tmp_path: Path) -> None:
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(FormatError, match="not a readable HDF5"):
        read_map(tmp_path / "junk.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    with pytest.raises(FormatError, match="not an lmaps file"):
        read_map(tmp_path / "other.h5")
    write_map(tmp_path / "new.h5", sample_map(), Provenance.capture({}))
    with h5py.File(tmp_path / "new.h5", "a") as f:
        f.attrs["lmaps_format_version"] = 99
    with pytest.raises(FormatError, match="newer"):
        read_map(tmp_path / "new.h5")
    with pytest.raises(FormatError, match="no such file"):
        read_map(tmp_path / "missing.h5")


def test_truncated_file_is_a_clear_error(tmp_path: Path) -> None:
    write_map(tmp_path / "m.h5", sample_map(), Provenance.capture({}))
    data = (tmp_path / "m.h5").read_bytes()
    (tmp_path / "cut.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError):
        read_map(tmp_path / "cut.h5")


def test_failed_write_leaves_the_old_file(tmp_path: Path) -> None:
    m = sample_map()
    target = tmp_path / "m.h5"
    write_map(target, m, Provenance.capture({}))
    before = target.read_bytes()
    with pytest.raises(FormatError):
        write_map(target, m, Provenance.capture({}), {"bad": np.zeros((2, 2, 2), dtype=np.uint8)})
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.h5"]


def test_volume_files(tmp_path: Path) -> None:
    g = Grid((0.0, 0.0, 0.0), 1.0, (3, 4, 5))
    vol = np.arange(60, dtype=np.uint8).reshape(3, 4, 5) % 4
    write_volume(tmp_path / "v.h5", g, LabelTable.default(), {"truth": vol}, Provenance.capture({}))
    grid, labels, vols = read_volumes(tmp_path / "v.h5")
    assert grid == g and labels == LabelTable.default()
    np.testing.assert_array_equal(vols["truth"], vol)


def test_grid_of_a_map_without_volumes(tmp_path: Path) -> None:
    from lmaps.formats.map_file import read_grid

    m = sample_map()
    write_map(tmp_path / "m.h5", m, Provenance.capture({}))
    grid, labels = read_grid(tmp_path / "m.h5")
    assert grid == m.grid and labels == m.labels


def test_session_in_other_units_is_refused(tmp_path: Path) -> None:
    from lmaps.formats.session import Session, read_session, write_session
    from lmaps.types import PoseLog

    t = np.arange(3, dtype=np.int64)
    pose = PoseLog(t, np.zeros((3, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    write_session(tmp_path / "s.h5", Session(pose=pose), Provenance.capture({}))
    assert read_session(tmp_path / "s.h5").pose is not None
    with h5py.File(tmp_path / "s.h5", "a") as f:
        f["pose/position"].attrs["units"] = "m"
    with pytest.raises(FormatError, match=r"/pose/position is in 'm'"):
        read_session(tmp_path / "s.h5")
