"""`lmaps register`: a map that knows part of a curved layered block, registered to the block as an
lmaps volume and as a Slicer segmentation in LPS with flipped axes, against the known transform."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import slicerio
from numpy.typing import NDArray
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.map_file import write_map, write_volume
from lmaps.formats.provenance import Provenance
from lmaps.formats.registration_file import read_registration
from lmaps.mapping.grid import Grid
from lmaps.mapping.histories import Histories
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.voxel_map import MapSettings, VoxelMap
from tests.registration.test_icp import BONE, DURA, errors, layered, layered_at, rigid

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()
CT = Grid((-2.0, -2.0, 0.0), 0.4, (85, 85, 40))  # the "CT": 0.4 mm, another origin
MAP = Grid((0.0, 0.0, 2.0), 0.25, (120, 120, 48))  # the map's grid: 30 x 30 mm
TRUTH = rigid([1.5, -1.0, 2.0], [0.6, -0.8, 0.5])  # map base frame -> CT frame
KEYS = {
    "transform",
    "translation_mm",
    "rotation_deg",
    "rms_mm",
    "agreement",
    "sd_translation_mm",
    "sd_rotation_deg",
    "unconstrained",
}


def _map(path: Path, known: NDArray[np.bool_] | None = None) -> Path:
    """The layered block seen from the map's frame, known where ``known`` (default: everywhere)."""
    labels = layered(MAP, TRUTH).reshape(-1)
    voxel = np.flatnonzero(np.ones(MAP.n_voxels, bool) if known is None else known.reshape(-1))
    h = Histories(
        voxel, labels[voxel], np.zeros(voxel.size), np.ones(voxel.size), np.ones(voxel.size, np.uint32), MAP.n_voxels
    )
    write_map(path, VoxelMap.from_histories(MAP, LabelTable.default(), MapSettings(), h), Provenance.capture({}))
    return path


def _volume(path: Path) -> Path:
    write_volume(path, CT, LabelTable.default(), {"initial": layered(CT)}, Provenance.capture({}))
    return path


def test_a_partial_map_registers_to_a_coarser_volume(tmp_path: Path) -> None:
    i = np.indices(MAP.shape)[0]
    known = i < 80  # two thirds of the block milled: the rest is unknown, not empty
    m, v, out = _map(tmp_path / "m.h5", known), _volume(tmp_path / "ct.h5"), tmp_path / "reg.h5"
    r = runner.invoke(app, ["register", str(m), "--to", str(v), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    assert set(got) >= KEYS and got["unconstrained"] == []
    mm, deg = errors(np.asarray(got["transform"]), TRUTH)
    # a fifth of the CT's voxel: the voxelised staircases of both sides do not average out fully on
    # a part of the block (0.073 mm, 0.15 deg measured); smaller patches do worse (docs/registration.md)
    assert mm < 0.2 * CT.voxel_mm and deg < 0.2
    np.testing.assert_allclose(got["translation_mm"], np.asarray(got["transform"])[:3, 3])
    assert got["agreement"] > 0.97 and got["rms_mm"] < CT.voxel_mm
    transform, _ = read_registration(out)
    np.testing.assert_array_equal(transform, np.asarray(got["transform"]))
    # the map's bias model, from its shapes and voxel: the active shape's reach beyond the tool
    # plus half a voxel; its part of the sd comes on top of the noise's, and --bias-mm 0 drops it
    shapes = MapSettings().shapes
    assert got["bias_mm"] == pytest.approx((shapes.active_diameter_mm - shapes.tool_diameter_mm) / 2 + MAP.voxel_mm / 2)
    assert all(a > b for a, b in zip(got["sd_translation_mm"], got["sd_noise_translation_mm"], strict=True))
    r0 = runner.invoke(app, ["register", str(m), "--to", str(v), "-o", str(tmp_path / "r0.h5"), "--json",
                             "--bias-mm", "0"])
    assert r0.exit_code == 0, r0.output
    got0 = json.loads(r0.stdout)
    assert got0["bias_mm"] == 0 and got0["sd_translation_mm"] == got0["sd_noise_translation_mm"]
    np.testing.assert_allclose(got0["sd_noise_translation_mm"], got["sd_noise_translation_mm"])
    with h5py.File(out) as f:
        assert f.attrs["lmaps_format"] == "registration" and f["transform"].shape == (4, 4)
        assert "lmaps register" in f.attrs["command_line"]


def test_a_slicer_segmentation_in_lps_with_flipped_axes_gives_the_same_transform(tmp_path: Path) -> None:
    # the CT's voxels written as Slicer does: i and j pointing backwards (-x, -y), same centres
    vol = layered(CT)
    ijk_to_lps = np.eye(4)
    ijk_to_lps[:3, :3] = np.diag([-CT.voxel_mm, -CT.voxel_mm, CT.voxel_mm])
    far = CT.origin + CT.voxel_mm * (np.asarray(CT.shape) - 0.5)
    ijk_to_lps[:3, 3] = [far[0], far[1], CT.origin[2] + CT.voxel_mm / 2]
    flipped = vol[::-1, ::-1, :]
    seg = slicerio.create_segmentation(CT.shape, ijk_to_lps)
    slicerio.add_segment(seg, flipped == BONE, {"id": "b", "name": "Bone"})
    slicerio.add_segment(seg, flipped == DURA, {"id": "d", "name": "Dura"})
    slicerio.write_segmentation(str(tmp_path / "ct.seg.nrrd"), seg)
    m = _map(tmp_path / "m.h5")
    outs = []
    for to in (tmp_path / "ct.seg.nrrd", _volume(tmp_path / "ct.h5")):
        r = runner.invoke(
            app, ["register", str(m), "--to", str(to), "-o", str(tmp_path / f"{to.stem}.reg.h5"), "--json"]
        )
        assert r.exit_code == 0, r.output
        outs.append(np.asarray(json.loads(r.stdout)["transform"]))
    mm, deg = errors(outs[0], TRUTH)
    assert mm < 0.1 * CT.voxel_mm and deg < 0.1
    # the air of the block is background in the segmentation and empty in the volume: both known
    np.testing.assert_allclose(outs[0], outs[1], atol=0.02)


def test_a_ct_of_thick_slices_turned_against_the_patient_frame(tmp_path: Path) -> None:
    # a CT's segmentation as scanners make them: 0.35 x 0.35 mm pixels, 0.7 mm slices, the
    # voxel axes turned 20 degrees about z and 4 about x against LPS, written by slicerio;
    # its labels are the block's at each voxel's centre, so the truth is the same transform
    R = rigid([4.0, 0.0, 20.0], [0.0, 0.0, 0.0])[:3, :3]
    directions = R @ np.diag([0.35, 0.35, 0.7])
    shape = (100, 100, 26)
    origin = np.array([15.0, 15.0, 9.0]) - directions @ (np.asarray(shape) / 2)  # centred on the block
    idx = np.indices(shape).reshape(3, -1).T
    vol = layered_at(idx @ directions.T + origin).reshape(shape)
    ijk_to_lps = np.eye(4)
    ijk_to_lps[:3, :3], ijk_to_lps[:3, 3] = directions, origin
    seg = slicerio.create_segmentation(shape, ijk_to_lps)
    slicerio.add_segment(seg, vol == BONE, {"id": "b", "name": "Bone"})
    slicerio.add_segment(seg, vol == DURA, {"id": "d", "name": "Dura"})
    m = _map(tmp_path / "m.h5")
    seg_file, out = tmp_path / "ct.seg.nrrd", tmp_path / "r.h5"
    slicerio.write_segmentation(str(seg_file), seg)
    r = runner.invoke(app, ["register", str(m), "--to", str(seg_file), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    mm, deg = errors(np.asarray(got["transform"]), TRUTH)
    # a tenth of the CT's mean voxel spacing (0.47 mm), as for the axis-aligned CT above
    assert mm < 0.1 * (0.35 + 0.35 + 0.7) / 3 and deg < 0.1
    # agreement is read at the nearest CT voxel: 0.7 mm slices disagree along more of the boundaries
    assert got["unconstrained"] == [] and got["agreement"] > 0.95


def test_init_and_bad_input(tmp_path: Path) -> None:
    m, v = _map(tmp_path / "m.h5"), _volume(tmp_path / "ct.h5")
    np.save(tmp_path / "init.npy", TRUTH)
    r = runner.invoke(
        app,
        [
            "register",
            str(m),
            "--to",
            str(v),
            "-o",
            str(tmp_path / "a.h5"),
            "--json",
            "--init",
            str(tmp_path / "init.npy"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert errors(np.asarray(json.loads(r.stdout)["transform"]), TRUTH)[0] < 0.04
    not_rigid = ",".join(str(x) for x in (np.diag([2.0, 1.0, 1.0, 1.0])).reshape(-1))
    cases = [
        (["--init", not_rigid], 2, "not a rigid transform"),
        (["--init", "1,2,3"], 2, "16 numbers"),
        (["--init", str(tmp_path / "missing.npy")], 3, "no such --init file"),
        (["--labels", "bone,nerve"], 2, "has no label 'nerve'"),
        (["--init", ",".join(str(x) for x in rigid([0, 0, 0], [0, 0, 30.0]).reshape(-1))], 2, "closer"),
        (["--view", "last"], 2, "--view"),
        (["--cluster", "-1"], 2, "--cluster"),
        (["--probe", "5"], 2, "--probe"),
        (["--bias-mm", "-0.1"], 2, "--bias-mm"),
        (["--method", "sitk"], 2, "--method"),
        (["--max-pair", "nan"], 2, "--max-pair"),
    ]
    for extra, code, message in cases:
        out = tmp_path / "bad.h5"
        r = runner.invoke(app, ["register", str(m), "--to", str(v), "-o", str(out), *extra])
        assert r.exit_code == code, (extra, r.output)
        assert message in r.output and len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
        assert not out.exists()
    flat = np.zeros(MAP.shape, bool)
    flat[:2, :2, :] = True  # a sliver: too few boundary points
    r = runner.invoke(
        app, ["register", str(_map(tmp_path / "few.h5", flat)), "--to", str(v), "-o", str(tmp_path / "bad.h5")]
    )
    assert r.exit_code == 2 and "at least 12" in r.output


@pytest.mark.parametrize("view", ["ptm", "tfm"])
def test_views(tmp_path: Path, view: str) -> None:
    m, v = _map(tmp_path / "m.h5"), _volume(tmp_path / "ct.h5")
    r = runner.invoke(app, ["register", str(m), "--to", str(v), "-o", str(tmp_path / "r.h5"), "--view", view])
    assert r.exit_code == 0, r.output
    assert "translation [" in r.output and "agreement" in r.output


def test_only_the_volume_near_the_map_is_searched() -> None:
    """The target's boundary is taken within NEAR_MM of the map's known voxels (a whole CT's
    would cost gigabytes): the part is a sub-grid of the volume, its voxels the volume's."""
    from lmaps.workflow.register import NEAR_MM, volume_near_map

    big = Grid((-60.0, -60.0, -20.0), 0.4, (400, 400, 120))
    labels = layered(big)
    known = np.zeros(MAP.shape, bool)
    known[40:80, 40:80, :] = True  # a 10 x 10 mm patch of the map, x and y from 10 to 20 mm
    mine = np.where(known, 2, 0).astype(np.uint8)
    shift = rigid([0, 0, 0], [5.0, 0.0, 0.0])
    sub, part = volume_near_map(MAP, mine, shift, big, labels)
    i = np.round((np.asarray(sub.origin) - np.asarray(big.origin)) / big.voxel_mm).astype(int)
    j = i + np.asarray(sub.shape)
    np.testing.assert_array_equal(part, labels[i[0]:j[0], i[1]:j[1], i[2]:j[2]])
    lo, hi = np.asarray(sub.origin), np.asarray(sub.origin) + np.asarray(sub.shape) * sub.voxel_mm
    assert lo[0] <= 10.0 + 5.0 - NEAR_MM and hi[0] >= 20.0 + 5.0 + NEAR_MM - 0.4  # carried by the init
    assert sub.n_voxels < big.n_voxels / 4
