"""The reading-vote projection on a row of voxels worked out by hand, and chunking."""

from __future__ import annotations

import numpy as np

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable
from lmaps.mapping.shapes import ShapeSpec, StencilCache
from lmaps.mapping.votes import count_votes, vote_labels

BONE = 2
ROW = Grid((0.0, 0.0, 0.0), 1.0, (10, 1, 1))
SHAPES = ShapeSpec(2.2, 4.2, 2)  # as tests/mapping/test_opt3.py: the tool covers a voxel each side


def test_votes_on_a_row_worked_out_by_hand() -> None:
    # the tool at x = 3.5, 4.5, 5.5 mm moving +x, reading empty, bone, bone. Entry i's active
    # shape: the voxel under the tool and two ahead; its passive shape (the cut): the one behind.
    #   voxel 2: cut at entry 0 (empty), no reading before: empty
    #   voxel 3: read empty at 0, cut at 1 (bone): 1 empty against the cut's half vote: empty
    #   voxel 4: read empty at 0 and bone at 1, cut at 2 (bone): the tie goes to the cut: bone
    #            (Opt 1+2's PTM: empty, the bone after an empty entry dropped)
    #   voxel 5: empty at 0, bone at 1 and 2, never cut: bone; voxels 6, 7: bone; the rest unknown
    stencils = StencilCache(ROW, SHAPES)
    p = np.array([[3.5, 0.5, 0.5], [4.5, 0.5, 0.5], [5.5, 0.5, 0.5]])
    d = np.tile([1.0, 0.0, 0.0], (3, 1))
    votes = count_votes(stencils, 4, np.array([EMPTY, BONE, BONE]), p, d)
    assert votes.counts[4].tolist() == [0, 1, 1, 0] and votes.cut_reading[4] == BONE
    assert votes.counts[2].tolist() == [0, 0, 0, 0] and votes.cut_reading[2] == EMPTY
    got = vote_labels(votes, LabelTable.default())
    u, e, b = UNKNOWN, EMPTY, BONE
    assert got.tolist() == [u, u, e, e, b, b, b, b, u, u]


def test_votes_do_not_depend_on_the_chunks() -> None:
    rng = np.random.default_rng(5)
    grid = Grid((0.0, 0.0, 0.0), 0.5, (12, 10, 8))
    stencils = StencilCache(grid, ShapeSpec(1.5, 2.5, 4))
    n = 60
    p = rng.uniform(0, 5, (n, 3))
    d = rng.normal(size=(n, 3))
    d[::7] = 0.0  # no motion: the naive shape, no cut
    lab = rng.integers(0, 4, n)
    ref = count_votes(stencils, 4, lab, p, d, chunk=n)
    for chunk in (1, 7):
        v = count_votes(stencils, 4, lab, p, d, chunk=chunk)
        np.testing.assert_array_equal(v.counts, ref.counts)
        np.testing.assert_array_equal(v.cut_reading, ref.cut_reading)
        np.testing.assert_array_equal(v.seen, ref.seen)
