"""The distance fields against brute force over every mask voxel (the slow oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.mapping.grid import Grid
from lmaps.navigation._field import DistanceField, sample_segments, segment_groups, segment_point_distance


def brute(grid: Grid, mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    centres = grid.all_centres()[mask.ravel()]
    return segment_point_distance(a, b, np.broadcast_to(centres, (a.shape[0], *centres.shape))).min(axis=1)


@pytest.mark.parametrize("seed", range(5))
def test_upper_is_near_exact_and_lower_is_a_bound(seed) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    grid = Grid((-1.0, 2.0, 0.5), 0.5, (14, 12, 10))
    mask = rng.random(grid.shape) < 0.02
    mask[0, 0, 0] = True
    field = DistanceField.of_mask(grid, mask)
    lo_mm, hi_mm = grid.origin, grid.origin + grid.extent_mm
    a = rng.uniform(lo_mm, hi_mm, (400, 3))
    b = a + rng.normal(0.0, 1.5, (400, 3))
    b[:50] = a[:50]  # standing still
    s = sample_segments(a, b, grid.voxel_mm / 2)
    exact = brute(grid, mask, a, b)
    upper = field.upper(a, b, s)
    lower = field.lower(s)
    assert np.all(upper >= exact - 1e-9)
    assert np.all(upper - exact <= 0.2 * grid.voxel_mm)  # a fraction of a voxel at worst
    assert np.mean(upper - exact < 1e-9) > 0.99  # and exact almost always
    assert np.all(lower <= exact + 1e-9)


def test_padding_puts_the_outside_beyond_the_grid() -> None:
    grid = Grid((0.0, 0.0, 0.0), 1.0, (5, 5, 5))
    field = DistanceField.of_mask(grid, np.zeros(grid.shape, dtype=bool), pad=1, pad_value=True)
    p = np.array([[2.5, 2.5, 2.5], [0.5, 2.5, 2.5]])
    np.testing.assert_allclose(field.at_points(p), [3.0, 1.0])
    assert field.deepest() == 3.0


def test_an_empty_mask_is_infinitely_far() -> None:
    grid = Grid((0.0, 0.0, 0.0), 1.0, (3, 3, 3))
    field = DistanceField.of_mask(grid, np.zeros(grid.shape, dtype=bool))
    a = np.zeros((2, 3))
    s = sample_segments(a, a + 1, 0.5)
    assert field.empty and np.all(np.isinf(field.upper(a, a + 1, s))) and np.all(np.isinf(field.lower(s)))


@pytest.mark.parametrize("pad", [0, 1])
def test_the_compiled_upper_equals_upper_over_segment_groups(pad: int) -> None:
    rng = np.random.default_rng(11 + pad)
    grid = Grid((-1.0, 2.0, 0.5), 0.5, (14, 12, 1 + 9 * pad))  # a grid one voxel thick as well
    mask = rng.random(grid.shape) < 0.03
    mask[0, 0, 0] = True
    field = DistanceField.of_mask(grid, mask, pad=pad, pad_value=bool(pad))
    lo_mm, hi_mm = grid.origin, grid.origin + grid.extent_mm
    a = rng.uniform(lo_mm - 1.0, hi_mm + 1.0, (500, 3))  # some beyond the grid
    b = a + rng.normal(0.0, 1.5, (500, 3)) * rng.uniform(0.0, 3.0, (500, 1))  # slow and fast
    b[:50] = a[:50]
    want = np.empty(a.shape[0])
    for sel, s in segment_groups(a, b, grid.voxel_mm / 2):
        want[sel] = field.upper(a[sel], b[sel], s)
    # the same numbers up to rounding (numpy's einsum sums |d|^2 in another order)
    np.testing.assert_allclose(field.upper_segments(a, b, grid.voxel_mm / 2), want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(field.upper_segments(a[:1], b[:1], grid.voxel_mm / 2), want[:1], rtol=0, atol=1e-12)
    assert field.upper_segments(a[:0], b[:0], grid.voxel_mm / 2).shape == (0,)
