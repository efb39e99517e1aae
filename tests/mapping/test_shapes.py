"""Stencil voxel counts against lattice-point counts worked out independently."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lmaps.mapping.grid import Grid
from lmaps.mapping.shapes import ShapeSpec, StencilCache, stamp


def lattice_points(r: float, shift: float = 0.0) -> list[tuple[float, float, float]]:
    """Points (i + shift, j + shift, k + shift) with norm <= r: brute force over integers."""
    n = int(r) + 2
    pts = []
    for i, j, k in itertools.product(range(-n, n + 1), repeat=3):
        p = (i + shift, j + shift, k + shift)
        if p[0] ** 2 + p[1] ** 2 + p[2] ** 2 <= r * r + 1e-9:
            pts.append(p)
    return pts


def test_tool_sphere_at_a_voxel_centre_has_57_voxels() -> None:
    # Integer points with |x|^2 <= 2.25^2 = 5.06: norms^2 0,1,2,3,4,5 -> 1+6+12+8+6+24.
    assert len(lattice_points(2.25)) == 57
    grid = Grid((0.0, 0.0, 0.0), 1.0, (20, 20, 20))
    st, _ = stamp(StencilCache(grid, ShapeSpec()), np.array([[10.5, 10.5, 10.5]]), None)
    assert st.voxel.size == 57 and not st.passive.any()


def test_tool_sphere_at_a_voxel_corner_has_56_voxels() -> None:
    assert len(lattice_points(2.25, 0.5)) == 56
    grid = Grid((0.0, 0.0, 0.0), 1.0, (20, 20, 20))
    st, _ = stamp(StencilCache(grid, ShapeSpec()), np.array([[10.0, 10.0, 10.0]]), None)
    assert st.voxel.size == 56


def test_directional_shape_splits_front_and_back() -> None:
    big = lattice_points(2.75)
    tool = lattice_points(2.25)
    front = [p for p in big if p[0] >= 0]
    back_tool = [p for p in tool if p[0] < 0]
    assert (len(big), len(front), len(back_tool)) == (81, 51, 18)
    grid = Grid((0.0, 0.0, 0.0), 1.0, (20, 20, 20))
    st, used = stamp(
        StencilCache(grid, ShapeSpec()), np.array([[10.5, 10.5, 10.5]]), np.array([[3.0, 0.0, 0.0]])
    )
    assert used.tolist() == [True]
    assert int((~st.passive).sum()) == 51 and int(st.passive.sum()) == 18


@pytest.mark.parametrize("voxel", [0.25, 0.5])
def test_sphere_volume_converges_to_the_ball(voxel: float) -> None:
    grid = Grid((0.0, 0.0, 0.0), voxel, (60, 60, 60))
    cache = StencilCache(grid, ShapeSpec())
    n_tool, n_active = cache.stencil_sizes(0)
    for n, d in ((n_tool, 4.5), (n_active, 5.5)):
        ball = 4 / 3 * np.pi * (d / 2) ** 3
        assert abs(n * voxel**3 - ball) / ball < 0.06


def test_stamp_partly_outside_is_clipped_and_counted() -> None:
    grid = Grid((0.0, 0.0, 0.0), 1.0, (10, 10, 10))
    cache = StencilCache(grid, ShapeSpec())
    st, _ = stamp(cache, np.array([[0.5, 5.5, 5.5], [5.5, 5.5, 5.5], [-50.5, 0.5, 0.5]]), None)
    inside = [p for p in lattice_points(2.25) if p[0] + 0.5 >= 0.5]  # x index >= 0
    per_entry = np.bincount(st.entry, minlength=3)
    assert per_entry.tolist() == [len(inside), 57, 0]
    assert st.clipped.tolist() == [57 - len(inside), 0, 57]


def test_snapping_error_is_at_most_an_eighth_voxel_per_axis() -> None:
    grid = Grid((0.0, 0.0, 0.0), 1.0, (10, 10, 10))
    cache = StencilCache(grid, ShapeSpec(subvoxel=4))
    p = np.random.default_rng(3).uniform(0, 10, (1000, 3))
    assert np.abs(cache.snapped_positions(p) - p).max() <= 0.125 + 1e-12
