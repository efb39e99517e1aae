""".vti and .pvd exports read back with VTK's own XML reader (vtk is a test-only dependency)."""

from __future__ import annotations

import json
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import vtk
from numpy.typing import NDArray
from vtk.util.numpy_support import vtk_to_numpy

from lmaps.errors import FormatError, InputError
from lmaps.formats.export_request import ExportRequest, voxel_to_world
from lmaps.formats.export_vtk import label_rgb, write_pvd, write_vti
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN, LabelTable
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.views import change_times, project
from lmaps.mapping.voxel_map import MapSettings, VoxelMap

T0_NS = 1_700_000_000_250_000_000


def sample_map(shape: tuple[int, int, int] = (14, 11, 9), n: int = 60, seed: int = 5) -> VoxelMap:
    """A map on a grid with distinct sizes per axis and an origin off zero, so that an axis
    swap or an offset would show; labels bone, dura and nerve."""
    rng = np.random.default_rng(seed)
    g = Grid((-4.0, 2.5, 1.0), 0.5, shape)
    settings = MapSettings(directional=True, no_refill=False, shapes=ShapeSpec(1.5, 2.0, 2))
    m = VoxelMap(g, LabelTable.from_occupied(["bone", "dura", "nerve"]), settings)
    hi = g.origin + g.extent_mm
    p = rng.uniform(g.origin, hi, (n, 3))
    m.insert_batch(rng.integers(1, 5, n), np.sort(rng.uniform(0, 20, n)), p, rng.normal(size=(n, 3)))
    return m


def rotation_z(deg: float, shift: tuple[float, float, float]) -> NDArray[np.float64]:
    a = np.deg2rad(deg)
    t = np.eye(4)
    t[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    t[:3, 3] = shift
    return t


def read_vti(path: Path) -> Any:
    r = vtk.vtkXMLImageDataReader()
    r.SetFileName(str(path))
    r.Update()
    assert r.GetErrorCode() == 0
    return r.GetOutput()


def cell_labels(img: Any, shape: tuple[int, int, int]) -> NDArray[np.uint8]:
    """VTK's cell array (x fastest) as an (nx, ny, nz) volume."""
    a = vtk_to_numpy(img.GetCellData().GetArray("label"))
    return np.asarray(a.reshape(shape[::-1]).transpose(2, 1, 0), dtype=np.uint8)


def field(img: Any, name: str) -> list[str]:
    arr = img.GetFieldData().GetAbstractArray(name)
    assert arr is not None, name
    return [arr.GetValue(i) for i in range(arr.GetNumberOfValues())]


def numbers(img: Any, name: str) -> NDArray[Any]:
    arr = img.GetFieldData().GetArray(name)
    assert arr is not None, name
    return np.asarray(vtk_to_numpy(arr))


def direction(img: Any) -> NDArray[np.float64]:
    d = img.GetDirectionMatrix()
    return np.array([[d.GetElement(i, j) for j in range(3)] for i in range(3)])


@pytest.mark.parametrize(("view", "t"), [("ptm", None), ("tfm", None), ("first", None), ("as_of", 9.0), ("at", 9.0)])
def test_vti_read_by_vtk_gives_the_views_labels_as_cells(tmp_path: Path, view: str, t: float | None) -> None:
    m = sample_map()
    out = tmp_path / "map.vti"
    summary = write_vti(ExportRequest(out, m, view=view, time_s=t))
    img = read_vti(out)
    expected = project(m.histories(), view, t).reshape(m.grid.shape)
    assert img.GetNumberOfCells() == m.grid.n_voxels
    np.testing.assert_array_equal(cell_labels(img, m.grid.shape), expected)
    assert len(np.unique(expected)) >= 3  # the comparison is not trivial
    assert summary.frames == 1 and str(out) in summary.files
    assert summary.bytes == sum(Path(f).stat().st_size for f in summary.files)


def test_vti_geometry_is_the_grid_corners_at_the_voxel_size(tmp_path: Path) -> None:
    m = sample_map()
    out = tmp_path / "map.vti"
    write_vti(ExportRequest(out, m))
    img = read_vti(out)
    nx, ny, nz = m.grid.shape
    assert img.GetExtent() == (0, nx, 0, ny, 0, nz)
    np.testing.assert_allclose(img.GetOrigin(), m.grid.origin_mm)
    np.testing.assert_allclose(img.GetSpacing(), [m.grid.voxel_mm] * 3)
    np.testing.assert_allclose(direction(img), np.eye(3))
    # VTK's cell bounds equal the grid's voxel boxes
    idx = np.array([[0, 0, 0], [nx - 1, 2, 5], [3, ny - 1, nz - 1]])
    for i, j, k in idx:
        b = img.GetCell(int(i + nx * (j + ny * k))).GetBounds()
        lo = m.grid.origin + m.grid.voxel_mm * np.array([i, j, k])
        np.testing.assert_allclose(b[0::2], lo)
        np.testing.assert_allclose(b[1::2], lo + m.grid.voxel_mm)


def test_vti_with_a_transform_has_its_rotation_as_direction_and_places_voxel_centres(tmp_path: Path) -> None:
    m = sample_map()
    tf = rotation_z(30.0, (100.0, -20.0, 5.0))
    out = tmp_path / "ct.vti"
    req = ExportRequest(out, m, transform=tf, frame_id="ct")
    write_vti(req)
    img = read_vti(out)
    np.testing.assert_allclose(direction(img), tf[:3, :3], atol=1e-12)
    np.testing.assert_allclose(img.GetOrigin(), tf[:3, :3] @ m.grid.origin + tf[:3, 3])
    # VTK's own index -> physical mapping of voxel centres agrees with voxel_to_world
    rng = np.random.default_rng(0)
    ijk = rng.integers(0, m.grid.shape, (20, 3))
    world = (voxel_to_world(req) @ np.c_[ijk, np.ones(len(ijk))].T).T[:, :3]
    for (i, j, k), w in zip(ijk, world, strict=True):
        p = [0.0, 0.0, 0.0]
        img.TransformContinuousIndexToPhysicalPoint(i + 0.5, j + 0.5, k + 0.5, p)
        np.testing.assert_allclose(p, w, atol=1e-9)
    assert field(img, "frame_id") == ["ct"]
    np.testing.assert_array_equal(numbers(img, "transform").reshape(4, 4), tf)


def test_vti_field_data_names_colours_and_time_origin(tmp_path: Path) -> None:
    m = sample_map()
    out = tmp_path / "map.vti"
    req = ExportRequest(out, m, view="as_of", time_s=7.5, frame_id="robot_base", t0_ns=T0_NS, clock="recording")
    summary = write_vti(req)
    img = read_vti(out)
    assert field(img, "label_names") == list(m.labels.names)
    np.testing.assert_array_equal(numbers(img, "label_colors"), label_rgb(m.labels))
    assert field(img, "clock") == ["recording"] and field(img, "view") == ["as_of"]
    assert numbers(img, "t0_ns").tolist() == [T0_NS]  # int64 ns survive exactly
    assert numbers(img, "TimeValue").tolist() == [7.5]
    assert img.GetCellData().GetScalars().GetName() == "label"
    # the ParaView preset beside it: a categorical colour map with the names
    preset_file = tmp_path / "map_labels.json"
    assert str(preset_file) in summary.files
    preset = json.loads(preset_file.read_text())[0]
    assert preset["Annotations"][:4] == ["0", "unknown", "1", "empty"]
    assert "nerve" in preset["Annotations"]
    assert len(preset["IndexedColors"]) == 3 * len(preset["Annotations"]) // 2


def test_vti_left_out_labels_are_written_unknown(tmp_path: Path) -> None:
    m = sample_map()
    out = tmp_path / "bone.vti"
    write_vti(ExportRequest(out, m, view="ptm", labels=("bone",)))
    got = cell_labels(read_vti(out), m.grid.shape)
    full = project(m.histories(), "ptm").reshape(m.grid.shape)
    bone = m.labels.code("bone")
    assert set(np.unique(got)) == {UNKNOWN, bone}
    np.testing.assert_array_equal(got == bone, full == bone)


def read_pvd(path: Path) -> list[tuple[float, Path]]:
    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(float(d.attrib["timestep"]), path.parent / d.attrib["file"]) for d in root.iter("DataSet")]


def test_pvd_frames_are_the_as_of_volumes_at_their_times(tmp_path: Path) -> None:
    m = sample_map()
    h = m.histories()
    times = np.array([-1.0, 0.5, 3.0, 7.25, 12.0, 30.0])
    out = tmp_path / "replay.pvd"
    summary = write_pvd(ExportRequest(out, m, frame_times_s=times, t0_ns=T0_NS, clock="recording"))
    frames = read_pvd(out)
    assert [t for t, _ in frames] == times.tolist()
    assert summary.frames == len(times)
    for k, (t, f) in enumerate(frames):
        assert f == tmp_path / "replay" / f"replay_{k}.vti"
        img = read_vti(f)
        np.testing.assert_array_equal(cell_labels(img, m.grid.shape), project(h, "as_of", t).reshape(m.grid.shape))
        assert numbers(img, "TimeValue").tolist() == [t]
        assert numbers(img, "t0_ns").tolist() == [T0_NS]
    first = cell_labels(read_vti(frames[0][1]), m.grid.shape)
    assert np.all(first == UNKNOWN)  # before the first entry nothing was known
    assert set(summary.files) == {str(f) for _, f in frames} | {str(out), str(tmp_path / "replay_labels.json")}


def test_pvd_defaults_to_the_change_times_and_removes_stale_frames(tmp_path: Path) -> None:
    m = sample_map(n=20)
    out = tmp_path / "h.pvd"
    write_pvd(ExportRequest(out, m, frame_times_s=np.linspace(0, 20, 40)))
    assert (tmp_path / "h" / "h_39.vti").exists()
    (tmp_path / "h" / "notes.txt").write_text("mine")
    summary = write_pvd(ExportRequest(out, m))
    times = change_times(m.histories())
    assert [t for t, _ in read_pvd(out)] == pytest.approx(times.tolist())
    left = sorted(p.name for p in (tmp_path / "h").iterdir())
    assert left == sorted([f"h_{k}.vti" for k in range(times.size)] + ["notes.txt"])
    assert summary.frames == times.size


def test_refusals_write_nothing(tmp_path: Path) -> None:
    m = sample_map()
    shear = np.eye(4)
    shear[0, 1] = 0.3
    for writer, name in ((write_vti, "a.vti"), (write_pvd, "a.pvd")):
        with pytest.raises(InputError, match="not rigid"):
            writer(ExportRequest(tmp_path / name, m, transform=shear, frame_times_s=np.array([1.0])))
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "b").write_text("a file where the frames would go")
    with pytest.raises(FormatError, match="frames' folder"):
        write_pvd(ExportRequest(tmp_path / "b.pvd", m, frame_times_s=np.array([1.0])))
    empty = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (3, 3, 3)))
    with pytest.raises(InputError, match="no entries"):
        write_pvd(ExportRequest(tmp_path / "c.pvd", empty))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]


@pytest.mark.slow
def test_a_200_cubed_grid_exports_in_seconds(tmp_path: Path) -> None:
    m = sample_map((200, 200, 200), n=400)
    start = time.perf_counter()
    write_vti(ExportRequest(tmp_path / "big.vti", m, view="ptm"))
    write_pvd(ExportRequest(tmp_path / "big.pvd", m, frame_times_s=np.linspace(0, 20, 5)))
    assert time.perf_counter() - start < 10.0
    img = read_vti(tmp_path / "big.vti")
    np.testing.assert_array_equal(cell_labels(img, m.grid.shape), project(m.histories(), "ptm").reshape(m.grid.shape))


def test_export_step_of_a_simulated_run_gives_map_view_in_paraview(tmp_path: Path) -> None:
    from lmaps.formats.map_file import read_map
    from lmaps.workflow.export import ExportOptions, export_map
    from lmaps.workflow.simulate import SimulateOptions, simulate

    run = tmp_path / "run.h5"
    simulate(SimulateOptions(output=run, contacts=40, voxel=1.0))
    mf = read_map(run)
    h = mf.map.histories()
    t = float(np.median(h.t_first))
    export_map(ExportOptions(map=run, output=tmp_path / "t.vti", view="as_of", time=t))
    img = read_vti(tmp_path / "t.vti")
    np.testing.assert_array_equal(
        cell_labels(img, mf.map.grid.shape), project(h, "as_of", t).reshape(mf.map.grid.shape)
    )
    assert field(img, "clock") == [mf.clock] and numbers(img, "t0_ns").tolist() == [mf.t0_ns]
    result = export_map(ExportOptions(map=run, output=tmp_path / "r.pvd", every=5.0))
    frames = read_pvd(tmp_path / "r.pvd")
    assert result.frames == len(frames) > 2
    for ts, f in frames[:: max(1, len(frames) // 4)]:
        got = cell_labels(read_vti(f), mf.map.grid.shape)
        np.testing.assert_array_equal(got, project(h, "as_of", ts).reshape(mf.map.grid.shape))
