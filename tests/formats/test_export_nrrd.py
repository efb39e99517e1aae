"""The 3D Slicer exports read back by other people's readers (slicerio, pynrrd): the same
label per voxel and the same world coordinates of voxel centres as ``lmaps map view``."""

from __future__ import annotations

from pathlib import Path

import nrrd
import numpy as np
import pytest
import slicerio

from lmaps.formats.export_nrrd import write_seq_nrrd
from lmaps.formats.export_request import ExportRequest
from lmaps.formats.map_file import read_volumes
from lmaps.mapping.views import change_times, project
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.workflow.export import ExportOptions, export_map
from lmaps.workflow.maps import MapViewOptions, map_view
from tests.export_fixtures import GRID, T0_NS, history_map

# A rigid registration: 90 degrees about z, then a shift (mm).
ROT_Z = np.array([[0.0, -1.0, 0.0, 10.0], [1.0, 0.0, 0.0, -5.0], [0.0, 0.0, 1.0, 2.5], [0.0, 0.0, 0.0, 1.0]])


@pytest.fixture
def a_map(tmp_path: Path) -> tuple[Path, VoxelMap]:
    path = tmp_path / "m.h5"
    return path, history_map(path)


def view_volume(path: Path, tmp: Path, view: str, time: float | None = None) -> np.ndarray:
    """The volume ``lmaps map view`` writes."""
    out = tmp / f"view-{view}.h5"
    map_view(MapViewOptions(map=path, view=view, time=time, output=out))
    grid, _, vols = read_volumes(out)
    assert grid == GRID
    return vols[view]


def index_grid() -> np.ndarray:
    """(N, 4) homogeneous voxel indices of the whole grid, C order."""
    idx = np.indices(GRID.shape).reshape(3, -1).T
    return np.c_[idx, np.ones(len(idx))]


@pytest.mark.parametrize(("view", "time"), [("tfm", None), ("ptm", None), ("first", None), ("at", 2.5)])
def test_seg_nrrd_reads_the_same_labels_and_voxel_centres_in_slicerio_and_pynrrd(
    a_map: tuple[Path, VoxelMap], tmp_path: Path, view: str, time: float | None
) -> None:
    path, m = a_map
    out = tmp_path / "map.seg.nrrd"
    r = export_map(ExportOptions(map=path, output=out, view=view, time=time))
    assert r.format == "seg.nrrd" and r.files == (str(out),) and r.bytes == out.stat().st_size
    expected = view_volume(path, tmp_path, view, time)
    centres = GRID.all_centres()  # the map's own voxel centres (mm, base frame)
    seg = slicerio.read_segmentation(str(out))
    np.testing.assert_array_equal(seg["voxels"], expected)
    np.testing.assert_allclose((index_grid() @ seg["ijkToLPS"].T)[:, :3], centres, atol=1e-9)
    data, header = nrrd.read(str(out))
    np.testing.assert_array_equal(data, expected)
    world = header["space origin"] + index_grid()[:, :3] @ header["space directions"]
    np.testing.assert_allclose(world, centres, atol=1e-9)
    assert header["space"] == "left-posterior-superior" and header["encoding"] == "gzip"
    assert header["lmaps_frame"] == "base_link" and int(header["lmaps_t0_ns"]) == T0_NS
    assert header["lmaps_clock"] == "recording" and header["lmaps_labels"] == "unknown|empty|bone|dura"
    present = [c for c in (1, 2, 3) if (expected == c).any()]
    segments = seg["segments"]
    assert [s["labelValue"] for s in segments] == present
    assert [s["name"] for s in segments] == [m.labels.names[c] for c in present]
    for s in segments:
        assert s["layer"] == 0 and s["extent"] == [0, 23, 0, 19, 0, 15] and len(s["color"]) == 3
    assert segments[0]["id"] != segments[-1]["id"] or len(segments) == 1
    assert any("left-posterior-superior" in n for n in r.notes)


def test_seg_nrrd_keeps_only_the_labels_asked_and_moves_by_the_transform(
    a_map: tuple[Path, VoxelMap], tmp_path: Path
) -> None:
    path, _ = a_map
    out = tmp_path / "bone.seg.nrrd"
    r = export_map(ExportOptions(map=path, output=out, labels=("bone",), transform=tuple(ROT_Z.ravel())))
    tfm = view_volume(path, tmp_path, "tfm")
    seg = slicerio.read_segmentation(str(out))
    np.testing.assert_array_equal(seg["voxels"], np.where(tfm == 2, 2, 0))
    assert [s["name"] for s in seg["segments"]] == ["bone"]
    moved = (GRID.all_centres() @ ROT_Z[:3, :3].T) + ROT_Z[:3, 3]
    np.testing.assert_allclose((index_grid() @ seg["ijkToLPS"].T)[:, :3], moved, atol=1e-9)
    _, header = nrrd.read(str(out))
    np.testing.assert_allclose(np.array(header["lmaps_transform"].split(), float), ROT_Z.ravel())
    assert not any("left-posterior-superior" in n for n in r.notes) and "--transform" in r.notes[0]


def test_plain_nrrd_is_the_label_volume(a_map: tuple[Path, VoxelMap], tmp_path: Path) -> None:
    path, _ = a_map
    out = tmp_path / "ptm.nrrd"
    r = export_map(ExportOptions(map=path, output=out, view="ptm"))
    assert r.format == "nrrd" and r.frames == 1
    data, header = nrrd.read(str(out))
    np.testing.assert_array_equal(data, view_volume(path, tmp_path, "ptm"))
    assert header["kinds"] == ["domain", "domain", "domain"] and header["lmaps_view"] == "ptm"
    assert not any(k.startswith("Segment0_") for k in header)
    np.testing.assert_allclose(header["space origin"], np.asarray(GRID.origin_mm) + 0.25)
    np.testing.assert_allclose(header["space directions"], np.eye(3) * 0.5)


@pytest.mark.parametrize("every", [None, 0.75])
def test_seq_nrrd_frames_are_the_as_of_views_at_their_times(
    a_map: tuple[Path, VoxelMap], tmp_path: Path, every: float | None
) -> None:
    path, m = a_map
    out = tmp_path / "history.seq.nrrd"
    r = export_map(ExportOptions(map=path, output=out, every=every))
    data, header = nrrd.read(str(out))
    times = np.array(header["axis 3 index values"].split(), dtype=float)
    h = m.histories()
    if every is None:
        np.testing.assert_array_equal(times, change_times(h))
    else:
        np.testing.assert_allclose(times[:-1], np.arange(times.size - 1) * 0.75 + times[0])
        assert times[-1] == m.t_last
    assert r.frames == times.size == data.shape[3] and r.view == "as_of"
    assert data.shape == (*GRID.shape, times.size) and header["kinds"][3] == "list"
    assert header["DataNodeClassName"] == "vtkMRMLLabelMapVolumeNode"
    assert header["axis 3 index type"] == "numeric" and header["labels"][3] == "time"
    assert np.isnan(header["space directions"][3]).all()
    for k, t in enumerate(times):
        np.testing.assert_array_equal(data[..., k], project(h, "as_of", t).reshape(GRID.shape), err_msg=f"t={t}")
    # the last frame is the final map, and an as_of frame equals `map view --view as_of --time t`
    np.testing.assert_array_equal(data[..., -1], view_volume(path, tmp_path, "tfm"))
    np.testing.assert_array_equal(data[..., 1], view_volume(path, tmp_path, "as_of", float(times[1])))


def test_seq_nrrd_streams_a_long_history_in_one_volume_of_memory(a_map: tuple[Path, VoxelMap], tmp_path: Path) -> None:
    """Many frames through the writer directly: the frames only ever come one at a time."""
    _, m = a_map
    times = np.linspace(0.0, 5.0, 400)
    out = tmp_path / "long.seq.nrrd"
    s = write_seq_nrrd(ExportRequest(path=out, map=m, view="as_of", frame_times_s=times))
    data, _ = nrrd.read(str(out))
    assert s.frames == 400 and data.shape[3] == 400
    np.testing.assert_array_equal(data[..., 123], project(m.histories(), "as_of", times[123]).reshape(GRID.shape))


def test_a_registration_file_is_a_transform(a_map: tuple[Path, VoxelMap], tmp_path: Path) -> None:
    """``--transform REG.h5`` (lmaps register's output) moves the export as its 16 numbers do;
    another HDF5 file is still refused as a transform file lmaps does not read."""
    from lmaps.errors import InputError
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.registration_file import write_registration

    path, _ = a_map
    reg = tmp_path / "reg.h5"
    write_registration(reg, ROT_Z, np.ones(6), {"rms_mm": 0.1, "unconstrained": []}, ("base", "LPS"),
                       Provenance(command_line="test", parameters={}, inputs=()))
    a, b = tmp_path / "a.seg.nrrd", tmp_path / "b.seg.nrrd"
    export_map(ExportOptions(map=path, output=a, transform=tuple(ROT_Z.ravel())))
    export_map(ExportOptions(map=path, output=b, transform=reg))
    (da, ha), (db, hb) = nrrd.read(str(a)), nrrd.read(str(b))
    np.testing.assert_array_equal(da, db)
    np.testing.assert_array_equal(ha["space directions"], hb["space directions"])
    np.testing.assert_array_equal(ha["space origin"], hb["space origin"])
    with pytest.raises(InputError, match="transform files are not read"):
        export_map(ExportOptions(map=path, output=tmp_path / "c.seg.nrrd", transform=path))  # a map, not a REG
    # one whose map could not pin every direction: refused (nothing written) unless allowed
    held = tmp_path / "held.h5"
    write_registration(held, ROT_Z, np.ones(6), {"rms_mm": 0.1, "unconstrained": ["tx", "ty"]}, ("base", "LPS"),
                       Provenance(command_line="test", parameters={}, inputs=()))
    with pytest.raises(InputError, match=r"could not pin tx, ty.*--allow-unpinned"):
        export_map(ExportOptions(map=path, output=tmp_path / "d.seg.nrrd", transform=held))
    assert not (tmp_path / "d.seg.nrrd").exists()
    export_map(ExportOptions(map=path, output=tmp_path / "e.seg.nrrd", transform=held, allow_unpinned=True))
    np.testing.assert_array_equal(nrrd.read(str(tmp_path / "e.seg.nrrd"))[0], db)
