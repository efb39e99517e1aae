from __future__ import annotations

import numpy as np
import pytest

from lmaps.errors import GridError, LabelError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable


def test_world_index_round_trip() -> None:
    g = Grid((-20.0, -20.0, -40.0), 0.5, (80, 80, 80))
    idx = np.array([[0, 0, 0], [79, 3, 41], [10, 79, 79]])
    np.testing.assert_array_equal(g.index_of(g.centres(idx)), idx)
    np.testing.assert_array_equal(g.unravel(g.ravel(idx)), idx)
    assert g.ravel(np.array([1, 0, 0])) == 80 * 80


def test_from_bounds_covers_the_box() -> None:
    g = Grid.from_bounds([0, 0, 0], [40, 40, 10.1], 1.0)
    assert g.shape == (40, 40, 11)


@pytest.mark.parametrize(
    ("origin", "voxel", "shape"),
    [
        ((0, 0, 0), 0.0, (1, 1, 1)),
        ((0, 0, 0), -1.0, (1, 1, 1)),
        ((0, 0, 0), 1.0, (0, 2, 2)),
        ((0, 0, np.nan), 1.0, (2, 2, 2)),
        ((0, 0, 0), float("inf"), (2, 2, 2)),
    ],
)
def test_grid_refuses_impossible_geometry(origin, voxel, shape) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GridError):
        Grid(origin, voxel, shape)


def test_default_hierarchy_is_the_papers() -> None:
    t = LabelTable.default()
    assert t.names == ("unknown", "empty", "bone", "dura")
    assert t.dominant([t.code("empty"), t.code("dura"), t.code("bone")]) == t.code("bone")
    assert t.dominant([t.code("empty"), t.code("dura")]) == t.code("dura")
    assert t.dominant([0, 1]) == 1


def test_user_subtypes_and_invalid_tables() -> None:
    t = LabelTable.from_occupied(["nerve", "bone", "dura"])
    assert t.dominant([t.code("bone"), t.code("nerve")]) == t.code("nerve")
    with pytest.raises(LabelError, match="ranks"):
        LabelTable(("unknown", "empty", "bone"), (0, 5, 3))
    with pytest.raises(LabelError, match="not in the table"):
        t.code("air")
    with pytest.raises(LabelError, match="not in the label table"):
        t.check_codes([1, 9])
