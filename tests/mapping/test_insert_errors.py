from __future__ import annotations

import numpy as np
import pytest

from lmaps.errors import InputError, LabelError
from lmaps.mapping.grid import Grid
from lmaps.mapping.voxel_map import MapSettings, VoxelMap


def fresh(level: str = "opt1+2") -> VoxelMap:
    return VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (10, 10, 10)), settings=MapSettings.from_level(level))


def test_nan_and_infinite_positions_are_refused() -> None:
    m = fresh()
    with pytest.raises(InputError, match="non-finite position at entry 1"):
        m.insert_batch([2, 2], [0.0, 1.0], [[5, 5, 5], [np.nan, 5, 5]])
    with pytest.raises(InputError, match="non-finite position"):
        m.insert(2, 0.0, (np.inf, 0, 0))
    assert m.histories().n_runs == 0


def test_times_going_backwards_are_refused() -> None:
    m = fresh()
    with pytest.raises(InputError, match="backwards at entry 2"):
        m.insert_batch([2, 2, 2], [0.0, 1.0, 0.5], np.full((3, 3), 5.0))
    m.insert(2, 3.0, (5, 5, 5))
    with pytest.raises(InputError, match="before the map's last entry"):
        m.insert(2, 2.0, (5, 5, 5))


def test_labels_outside_the_table_are_refused() -> None:
    with pytest.raises(LabelError, match="code 7"):
        fresh().insert(7, 0.0, (5, 5, 5))


def test_zero_direction_falls_back_to_the_naive_shape_and_is_counted() -> None:
    m = fresh()
    r = m.insert_batch([2, 2], [0.0, 1.0], [[5.5, 5.5, 5.5], [5.5, 5.5, 5.5]], [[0, 0, 0], [1, 0, 0]])
    assert r.naive_fallbacks == 1
    naive = fresh("opt1+2")
    naive.insert(2, 0.0, (5.5, 5.5, 5.5))  # no direction at all: naive shape, not a fallback
    assert naive.report.naive_fallbacks == 0 and naive.histories().n_runs == 57


def test_mismatched_lengths_and_unknown_level() -> None:
    with pytest.raises(InputError, match="lengths differ"):
        fresh().insert_batch([2, 2], [0.0], [[1, 1, 1], [2, 2, 2]])
    with pytest.raises(InputError, match="unknown optimisation level"):
        MapSettings.from_level("3")


def test_entries_outside_the_grid_are_reported() -> None:
    m = fresh()
    r = m.insert_batch([2, 2], [0.0, 1.0], [[-40, 5, 5], [0.5, 5.5, 5.5]])
    assert r.entries_outside == 1 and r.entries_clipped == 2 and r.clipped_events > 57
