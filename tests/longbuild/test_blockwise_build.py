"""The map built from streams of blocks equals the map built from the whole logs: tiny
blocks (1, 2, 3, 7 samples) against one block, every optimisation level, with a compliance,
duplicate pose times, a pose gap and times outside the poses (dropped with trim)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lmaps.building.build import EntryBlock, StreamedMap, build_map, build_map_blocks
from lmaps.building.tips import TipOptions
from lmaps.calibration.compliance import Compliance
from lmaps.calibration.tool import ToolModel
from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.voxel_map import LEVELS, MapSettings
from lmaps.sensing.timeline import Timeline
from lmaps.types import ForceLog, PoseLog

# exhaustive block-wise == one-shot sweeps; the default suite runs the block-wise paths
# through every step and the sample-data regression (tests/workflow)
pytestmark = pytest.mark.slow

MS = 1_000_000


def recording(seed: int = 3) -> tuple[PoseLog, ForceLog, Timeline]:
    """A wandering tool: poses at ~100 Hz with repeated time stamps and a 0.3 s gap, forces
    at an irregular rate, a force timeline at its own irregular times reaching past the poses."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.integers(5, 15, 300)) * MS
    t[40:43] = t[40]  # repeated stamps
    t[150:] += 300 * MS  # a gap longer than max_gap
    t = np.sort(t).astype(np.int64)
    p = np.cumsum(rng.normal(0.0, 0.05, (t.size, 3)), axis=0) + np.array([10.0, 10.0, 30.0])
    p[60:90] = p[60]  # standing still: naive shapes
    angles = np.cumsum(rng.normal(0, 0.01, (t.size, 3)), axis=0)
    angles[60:90] = angles[60]
    rot = Rotation.from_euler("xyz", angles) * Rotation.from_quat([1.0, 0.0, 0.0, 0.0])
    poses = PoseLog(t, p, rot.as_quat(), child_frame_id="flange")
    tf = np.sort(rng.integers(int(t[0]) - 50 * MS, int(t[-1]) + 50 * MS, 250)).astype(np.int64)
    tf[10:12] = tf[10]
    f = rng.normal(0.0, 3.0, (tf.size, 3))
    force = ForceLog(tf, f, np.zeros_like(f))
    tq = np.sort(rng.integers(int(t[0]) - 30 * MS, int(t[-1]) + 30 * MS, 400)).astype(np.int64)
    tq[100:103] = tq[100]
    codes = rng.integers(0, 5, tq.size).astype(np.int16)
    tl = Timeline(tq, codes, rng.random(tq.size).astype(np.float32), ("unknown", "off", "air", "bone", "dura"))
    return poses, force, tl


def blocks_of(log: PoseLog | ForceLog | Timeline, n: int) -> Iterator[PoseLog | ForceLog | Timeline]:
    size = log.t_ns.size
    for lo in range(0, size, n):
        sl = slice(lo, lo + n)
        if isinstance(log, PoseLog):
            yield PoseLog(log.t_ns[sl], log.position[sl], log.orientation[sl], log.frame_id, log.child_frame_id)
        elif isinstance(log, ForceLog):
            yield ForceLog(log.t_ns[sl], log.force[sl], log.torque[sl], log.frame_id)
        else:
            yield Timeline(log.t_ns[sl], log.codes[sl], log.score[sl], log.names)


def streamed(poses: PoseLog, force: ForceLog | None, tl: Timeline, n: int, **kw: object
             ) -> tuple[StreamedMap, list[EntryBlock]]:
    seen: list[EntryBlock] = []
    built = build_map_blocks(
        lambda: blocks_of(poses, n), lambda: blocks_of(tl, n), TOOL, n_times=tl.t_ns.size, names=tl.names,
        frames=(poses.frame_id, poses.child_frame_id), sensor="force",
        force=None if force is None else (lambda: blocks_of(force, n)), on_entries=seen.append, **kw)  # type: ignore[arg-type]
    return built, seen


TOOL = ToolModel.from_blueprint([0.5, -0.3, 20.0])
COMP = Compliance.per_axis([0.02, 0.03, 0.01])
TRIM = TipOptions(drop_uncovered=True)


BOX = Grid.from_bounds((0.0, 0.0, 0.0), (20.0, 20.0, 20.0), 0.5)


@pytest.mark.parametrize("level", list(LEVELS))
@pytest.mark.parametrize(("n", "grid"), [(1, None), (2, BOX), (7, None), (10_000, BOX)])
def test_blockwise_build_equals_the_one_shot_build(level: str, n: int, grid: Grid | None) -> None:
    poses, force, tl = recording()
    settings = MapSettings.from_level(level, ShapeSpec(1.5, 2.0))
    kw = {"compliance": COMP, "settings": settings, "grid": grid, "voxel_mm": 0.5, "tip_options": TRIM}
    whole = build_map(poses, tl, TOOL, sensor="force", force=force, **kw)  # type: ignore[arg-type]
    built, seen = streamed(poses, force, tl, n, **kw)
    assert built.map.grid == whole.map.grid
    assert built.map.histories().equals(whole.map.histories())
    assert built.report == whole.report
    assert built.t0_ns == whole.t0_ns and built.uncovered == whole.tips.uncovered > 0
    assert built.entries == whole.tips.t_ns.size
    for name, got in (("t_ns", "t_ns"), ("tips_mm", "tips_mm"), ("directions", "directions"),
                      ("deflection_mm", "deflection_mm")):
        a = np.concatenate([getattr(b.tips, got) for b in seen])
        np.testing.assert_array_equal(a, getattr(whole.tips, name), err_msg=name)
    np.testing.assert_array_equal(np.concatenate([b.times_s for b in seen]), whole.times_s)
    np.testing.assert_array_equal(np.concatenate([b.labels for b in seen]), whole.labels)
    assert built.deflection_mm_max == float(np.linalg.norm(whole.tips.deflection_mm, axis=1).max())
    assert whole.report.naive_fallbacks > 0 or level in ("none", "opt2")


@pytest.mark.parametrize("n", [1, 4])
def test_blockwise_build_without_compliance_and_one_entry(n: int) -> None:
    poses, _, tl = recording(5)
    one = Timeline(tl.t_ns[50:51], tl.codes[50:51], tl.score[50:51], tl.names)
    for t in (tl, one):
        whole = build_map(poses, t, TOOL, sensor="force", tip_options=TRIM)
        built, _ = streamed(poses, None, t, n, tip_options=TRIM)
        assert built.map.histories().equals(whole.map.histories())
        assert built.report == whole.report


def test_blockwise_build_refuses_as_the_one_shot_build() -> None:
    poses, _, tl = recording()
    with pytest.raises(InputError) as whole:
        build_map(poses, tl, TOOL, sensor="force")
    with pytest.raises(InputError) as blocks:
        streamed(poses, None, tl, 3)
    assert str(blocks.value) == str(whole.value)
    assert "pass --trim to drop them" in str(whole.value)
    with pytest.raises(InputError, match="classification timeline is empty"):
        streamed(poses, None, Timeline(np.zeros(0, np.int64), np.zeros(0, np.int16), np.zeros(0, np.float32),
                                       tl.names), 3)
    late = Timeline(tl.t_ns + 10**12, tl.codes, tl.score, tl.names)
    with pytest.raises(InputError) as whole:
        build_map(poses, late, TOOL, sensor="force", tip_options=TRIM)
    with pytest.raises(InputError) as blocks:
        streamed(poses, None, late, 5, tip_options=TRIM)
    assert str(blocks.value) == str(whole.value) and "none is left" in str(whole.value)
