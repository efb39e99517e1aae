"""Plans from 3D Slicer files: segmentations written by slicerio (as Slicer writes them, axes
pointing backwards) and by lmaps's own export, read back onto the recording's base frame."""

from __future__ import annotations

from pathlib import Path

import nrrd
import numpy as np
import pytest
import slicerio

from lmaps.errors import FormatError, InputError
from lmaps.formats.plan_file import read_plan
from lmaps.mapping.views import project
from lmaps.workflow.export import ExportOptions, export_map
from tests.export_fixtures import GRID, history_map

SHAPE = (12, 10, 8)
# Slicer's usual LPS directions: -x, -y, +z, 0.5 mm cubes.
IJK_TO_LPS = np.array([[-0.5, 0, 0, 20.0], [0, -0.5, 0, 8.0], [0, 0, 0.5, -3.0], [0, 0, 0, 1.0]])


def slicer_plan(path: Path, ijk_to_lps: np.ndarray = IJK_TO_LPS) -> tuple[np.ndarray, np.ndarray]:
    """A segmentation with Bone over Dura (names as a Slicer user types them); returns the
    bone and dura masks in the file's voxel order."""
    i, j, k = np.indices(SHAPE)
    bone = (k >= 4) & (i >= 3)  # asymmetric along every axis: a flip would show
    dura = (k >= 2) & (k < 4) & (j < 7)
    seg = slicerio.create_segmentation(SHAPE, ijk_to_lps)
    slicerio.add_segment(seg, bone, {"id": "b", "name": "Bone"})
    slicerio.add_segment(seg, dura, {"id": "d", "name": "Dura"})
    slicerio.write_segmentation(str(path), seg)
    return bone, dura


def file_centres(ijk_to_lps: np.ndarray) -> np.ndarray:
    """(nx, ny, nz, 3) LPS centres of the file's voxels."""
    idx = np.indices(SHAPE).reshape(3, -1).T
    return (np.c_[idx, np.ones(len(idx))] @ ijk_to_lps.T)[:, :3].reshape(*SHAPE, 3)


def test_a_slicer_segmentation_lands_on_its_own_voxel_centres(tmp_path: Path) -> None:
    path = tmp_path / "plan.seg.nrrd"
    bone, dura = slicer_plan(path)
    plan, table = read_plan(str(path), voxel_mm=0.25, margin_mm=0, in_base_frame=True)
    assert plan.grid.voxel_mm == 0.5 and plan.grid.shape == SHAPE
    # Every file voxel's centre falls in a plan voxel holding that voxel's label.
    centres = file_centres(IJK_TO_LPS).reshape(-1, 3)
    idx = plan.grid.index_of(centres)
    assert plan.grid.contains(idx).all()
    np.testing.assert_allclose(plan.grid.all_centres()[plan.grid.ravel(idx)], centres, atol=1e-9)
    assert plan.labels is not None
    got = plan.labels.reshape(-1)[plan.grid.ravel(idx)].reshape(SHAPE)
    expected = np.where(bone, table.code("bone"), np.where(dura, table.code("dura"), 0))
    np.testing.assert_array_equal(got, expected)
    assert plan.working.sum() == bone.sum() and plan.risk_mask().sum() == dura.sum()
    assert table.names[:4] == ("unknown", "empty", "bone", "dura")


def test_ras_and_lps_files_of_the_same_place_give_the_same_plan(tmp_path: Path) -> None:
    lps = tmp_path / "lps.seg.nrrd"
    slicer_plan(lps)
    data, header = nrrd.read(str(lps))
    flip = np.diag([-1.0, -1.0, 1.0])
    header["space"] = "right-anterior-superior"
    header["space directions"] = np.asarray(header["space directions"]) @ flip
    header["space origin"] = np.asarray(header["space origin"]) @ flip
    ras = tmp_path / "ras.seg.nrrd"
    nrrd.write(str(ras), data, header)
    a, _ = read_plan(str(lps), voxel_mm=0.25, margin_mm=0, in_base_frame=True)
    b, _ = read_plan(str(ras), voxel_mm=0.25, margin_mm=0, in_base_frame=True)
    assert a.grid == b.grid
    assert a.labels is not None and b.labels is not None
    np.testing.assert_array_equal(a.labels, b.labels)


def test_lmaps_own_export_is_a_plan_without_saying_so(tmp_path: Path) -> None:
    h5 = tmp_path / "m.h5"
    m = history_map(h5)
    out = tmp_path / "m.seg.nrrd"
    export_map(ExportOptions(map=h5, output=out, view="ptm"))
    plan, table = read_plan(str(out), voxel_mm=0.25, margin_mm=0)  # lmaps_frame + identity: no flag needed
    assert plan.grid == GRID
    expected = project(m.histories(), "ptm").reshape(GRID.shape)
    assert plan.labels is not None
    np.testing.assert_array_equal(plan.labels, expected)
    np.testing.assert_array_equal(plan.working, expected == table.code("bone"))


def test_a_file_on_another_frame_is_refused_without_the_flag(tmp_path: Path) -> None:
    path = tmp_path / "ct.seg.nrrd"
    slicer_plan(path)
    with pytest.raises(InputError, match=r"base frame.*--plan-in-base-frame"):
        read_plan(str(path), voxel_mm=0.25, margin_mm=0)


@pytest.mark.parametrize(
    ("ijk_to_lps", "message"),
    [
        (np.array([[0.0, -0.5, 0, 0], [0.5, 0, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 1]]), "not cubes along the space axes"),
        (np.diag([0.5, 0.5, 1.0, 1.0]), "not cubes along the space axes"),
    ],
)
def test_rotated_or_anisotropic_voxels_are_refused(tmp_path: Path, ijk_to_lps: np.ndarray, message: str) -> None:
    path = tmp_path / "p.seg.nrrd"
    slicer_plan(path, ijk_to_lps)
    with pytest.raises(FormatError, match=message):
        read_plan(str(path), voxel_mm=0.25, margin_mm=0, in_base_frame=True)


def test_overlapping_segments_unnamed_values_and_missing_labels_are_refused(tmp_path: Path) -> None:
    both = tmp_path / "overlap.seg.nrrd"
    seg = slicerio.create_segmentation(SHAPE, IJK_TO_LPS)
    everything = np.ones(SHAPE, dtype=bool)
    slicerio.add_segment(seg, everything, {"id": "b", "name": "bone"})
    slicerio.add_segment(seg, everything, {"id": "d", "name": "dura"})  # a second layer
    slicerio.write_segmentation(str(both), seg)
    with pytest.raises(FormatError, match=r"overlapping|layers"):
        read_plan(str(both), voxel_mm=0.25, margin_mm=0, in_base_frame=True)

    plain = tmp_path / "labels.nrrd"
    header = {"space": "left-posterior-superior", "space directions": np.eye(3) * 0.5, "space origin": np.zeros(3)}
    nrrd.write(str(plain), np.ones(SHAPE, dtype=np.uint8), header)
    with pytest.raises(FormatError, match="no segment names"):
        read_plan(str(plain), voxel_mm=0.25, margin_mm=0, in_base_frame=True)

    odd = tmp_path / "odd.seg.nrrd"
    slicer_plan(odd)
    data, h = nrrd.read(str(odd))
    data[0, 0, 0] = 7
    nrrd.write(str(odd), data, h)
    with pytest.raises(FormatError, match="label value 7 has no segment"):
        read_plan(str(odd), voxel_mm=0.25, margin_mm=0, in_base_frame=True)

    ok = tmp_path / "ok.seg.nrrd"
    slicer_plan(ok)
    with pytest.raises(InputError, match="have no 'skull'"):
        read_plan(str(ok), voxel_mm=0.25, margin_mm=0, working=("skull",), in_base_frame=True)
    with pytest.raises(InputError, match="one volume"):
        read_plan(str(ok), voxel_mm=0.25, margin_mm=0, volume="initial", in_base_frame=True)

    broken = tmp_path / "broken.seg.nrrd"
    broken.write_bytes(ok.read_bytes()[:200])
    with pytest.raises(FormatError, match=r"broken\.seg\.nrrd"):
        read_plan(str(broken), voxel_mm=0.25, margin_mm=0, in_base_frame=True)
