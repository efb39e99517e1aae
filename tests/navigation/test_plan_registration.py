"""A plan on a CT's frame used through a registration (``--registration REG.h5``).

The plan is a Slicer segmentation on a "CT" frame: the base-frame plan of test_plan_nrrd moved
by a known rigid transform (a half turn about z and a translation, so that every voxel lands
on a voxel centre exactly). Read through a registration file holding that transform,
it must be the base-frame plan, voxel for voxel; unregistered it is refused, as before.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.formats.plan_file import read_plan
from lmaps.formats.provenance import Provenance
from lmaps.formats.registration_file import write_registration
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.navigation.plan import Plan, base_grid
from tests.navigation.test_plan_nrrd import IJK_TO_LPS, slicer_plan

pytestmark = pytest.mark.slow  # a few seconds: replays

# base -> CT: a half turn about z, then 7.5 mm along x and -2 mm along z (whole 0.5 mm voxels; a
# Slicer plan's voxels are axis-aligned, so the turn is one that keeps them so)
T_CT = np.array([[-1.0, 0.0, 0.0, 7.5], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -2.0], [0.0, 0.0, 0.0, 1.0]])
# a quarter turn about z and a translation, for the core's own tests
T = np.array([[0.0, -1.0, 0.0, 7.5], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, -2.0], [0.0, 0.0, 0.0, 1.0]])


def registration(path: Path, transform: np.ndarray = T_CT, unconstrained: tuple[str, ...] = ()) -> Path:
    summary = {"rms_mm": 0.0, "unconstrained": list(unconstrained)}
    write_registration(path, transform, np.ones(6), summary, ("base", "LPS"),
                       Provenance(command_line="test", parameters={}, inputs=()))
    return path


def test_a_plan_through_its_registration_is_the_base_frame_plan(tmp_path: Path) -> None:
    base = tmp_path / "base.seg.nrrd"
    slicer_plan(base)
    ct = tmp_path / "ct.seg.nrrd"
    slicer_plan(ct, T_CT @ IJK_TO_LPS)  # the same segmentation, its voxels where T_CT puts them
    want, _ = read_plan(str(base), voxel_mm=0.25, margin_mm=0, in_base_frame=True)
    with pytest.raises(InputError, match="needs registering first"):
        read_plan(str(ct), voxel_mm=0.25, margin_mm=0)
    got, _ = read_plan(str(ct), voxel_mm=0.25, margin_mm=0, registration=registration(tmp_path / "reg.h5"))
    assert got.grid == want.grid
    assert got.labels is not None and want.labels is not None
    np.testing.assert_array_equal(got.labels, want.labels)
    np.testing.assert_array_equal(got.working, want.working)
    assert got.risk_mask().sum() == want.risk_mask().sum() > 0


def test_moved_and_back_is_the_plan_and_the_base_grid_holds_the_rotated_box() -> None:
    g = Grid((0.0, 0.0, 0.0), 1.0, (6, 4, 3))
    labels = np.arange(g.n_voxels, dtype=np.uint8).reshape(g.shape) % 3 + 1  # empty, bone, dura
    plan = Plan.from_labels(g, labels, LabelTable.default(), working=("bone",))
    there = plan.moved(np.linalg.inv(T), base_grid(g, np.linalg.inv(T)))
    back = there.moved(T, g)
    assert back.labels is not None
    np.testing.assert_array_equal(back.labels, labels)
    np.testing.assert_array_equal(back.working, plan.working)
    # a quarter turn swaps the box's x and y extents
    assert base_grid(g, T).shape == (4, 6, 3)
    # 45 degrees: the box of the turned corners, larger than the plan's
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    turn = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    assert base_grid(g, turn).shape == (8, 8, 3)  # ceil((6 + 4) / sqrt 2) = 8 on each axis


def test_beyond_the_plan_is_outside_and_unknown() -> None:
    g = Grid((0.0, 0.0, 0.0), 1.0, (4, 1, 1))
    plan = Plan.from_labels(g, np.array([2, 2, 3, 1], np.uint8).reshape(4, 1, 1), LabelTable.default(),
                            working=("bone",))  # bone, bone, dura, empty
    shift = np.eye(4)
    shift[0, 3] = 1.0  # x_plan = x_base + 1: base voxel i holds plan voxel i + 1
    moved = plan.moved(shift, g)
    assert moved.labels is not None
    assert moved.labels.ravel().tolist() == [2, 3, 1, 0]  # the last voxel: beyond the plan, unknown
    assert moved.working.ravel().tolist() == [True, False, False, False]
    shift[0, 3] = 2.0
    with pytest.raises(InputError, match="moves the whole working volume off the grid"):
        plan.moved(shift, g)


@pytest.mark.parametrize("bad, message", [
    (np.diag([2.0, 1.0, 1.0, 1.0]), "rigid transform"),
    (np.full((4, 4), np.nan), "finite 4x4"),
])
def test_a_transform_that_is_not_rigid_is_refused(tmp_path: Path, bad: np.ndarray, message: str) -> None:
    ct = tmp_path / "ct.seg.nrrd"
    slicer_plan(ct)
    reg = registration(tmp_path / "bad.h5", bad)
    with pytest.raises(InputError, match=message) as err:
        read_plan(str(ct), voxel_mm=0.25, margin_mm=0, registration=reg)
    assert str(reg) in str(err.value)


def test_a_box_plan_takes_no_registration(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="a box is given in the base frame"):
        read_plan("box:0,0,0,5,5,5", voxel_mm=0.5, margin_mm=1, registration=registration(tmp_path / "r.h5"))


def test_replay_through_a_registration_decides_as_with_the_base_frame_plan(tmp_path: Path) -> None:
    """``lmaps navigate replay --registration``: a CT-frame copy of the plan (origin 3 mm away,
    no lmaps frame) through its registration gives the decisions of the base-frame plan."""
    import h5py

    from tests.navigation.test_nav_bad_input import _recording, _replay, nrrd_bytes

    (tmp_path / "rec").mkdir()
    rec = _recording(tmp_path / "rec")
    base = tmp_path / "base.seg.nrrd"
    base.write_bytes(nrrd_bytes())
    ct = tmp_path / "ct.seg.nrrd"
    ct.write_bytes(nrrd_bytes("space origin: (-2.75,-5.75,-0.75)"))  # x_ct = x_base + 3 mm
    shift = np.eye(4)
    shift[0, 3] = 3.0
    reg = registration(tmp_path / "reg.h5", shift)
    code, out = _replay(rec, str(ct), tmp_path / "no.h5")
    assert code == 2 and "needs registering first" in out
    code, out = _replay(rec, str(base), tmp_path / "a.h5", "--plan-in-base-frame")
    assert code == 0, out
    code, out = _replay(rec, str(ct), tmp_path / "b.h5", "--registration", str(reg))
    assert code == 0, out
    with h5py.File(tmp_path / "a.h5") as a, h5py.File(tmp_path / "b.h5") as b:
        assert a["decisions/state"].size > 0
        for name in ("state", "raw_state", "reason", "risk_clearance_mm", "boundary_clearance_mm"):
            np.testing.assert_array_equal(a[f"decisions/{name}"][()], b[f"decisions/{name}"][()])
        assert str(reg) in str(b.attrs["inputs"])  # its hash is in the provenance
        assert str(reg) in str(b.attrs["parameters"])
    code, out = _replay(rec, str(ct), tmp_path / "c.h5", "--registration", str(base))  # not a registration
    assert code == 3 and len(out.strip().splitlines()) == 1 and "base.seg.nrrd" in out, out
    assert not (tmp_path / "c.h5").exists()
    # a registration whose map could not pin every direction is applied only when asked to
    held = registration(tmp_path / "held.h5", shift, ("rz", "tx", "ty"))
    code, out = _replay(rec, str(ct), tmp_path / "d.h5", "--registration", str(held))
    assert code == 2 and len(out.strip().splitlines()) == 1 and "rz, tx, ty" in out and "--allow-unpinned" in out
    assert not (tmp_path / "d.h5").exists()
    code, out = _replay(rec, str(ct), tmp_path / "e.h5", "--registration", str(held), "--allow-unpinned")
    assert code == 0, out
    with h5py.File(tmp_path / "a.h5") as a, h5py.File(tmp_path / "e.h5") as e:
        np.testing.assert_array_equal(a["decisions/state"][()], e["decisions/state"][()])


def test_a_registration_with_unpinned_directions_is_refused_unless_allowed(tmp_path: Path) -> None:
    ct = tmp_path / "ct.seg.nrrd"
    slicer_plan(ct, T_CT @ IJK_TO_LPS)
    reg = registration(tmp_path / "reg.h5", T_CT, ("tx", "ty"))
    with pytest.raises(InputError, match="could not pin tx, ty") as err:
        read_plan(str(ct), voxel_mm=0.25, margin_mm=0, registration=reg)
    assert str(reg) in str(err.value)
    got, _ = read_plan(str(ct), voxel_mm=0.25, margin_mm=0, registration=reg, allow_unpinned=True)
    want, _ = read_plan(str(ct), voxel_mm=0.25, margin_mm=0, registration=registration(tmp_path / "all.h5"))
    assert got.labels is not None and want.labels is not None
    np.testing.assert_array_equal(got.labels, want.labels)
