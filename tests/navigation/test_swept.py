"""The swept-sphere cover test against brute force over every voxel centre."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from lmaps.mapping.grid import Grid
from lmaps.navigation._field import segment_min_distance
from lmaps.navigation._swept import nearest_distance, sweep_covers


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.2, 3.0), st.floats(0.01, 0.6))
def test_sweep_covers_equals_brute_force(seed: int, radius: float, density: float) -> None:
    rng = np.random.default_rng(seed)
    grid = Grid((-1.0, 0.5, 2.0), 0.5, (9, 7, 6))
    mask = rng.random(grid.shape) < density * 0.1
    n = 40
    a = grid.origin + rng.uniform(-0.2, 1.2, (n, 3)) * np.asarray(grid.shape) * grid.voxel_mm
    b = a + rng.normal(scale=1.0, size=(n, 3)) * (rng.random((n, 1)) < 0.7)
    got = sweep_covers(grid, mask, a, b, radius)
    centres = grid.all_centres()[mask.ravel()]
    if centres.shape[0] == 0:
        assert not got.any()
        return
    d = segment_min_distance(a, b, np.broadcast_to(centres, (n, *centres.shape)))
    # a centre exactly at the radius may round either way
    clear = np.abs(d - radius) > 1e-9
    np.testing.assert_array_equal(got[clear], (d <= radius)[clear])


def test_a_centre_at_the_radius_is_covered_and_beyond_is_not() -> None:
    grid = Grid((0.0, 0.0, 0.0), 1.0, (5, 5, 5))
    mask = np.zeros(grid.shape, dtype=bool)
    mask[4, 2, 2] = True  # centre (4.5, 2.5, 2.5)
    a = np.array([[0.5, 2.5, 2.5], [0.5, 2.5, 2.5]])
    b = np.array([[2.5, 2.5, 2.5], [2.49, 2.5, 2.5]])
    np.testing.assert_array_equal(sweep_covers(grid, mask, a, b, 2.0), [True, False])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 30))
def test_nearest_distance_equals_brute_force(seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(25, 3)) * 3
    b = a + rng.normal(size=(25, 3)) * (rng.random((25, 1)) < 0.7)
    pts = rng.normal(size=(k, 3)) * 3
    got = nearest_distance(a, b, pts)
    if k == 0:
        assert np.all(np.isinf(got))
    else:
        np.testing.assert_allclose(got, segment_min_distance(a, b, np.broadcast_to(pts, (25, k, 3))), atol=1e-12)
