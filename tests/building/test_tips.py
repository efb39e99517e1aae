"""Tips at classification times, against poses whose tips are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lmaps.building.build import build_map, map_labels
from lmaps.building.grid import auto_grid, check_memory
from lmaps.building.tips import TipOptions, tip_timeline
from lmaps.calibration.compliance import Compliance
from lmaps.calibration.tool import ToolModel
from lmaps.errors import GridError, InputError, LabelError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.sensing.timeline import Timeline
from lmaps.types import ForceLog, PoseLog

DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # 180 deg about x: R = diag(1, -1, -1)
MS = 1_000_000


def straight_poses(n: int = 101, v: float = 10.0) -> PoseLog:
    t = np.arange(n, dtype=np.int64) * 10 * MS  # 100 Hz
    p = np.column_stack([v * t * 1e-9, np.full(n, 5.0), np.full(n, 200.0)])
    return PoseLog(t, p, np.tile(DOWN, (n, 1)))


def test_tips_of_a_straight_motion_are_exact() -> None:
    poses = straight_poses()
    tool = ToolModel.from_blueprint([1.0, 2.0, 180.0])
    q = np.array([15, 123, 555, 999]) * MS
    tips = tip_timeline(poses, q, tool)
    expected = np.column_stack([10.0 * q * 1e-9 + 1.0, np.full(4, 5.0 - 2.0), np.full(4, 200.0 - 180.0)])
    np.testing.assert_allclose(tips.tips_mm, expected, atol=1e-9)
    np.testing.assert_allclose(tips.directions, np.tile([1.0, 0.0, 0.0], (4, 1)), atol=1e-9)
    np.testing.assert_allclose(tips.speed_mm_s, 10.0, rtol=1e-9)


def test_deflection_is_added_in_the_tool_frame() -> None:
    poses = straight_poses()
    tool = ToolModel.from_blueprint([0.0, 0.0, 180.0])
    t_f = np.arange(0, 1_000, 7, dtype=np.int64) * MS
    f = np.tile([10.0, 4.0, 0.0], (t_f.size, 1))  # N, tool frame
    force = ForceLog(t_f, f, np.zeros_like(f))
    comp = Compliance.per_axis([0.05, 0.02, 0.01])
    q = np.array([100, 500]) * MS
    plain = tip_timeline(poses, q, tool)
    bent = tip_timeline(poses, q, tool, force=force, compliance=comp)
    # C F = (0.5, 0.08, 0); R = diag(1, -1, -1) turns it into (0.5, -0.08, 0) in the base frame.
    np.testing.assert_allclose(bent.tips_mm - plain.tips_mm, np.tile([0.5, -0.08, 0.0], (2, 1)), atol=1e-12)
    np.testing.assert_allclose(bent.deflection_mm, np.tile([0.5, -0.08, 0.0], (2, 1)), atol=1e-12)


def test_orientation_is_interpolated_spherically() -> None:
    t = np.array([0, 100], dtype=np.int64) * MS
    rot = Rotation.from_euler("z", [[0.0], [90.0]], degrees=True)
    poses = PoseLog(t, np.zeros((2, 3)), rot.as_quat())
    tool = ToolModel.from_blueprint([10.0, 0.0, 0.0])
    tips = tip_timeline(poses, np.array([50 * MS]), tool, options=TipOptions(max_gap_s=1.0))
    a = np.deg2rad(45.0)
    np.testing.assert_allclose(tips.tips_mm[0], [10 * np.cos(a), 10 * np.sin(a), 0.0], atol=1e-9)


def test_pose_gaps_and_coverage_are_refused_or_dropped() -> None:
    poses = straight_poses()
    keep = np.ones(poses.t_ns.size, dtype=bool)
    keep[40:70] = False  # a 0.31 s gap
    gappy = PoseLog(poses.t_ns[keep], poses.position[keep], poses.orientation[keep])
    tool = ToolModel.from_blueprint([0.0, 0.0, 180.0])
    q = np.array([100, 500, 2000]) * MS  # one in the gap, one after the end
    with pytest.raises(InputError, match=r"2 of 3 classification times.*--trim"):
        tip_timeline(gappy, q, tool)
    tips = tip_timeline(gappy, q, tool, options=TipOptions(drop_uncovered=True))
    assert tips.uncovered == 2 and tips.kept.tolist() == [True, False, False]
    with pytest.raises(InputError, match="none is left"):
        tip_timeline(gappy, np.array([5000 * MS]), tool, options=TipOptions(drop_uncovered=True))
    with pytest.raises(InputError, match="empty"):
        tip_timeline(gappy, np.array([], dtype=np.int64), tool)


def test_the_pose_samples_beside_a_long_gap_are_covered() -> None:
    poses = straight_poses()
    keep = np.ones(poses.t_ns.size, dtype=bool)
    keep[1:70] = False  # the first pose, then a 0.7 s gap
    gappy = PoseLog(poses.t_ns[keep], poses.position[keep], poses.orientation[keep])
    q = gappy.t_ns[:3]  # the first pose, the one after the gap, the next
    tips = tip_timeline(gappy, q, ToolModel.from_blueprint([0.0, 0.0, 180.0]))
    np.testing.assert_allclose(tips.tips_mm[:, 0], gappy.position[:3, 0], atol=1e-9)
    with pytest.raises(InputError, match=r"1 of 1 classification times"):
        tip_timeline(gappy, q[:1] + MS, ToolModel.from_blueprint([0.0, 0.0, 180.0]))


def test_slow_motion_has_no_direction() -> None:
    poses = straight_poses(v=0.1)
    tips = tip_timeline(
        poses, np.array([500 * MS]), ToolModel.from_blueprint([0, 0, 180]), options=TipOptions(min_speed_mm_s=0.5)
    )
    assert np.all(tips.directions == 0) and tips.speed_mm_s[0] == pytest.approx(0.1)


def test_a_tool_for_another_frame_is_refused() -> None:
    tool = ToolModel(np.array([0.0, 0.0, 180.0]), name="t", flange_frame="tracker_marker")
    with pytest.raises(InputError, match="calibrated for 'tracker_marker'"):
        tip_timeline(straight_poses(), np.array([10 * MS]), tool)


def test_labels_map_by_name_and_unknown_names_are_refused() -> None:
    table = LabelTable.default()
    tl = Timeline(
        np.array([0, 1], dtype=np.int64),
        np.array([1, 2], dtype=np.int16),
        np.ones(2, dtype=np.float32),
        ("unknown", "air", "bone"),
    )
    assert map_labels(tl, "force", table).tolist() == [table.code("empty"), table.code("bone")]
    odd = Timeline(tl.t_ns, tl.codes, tl.score, ("unknown", "air", "cartilage"))
    with pytest.raises(LabelError, match="cartilage"):
        map_labels(odd, "force", table)


def test_grid_auto_and_memory_guard() -> None:
    g = auto_grid(np.array([[0.0, 0.0, 0.0], [10.0, 4.0, 2.0]]), 0.5, 2.75, 1.0)
    assert g.origin_mm == (-4.0, -4.0, -4.0) and g.voxel_mm == 0.5
    assert np.all(np.asarray(g.origin_mm) + g.extent_mm >= [13.75, 7.75, 5.75])
    with pytest.raises(GridError, match="MB"):
        check_memory(Grid((0, 0, 0), 0.01, (4000, 4000, 400)), 8192)


def test_build_map_enters_every_classified_time() -> None:
    poses = straight_poses()
    n = 50
    t = np.linspace(0, 1000, n).astype(np.int64) * MS
    tl = Timeline(t, np.full(n, 2, dtype=np.int16), np.ones(n, np.float32), ("unknown", "empty", "bone", "dura"))
    built = build_map(poses, tl, ToolModel.from_blueprint([0, 0, 180]), voxel_mm=1.0)
    assert built.report.entries == n and built.report.naive_fallbacks == 0
    h = built.map.histories()
    assert set(np.unique(h.label).tolist()) <= {1, 2}
    with pytest.raises(InputError, match="force stream"):
        build_map(poses, tl, ToolModel.from_blueprint([0, 0, 180]), compliance=Compliance.per_axis([0.1] * 3))
