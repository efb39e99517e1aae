"""The reading-vote projection on a row of voxels worked out by hand, and chunking."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable
from lmaps.mapping.shapes import ShapeSpec, StencilCache
from lmaps.mapping.votes import ReadingVotes, VoteCounter, count_votes, vote_labels

pytestmark = pytest.mark.slow  # the compiled counter's first call compiles it (seconds in a fresh clone)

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
    counter = VoteCounter(stencils, 4)
    counter.add(np.array([EMPTY, BONE, BONE]), p, d)
    assert counter.cut_entries().tolist() == [-1, -1, 0, 1, 2, -1, -1, -1, -1, -1]  # the cuts above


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


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 80), chunk=st.integers(1, 40), naive=st.booleans())
def test_the_compiled_counter_counts_as_the_numpy_one(seed: int, n: int, chunk: int, naive: bool) -> None:
    # tool centres inside, at the border of and outside the grid; unknown readings; entries
    # without motion (the naive shape, no cut) and, with ``naive``, no directions at all
    rng = np.random.default_rng(seed)
    grid = Grid((0.0, 0.0, 0.0), 0.5, (12, 10, 8))
    stencils = StencilCache(grid, ShapeSpec(1.5, 2.5, 4))
    p = rng.uniform(-1.5, 7.0, (n, 3))
    d = None if naive else np.where(rng.random((n, 1)) < 0.15, 0.0, rng.normal(size=(n, 3)))
    lab = rng.integers(0, 4, n)
    got, cuts = {}, {}
    for method in ("numpy", "compiled"):
        counter = VoteCounter(stencils, 4)
        for lo in range(0, n, chunk):
            counter.add(lab[lo : lo + chunk], p[lo : lo + chunk], None if d is None else d[lo : lo + chunk],
                        method=method)
        got[method], cuts[method] = counter.result(), counter.cut_entries()
    np.testing.assert_array_equal(cuts["numpy"], cuts["compiled"])
    a, b = got["numpy"], got["compiled"]
    np.testing.assert_array_equal(a.counts, b.counts)
    np.testing.assert_array_equal(a.cut_reading, b.cut_reading)
    np.testing.assert_array_equal(a.seen, b.seen)
    assert a.entries == b.entries == n
    for votes in (a, b):
        np.testing.assert_array_equal(vote_labels(votes, LabelTable.default(), method="compiled"),
                                      vote_labels(votes, LabelTable.default(), method="numpy"))


def test_the_compiled_projection_breaks_ties_as_the_numpy_one() -> None:
    # small counts: ties between labels, with and without the cut's reading among them
    rng = np.random.default_rng(3)
    n = 5000
    votes = ReadingVotes(rng.integers(0, 3, (n, 4)).astype(np.uint32), rng.integers(0, 4, n).astype(np.uint8),
                         rng.random(n) < 0.9, n)
    votes.counts[rng.random(n) < 0.2] = 0  # nothing read before the cut: empty unless the cut read more
    got = vote_labels(votes, LabelTable.default(), method="compiled")
    np.testing.assert_array_equal(got, vote_labels(votes, LabelTable.default(), method="numpy"))
    assert set(np.unique(got).tolist()) == {UNKNOWN, EMPTY, BONE, 3}
