"""The registration experiment (issue 19) on a small block: the CT, the misalignments and the
registration's error against the known transform."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import InputError
from lmaps.simulation import registration_experiment as rx

pytestmark = pytest.mark.slow  # simulated millings: seconds

SMALL = rx.RegistrationSetup(block_mm=(20.0, 20.0, 16.0), bone_top_mm=9.0, bone_mm=5.0, ridge_mm=1.5,
                             ct_margin_mm=3.0)


def test_an_unmoved_unblurred_ct_on_the_map_s_grid_is_the_environment() -> None:
    s = replace(SMALL, ct_voxel_mm=SMALL.voxel_mm, ct_margin_mm=0.0, blur=0.0)
    g, lab = s.ct("ridged", np.eye(4), 0)
    assert g == s.grid
    np.testing.assert_array_equal(lab, s.environment("ridged").volume)


def test_misalignments_have_the_asked_size_and_differ_by_seed() -> None:
    a, b = SMALL.misalignment(0), SMALL.misalignment(1)
    for T in (a, b):
        assert np.linalg.norm(T[:3, 3]) == pytest.approx(2.0)
        assert np.degrees(np.linalg.norm(Rotation.from_matrix(T[:3, :3]).as_rotvec())) == pytest.approx(3.0)
    assert not np.allclose(a, b)


def test_blur_moves_only_boundary_voxels_to_a_neighbour_s_label() -> None:
    _, sharp = replace(SMALL, blur=0.0).ct("flat", np.eye(4), 0)
    _, blurred = SMALL.ct("flat", np.eye(4), 0)
    changed = np.argwhere(blurred != sharp)
    assert changed.size > 0
    col = sharp[0, 0, :]  # flat layers: every column alike
    faces = np.flatnonzero(col[1:] != col[:-1])  # a face between voxels k and k + 1
    assert set(changed[:, 2].tolist()) <= set(faces.tolist()) | set((faces + 1).tolist())
    for i, j, k in changed[:20]:
        assert blurred[i, j, k] in (col[max(k - 1, 0)], col[min(k + 1, col.size - 1)])  # a neighbour's label


def test_the_registration_recovers_the_misalignment() -> None:
    """The error with a 2 mm / 3 degree misalignment is the error with none (the map's own
    bias), within a tenth of a millimetre: the misalignment itself is recovered."""
    run = SMALL.run("ridged", "raster", "complete", 0)
    points = {f: src for f, _, src in rx.map_points(SMALL, run, (0.02, 1.0))}
    still = replace(SMALL, translation_mm=0.0, rotation_deg=0.0)
    rows = {}
    for name, s in (("moved", SMALL), ("still", still)):
        T = s.misalignment(0)
        rows[name] = rx.register_points(points[1.0], rx.ct_points(s.ct("ridged", T, 0)), T)
    assert not rows["moved"]["failed"] and not rows["still"]["failed"]
    assert float(str(rows["moved"]["error_mm"])) < 0.5
    assert abs(float(str(rows["moved"]["error_mm"])) - float(str(rows["still"]["error_mm"]))) < 0.1
    T = SMALL.misalignment(0)
    early = rx.register_points(points[0.02], rx.ct_points(SMALL.ct("ridged", T, 0)), T)
    assert early["failed"] and "at least 12" in str(early["failed"])  # still in the air: nothing to register
    assert np.isnan(float(str(early["error_mm"]))) and early["covered"] is False


def test_a_map_entered_share_by_share_is_the_map_entered_at_once() -> None:
    """map_points enters one map share by share; the PTM after a share is that of a map given
    the first steps at once."""
    from lmaps.mapping.labels import LabelTable
    from lmaps.mapping.views import project
    from lmaps.mapping.voxel_map import MapSettings, VoxelMap
    from lmaps.registration import boundary_points

    run = SMALL.run("ridged", "raster", "complete", 0)
    f, k, src = rx.map_points(SMALL, run, (0.3, 0.6))[1]
    m = VoxelMap(SMALL.grid, LabelTable.default(), MapSettings.from_level("opt1+2", SMALL.shapes))
    m.insert_batch(run.readings[:k], run.times[:k], run.map_positions[:k], run.directions[:k])
    once = boundary_points(SMALL.grid, project(m.histories(), "ptm").reshape(SMALL.grid.shape), (2, 3))
    assert f == 0.6 and src.n == once.n > 0
    np.testing.assert_array_equal(src.points_mm, once.points_mm)


def test_bad_setups_are_refused() -> None:
    with pytest.raises(InputError, match="fractions"):
        replace(SMALL, fractions=(0.0,))
    with pytest.raises(InputError, match="environment"):
        SMALL.environment("wavy")


runner = CliRunner()


def test_the_command_writes_its_rows_report_and_checks(tmp_path: Path) -> None:
    out = tmp_path / "reg"
    argv = ["experiment", "registration", "--out", str(out), "--seeds", "2", "--fractions", "0.5,1",
            "--environments", "ridged", "--paths", "raster", "--explorations", "complete", "--quiet", "--json"]
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["targets"] == 2 and "rows" not in doc
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 2 * 2 and all(tuple(x) == rx.ROW_KEYS for x in rows)
    # the row keys scripts rely on (issue 19's interface)
    issue = {"method", "environment", "path", "exploration", "fraction_milled", "misalignment_mm",
             "misalignment_deg", "seed", "error_mm", "error_deg", "sd_mm"}
    assert issue <= set(rows[0]) and rows[0]["misalignment_mm"] == 2.0 and rows[0]["method"] == "icp"
    page = (out / "report.html").read_text()
    assert "targets, checked" in page and "data:image/png;base64" in page
    bad = runner.invoke(app, ["experiment", "registration", "--out", str(tmp_path / "x"), "--paths", "zigzag"])
    assert bad.exit_code == 2 and "zigzag" in bad.output and "Traceback" not in bad.output
    assert not (tmp_path / "x").exists()


def test_a_small_patch_in_a_wrong_minimum_is_not_reported_pinned() -> None:
    # the experiment's partial Brownian map of seed 8 after a quarter of its steps: 120 boundary
    # points of one patch. The fit lands 93 degrees off, in a minimum where the probe finds every
    # direction pinned (so it was reported, before the check for other minima); fits from starts
    # moved the probe's distance along the pinned directions find better fits elsewhere, so the
    # registration is not reported pinned (and map export / navigate refuse it)
    s = rx.RegistrationSetup()
    run = s.run("ridged", "brownian", "partial", 8)
    T = s.misalignment(8)
    (_, _, source), = rx.map_points(s, run, (0.25,))
    row = rx.register_points(source, rx.ct_points(s.ct("ridged", T, 8)), T, rx.map_bias_mm(s.shapes, s.voxel_mm))
    assert source.n < 200 and float(str(row["error_deg"])) > 45.0
    assert row["unconstrained"] != "" and row["covered"] is False
