""".ply label surfaces read back with VTK's PLY reader: one surface per label colour, every
vertex on the boundary between the label's voxels and the others."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import vtk
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from vtk.util.numpy_support import vtk_to_numpy

from lmaps.errors import InputError
from lmaps.formats.export_ply import label_surface, write_ply
from lmaps.formats.export_request import ExportRequest, voxel_to_world
from lmaps.formats.export_vtk import label_rgb
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import MapSettings, VoxelMap

EPS_MM = 1e-4  # float32 coordinates


def sample_map(shape: tuple[int, int, int] = (16, 13, 11), n: int = 50, seed: int = 3) -> VoxelMap:
    rng = np.random.default_rng(seed)
    g = Grid((-4.0, 2.5, 1.0), 0.5, shape)
    settings = MapSettings(directional=True, no_refill=False, shapes=ShapeSpec(1.5, 2.0, 2))
    m = VoxelMap(g, LabelTable.from_occupied(["bone", "dura", "nerve"]), settings)
    p = rng.uniform(g.origin, g.origin + g.extent_mm, (n, 3))
    m.insert_batch(rng.integers(1, 5, n), np.sort(rng.uniform(0, 20, n)), p, rng.normal(size=(n, 3)))
    return m


def read_ply(path: Path) -> tuple[NDArray[np.float64], NDArray[np.uint8], NDArray[np.int64]]:
    """Points (mm), their RGB and the triangles, as VTK's PLY reader gives them."""
    r = vtk.vtkPLYReader()
    r.SetFileName(str(path))
    r.Update()
    poly: Any = r.GetOutput()
    if poly.GetNumberOfPoints() == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros((0, 3), np.int64)
    pts = vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64)
    rgb = vtk_to_numpy(poly.GetPointData().GetArray("RGB")).astype(np.uint8)
    cells = vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3).astype(np.int64)
    return pts, rgb, cells


def boundary_faces(mask: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The unit squares between a True voxel and a False one (or the outside of the grid),
    where the label's boundary runs: (N, 3) centres in voxel-index coordinates (voxel
    centres at integers) and (N,) the axis each square is normal to."""
    padded = np.pad(mask, 1).astype(np.int8)
    centres, normals = [], []
    for axis in range(3):
        # a change between padded slices s and s+1 along the axis: the square between them
        idx = np.argwhere(np.diff(padded, axis=axis) != 0).astype(np.float64)
        idx[:, axis] += 0.5
        centres.append(idx - 1.0)  # padded index -> grid index
        normals.append(np.full(idx.shape[0], axis))
    return np.concatenate(centres), np.concatenate(normals)


def distance_to_boundary(points: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(N,) distance (voxels) from points in voxel-index coordinates to the nearest square
    of the label's boundary (exact point-to-square distances over the nearest centres)."""
    centres, normal = boundary_faces(mask)
    _, near = cKDTree(centres).query(points, k=min(24, centres.shape[0]))
    near = near.reshape(points.shape[0], -1)
    off = np.abs(points[:, None, :] - centres[near])  # (N, k, 3)
    in_plane = np.ones(off.shape, dtype=bool)
    np.put_along_axis(in_plane, normal[near][..., None], False, axis=2)
    d = np.where(in_plane, np.maximum(off - 0.5, 0.0), off)
    return np.asarray(np.sqrt((d**2).sum(axis=2)).min(axis=1))


def to_voxels(req: ExportRequest, pts: NDArray[np.float64]) -> NDArray[np.float64]:
    m = np.linalg.inv(voxel_to_world(req))
    return np.asarray(pts @ m[:3, :3].T + m[:3, 3])


def signed_volume(pts: NDArray[np.float64], tri: NDArray[np.int64]) -> float:
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


@pytest.mark.parametrize("transform", [False, True])
def test_ply_has_one_surface_per_label_on_its_voxel_boundary(tmp_path: Path, transform: bool) -> None:
    m = sample_map()
    tf = np.eye(4)
    if transform:
        a = np.deg2rad(40.0)
        tf[:3, :3] = [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
        tf[:3, 3] = (10.0, -3.0, 250.0)
    out = tmp_path / "labels.ply"
    req = ExportRequest(out, m, view="ptm", transform=tf)
    summary = write_ply(req)
    assert summary.files == (str(out),) and summary.bytes == out.stat().st_size
    pts, rgb, tri = read_ply(out)
    vol = project(m.histories(), "ptm").reshape(m.grid.shape)
    colours = label_rgb(m.labels)
    present = [c for c in req.label_codes() if np.any(vol == c)]
    assert len(present) >= 3
    # one colour per label present, and no other colour
    got = {tuple(c) for c in np.unique(rgb, axis=0)}
    assert got == {tuple(colours[c]) for c in present}
    for code in present:
        mine = np.all(rgb == colours[code], axis=1)
        # the label's triangles use only the label's vertices: the surfaces are apart
        tri_mine = mine[tri]
        assert np.all(tri_mine.all(axis=1) | ~tri_mine.any(axis=1))
        ijk = to_voxels(req, pts[mine])
        d = distance_to_boundary(ijk, vol == code) * m.grid.voxel_mm
        assert d.max() <= m.grid.voxel_mm / 2 + EPS_MM  # within half a voxel of the boundary
        assert d.max() <= EPS_MM  # in fact on it (face centres, and voxel corners where ambiguous)
        # and the surface passes through the centre of every square of the boundary
        back, _ = cKDTree(ijk).query(boundary_faces(vol == code)[0])
        assert back.max() * m.grid.voxel_mm <= EPS_MM
        # closed and wound outwards: positive enclosed volume, close to the voxels'
        inside = signed_volume(pts, tri[tri_mine.all(axis=1)])
        voxels = float(np.count_nonzero(vol == code)) * m.grid.voxel_mm**3
        assert 0.3 * voxels < inside <= voxels + 1e-6


def test_ply_label_property_matches_the_colours(tmp_path: Path) -> None:
    m = sample_map()
    out = tmp_path / "l.ply"
    write_ply(ExportRequest(out, m, view="tfm"))
    raw = out.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    assert header[1] == "format binary_little_endian 1.0"
    nv = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    nf = int(next(h for h in header if h.startswith("element face")).split()[-1])
    vdt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1"), ("label", "u1")])
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,)), ("label", "u1")])
    v = np.frombuffer(raw, vdt, nv, end)
    f = np.frombuffer(raw, fdt, nf, end + nv * vdt.itemsize)
    assert end + nv * vdt.itemsize + nf * fdt.itemsize == len(raw)
    colours = label_rgb(m.labels)
    np.testing.assert_array_equal(np.c_[v["r"], v["g"], v["b"]], colours[v["label"]])
    assert np.all(f["n"] == 3)
    np.testing.assert_array_equal(v["label"][f["i"]], np.repeat(f["label"][:, None], 3, axis=1))
    pts, _, tri = read_ply(out)  # VTK reads the same geometry
    np.testing.assert_array_equal(pts, np.c_[v["x"], v["y"], v["z"]])
    np.testing.assert_array_equal(tri, f["i"])


def test_ply_labels_subset_and_an_absent_label(tmp_path: Path) -> None:
    m = sample_map()
    out = tmp_path / "bone.ply"
    write_ply(ExportRequest(out, m, view="ptm", labels=("bone",)))
    _, rgb, _ = read_ply(out)
    bone = label_rgb(m.labels)[m.labels.code("bone")]
    assert np.all(rgb == bone) and rgb.shape[0] > 0
    empty_map = VoxelMap(m.grid, m.labels)
    summary = write_ply(ExportRequest(tmp_path / "none.ply", empty_map))
    assert read_ply(tmp_path / "none.ply")[0].shape == (0, 3)
    assert "empty" in summary.notes[0]


def test_surface_of_a_block_is_closed_at_the_grid_border() -> None:
    mask = np.zeros((5, 4, 3), dtype=bool)
    mask[:, :2, :] = True  # touches five of the six grid faces
    v, f = label_surface(mask)
    assert v.min(axis=0).tolist() == [-0.5, -0.5, -0.5]
    assert v.max(axis=0).tolist() == [4.5, 1.5, 2.5]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # watertight: every edge between exactly two triangles
    assert 0.8 * mask.sum() < signed_volume(v, f) < mask.sum()  # wound outwards


def test_a_non_rigid_transform_writes_nothing(tmp_path: Path) -> None:
    scale = np.diag([2.0, 2.0, 2.0, 1.0])
    with pytest.raises(InputError, match="not rigid"):
        write_ply(ExportRequest(tmp_path / "x.ply", sample_map(), transform=scale))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_a_200_cubed_grid_meshes_in_seconds(tmp_path: Path) -> None:
    m = sample_map((200, 200, 200), n=400)
    start = time.perf_counter()
    write_ply(ExportRequest(tmp_path / "big.ply", m, view="ptm"))
    assert time.perf_counter() - start < 15.0
    assert read_ply(tmp_path / "big.ply")[0].shape[0] > 0
