"""Optimization 3 (the cut's reading) on a row of voxels worked out by hand."""

from __future__ import annotations

import pytest

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import MapSettings, VoxelMap

BONE = 2
# a row of ten 1 mm voxels; the tool a 2.2 mm sphere (its centre voxel and one each side), the
# active shape 4.2 mm (two voxels ahead), sampled at voxel centres
ROW = Grid((0.0, 0.0, 0.0), 1.0, (10, 1, 1))
SHAPES = ShapeSpec(2.2, 4.2, 2)  # tool centres on a 0.5 mm lattice: 5.5 mm stays 5.5


@pytest.mark.parametrize("method", ["compiled", "sorted", "dense"])
def test_a_voxel_the_tool_cuts_before_anything_was_entered_takes_the_reading(method: str) -> None:
    # two readings of bone, the tool at x = 5.5 then 6.5 mm moving +x. Entry 0: voxels 5, 6, 7
    # are in front (active, bone); voxel 4 is behind, inside the tool (passive): Opt 1+2 enters
    # it empty, though the sensor felt bone inside the tool and voxel 4 is part of what it cut.
    # Entry 1: voxel 5 is now behind (passive) but has a history already: only empty follows.
    maps = {}
    for level in ("opt1+2", "opt1+2+3"):
        m = VoxelMap(ROW, settings=MapSettings.from_level(level, SHAPES))
        m.insert_batch([BONE, BONE], [0.0, 1.0], [[5.5, 0.5, 0.5], [6.5, 0.5, 0.5]], [[1, 0, 0], [1, 0, 0]],
                       method=method)
        maps[level] = m.histories()
    plain, cut = maps["opt1+2"], maps["opt1+2+3"]
    assert plain.of_voxel(4) == [(EMPTY, 0.0, 0.0, 1)]
    assert cut.of_voxel(4) == [(BONE, 0.0, 0.0, 1), (EMPTY, 0.0, 0.0, 1)]
    for h in (plain, cut):
        assert h.of_voxel(5) == [(BONE, 0.0, 0.0, 1), (EMPTY, 1.0, 1.0, 1)]
        assert h.of_voxel(8) == [(BONE, 1.0, 1.0, 1)]
    assert project(plain, "ptm")[4] == EMPTY and project(cut, "ptm")[4] == BONE
    assert project(plain, "tfm").tolist() == project(cut, "tfm").tolist()  # what the tool left: the same


def test_an_empty_reading_cuts_nothing_and_opt3_needs_opt1_and_2() -> None:
    m = VoxelMap(ROW, settings=MapSettings.from_level("opt1+2+3", SHAPES))
    m.insert(EMPTY, 0.0, [5.5, 0.5, 0.5], [1, 0, 0])
    assert m.histories().of_voxel(4) == [(EMPTY, 0.0, 0.0, 1)]
    for directional, no_refill in ((False, True), (True, False)):
        with pytest.raises(InputError, match="Optimizations 1 and 2"):
            MapSettings(directional=directional, no_refill=no_refill, cut_reading=True)
    assert MapSettings.from_level("1+2+3").level == "opt1+2+3"
