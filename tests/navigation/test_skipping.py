"""Region skipping on a map whose known-empty region covers some of the path's segments."""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable
from lmaps.navigation import skippable_segments

BONE = LabelTable.default().code("bone")
GRID = Grid((0.0, 0.0, 0.0), 0.5, (60, 20, 20))  # 30 x 10 x 10 mm


def milled_map() -> np.ndarray:
    """Bone everywhere, the slab x in [0, 15) mm milled out (known empty), unknown beyond 25 mm."""
    lab = np.full(GRID.shape, BONE, dtype=np.uint8)
    lab[:30] = EMPTY
    lab[50:] = UNKNOWN
    return lab


def test_segments_inside_the_empty_region_are_skipped_with_the_time_saved() -> None:
    y = z = 5.0
    path = np.array([[2.0, y, z], [6.0, y, z], [10.0, y, z], [14.0, y, z], [18.0, y, z], [22.0, y, z], [28.0, y, z]])
    # active radius 1.5 mm, + voxel half diagonal 0.433 mm: a segment is clear when it stays
    # > 1.933 mm from every non-empty centre; the nearest bone centre is x = 15.25 mm
    plan = skippable_segments(GRID, milled_map(), path, 3.0, feed_mm_s=2.0, rapid_mm_s=20.0)
    assert plan.skippable.tolist() == [True, True, False, False, False, False]
    np.testing.assert_allclose(plan.length_mm, [4, 4, 4, 4, 4, 6])
    assert plan.milling_time_s == pytest.approx(26 / 2.0)
    assert plan.time_saved_s == pytest.approx(8 * (1 / 2.0 - 1 / 20.0))
    assert plan.runs().tolist() == [[0, 2]]


def test_the_margin_is_the_active_radius_plus_half_a_voxel_diagonal() -> None:
    y = z = 5.0
    need = 1.5 + 0.5 * np.sqrt(3) / 2
    clear = 15.25 - need - 0.25  # half a voxel short of the bound
    just_not = 15.25 - need + 1e-3
    path = np.array([[2.0, y, z], [clear, y, z], [2.0, y, z], [just_not, y, z]])
    plan = skippable_segments(GRID, milled_map(), path, 3.0, feed_mm_s=1.0, rapid_mm_s=10.0)
    # the check is a lower bound: it may refuse a segment within a fraction of a voxel of the
    # bound, never accept one that crosses it
    assert plan.skippable.tolist() == [True, True, False]


def test_beyond_the_grid_and_unknown_are_never_skipped() -> None:
    lab = np.full(GRID.shape, EMPTY, dtype=np.uint8)
    lab[40, 10, 10] = UNKNOWN
    # to 0.5 mm of the grid's top (z = 10 mm), back, then onto the unknown voxel's centre
    path = np.array([[5, 5, 5], [10, 5, 5], [10, 5, 9.5], [10, 5, 7], [15, 5, 5], [20.25, 5.25, 5.25]], dtype=float)
    plan = skippable_segments(GRID, lab, path, 2.0, feed_mm_s=1.0, rapid_mm_s=10.0)
    assert plan.skippable.tolist() == [True, False, False, True, False]


def test_a_map_that_knows_nothing_skips_nothing() -> None:
    lab = np.zeros(GRID.n_voxels, dtype=np.uint8)
    plan = skippable_segments(GRID, lab, [[5.0, 5.0, 5.0], [6.0, 5.0, 5.0]], 1.0, feed_mm_s=1.0, rapid_mm_s=5.0)
    assert not plan.skippable.any() and plan.time_saved_s == 0.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"path_mm": [[0.0, 0.0, 0.0]]}, "N >= 2"),
        ({"path_mm": [[0.0, 0.0, np.nan], [1.0, 1.0, 1.0]]}, "NaN"),
        ({"active_diameter_mm": -1.0}, "active diameter"),
        ({"feed_mm_s": 0.0}, "feed speed"),
        ({"rapid_mm_s": float("inf")}, "rapid speed"),
        ({"map_labels": np.ones(7, np.uint8)}, "7 voxels"),
    ],
)
def test_bad_input_is_refused(kwargs, match) -> None:  # type: ignore[no-untyped-def]
    args = {
        "map_labels": milled_map(),
        "path_mm": [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]],
        "active_diameter_mm": 2.0,
        "feed_mm_s": 1.0,
        "rapid_mm_s": 10.0,
    }
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        skippable_segments(GRID, **args)
