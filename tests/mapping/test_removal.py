"""The removal projection (lmaps.mapping.removal): a row worked out by hand, the law's fit on
analytic data, the windows against a loop."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, LabelTable
from lmaps.mapping.removal import (
    MIN_FIT_POINTS,
    RemovalLaw,
    against_force,
    fit_law,
    fit_windows,
    keep_first,
    material_counts,
    material_per_entry,
    removal_projection,
    window_sums,
)

LABELS = LabelTable.default()
BONE, DURA = LABELS.code("bone"), LABELS.code("dura")


def test_a_row_worked_out_by_hand() -> None:
    # seven 1 mm voxels along x (centres 0.5 ... 6.5). Entry 0 at x = 1 cut voxels 0-2, the
    # force on the tool along +x (the material behind it, at lower x); entry 1 at x = 4 cut
    # voxels 3-5, the force along -x (the material at higher x); voxel 6 was never cut.
    grid = Grid((0.0, 0.0, 0.0), 1.0, (7, 1, 1))
    cut_at = np.array([0, 0, 0, 1, 1, 1, -1])
    centres = np.array([[1.0, 0.5, 0.5], [4.0, 0.5, 0.5]])
    force = np.array([[3.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])
    ptm = np.array([BONE, BONE, BONE, BONE, DURA, BONE, BONE], np.uint8)
    # entry 0 keeps 1: voxel 0 (furthest against +x); entry 1 keeps 2: voxels 5 and 4 (dura,
    # counted among the two but never emptied: only bone readings are); voxel 3 is emptied
    out = removal_projection(ptm, grid, cut_at, centres, force, np.array([1, 2]), BONE, EMPTY)
    assert out.tolist() == [BONE, EMPTY, EMPTY, EMPTY, DURA, BONE, BONE]
    assert ptm.tolist() == [BONE, BONE, BONE, BONE, DURA, BONE, BONE]  # the input untouched
    key = against_force(grid, np.arange(6), cut_at[:6], centres, force)
    np.testing.assert_allclose(key, [-0.5, 0.5, 1.5, 0.5, -0.5, -1.5])
    # keeping every cut voxel changes nothing; keeping none empties every cut bone reading
    np.testing.assert_array_equal(removal_projection(ptm, grid, cut_at, centres, force, np.array([3, 3]),
                                                     BONE, EMPTY), ptm)
    none = removal_projection(ptm, grid, cut_at, centres, force, np.array([0, 0]), BONE, EMPTY)
    assert none.tolist() == [EMPTY, EMPTY, EMPTY, EMPTY, DURA, EMPTY, BONE]
    assert material_per_entry(cut_at, ptm == BONE, 2).tolist() == [3.0, 2.0]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_keep_first_against_a_loop_per_cut(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_vox, n_ent = int(rng.integers(1, 40)), int(rng.integers(1, 6))
    cut_at = rng.integers(-1, n_ent, n_vox)
    ptm = rng.choice([EMPTY, BONE, DURA], n_vox).astype(np.uint8)
    key = rng.integers(0, 4, n_vox).astype(float)  # ties on purpose
    keep = rng.integers(0, 5, n_ent)
    cut = np.flatnonzero(cut_at >= 0)
    got = keep_first(ptm, cut, cut_at[cut], key[cut], keep, BONE, EMPTY)
    want = ptm.copy()
    for e in range(n_ent):
        mine = sorted(np.flatnonzero(cut_at == e), key=lambda v: (key[v], v))
        for rank, v in enumerate(mine):
            if rank >= keep[e] and ptm[v] == BONE:
                want[v] = EMPTY
    np.testing.assert_array_equal(got, want)


def test_material_counts_by_hand() -> None:
    # ten entries 10 ms apart under 20 N; |F| = 2 rate^0.5 gives 100 mm^3/s, one 1 mm voxel per
    # entry's 10 ms (the last entry stands for no time): 9 voxels of material over a window
    # holding all ten cuts of 3 voxels each, so 0.3 of each cut, rounded: 1
    law = RemovalLaw(2.0, 0.5, window_s=1.0)
    t = np.arange(10) * 0.01
    np.testing.assert_allclose(law.rate_mm3_s(np.array([20.0, 0.5])), [100.0, 0.0])  # 0.5 N: under the floor
    keep = material_counts(law, t, np.full(10, 20.0), np.full(10, 3), 1.0)
    assert keep.tolist() == [1] * 10
    # a cut never keeps more than it has, whatever the force says
    assert material_counts(law, t, np.full(10, 2000.0), np.full(10, 3), 1.0).tolist() == [3] * 10


def test_fit_windows_by_hand() -> None:
    # 2 voxels of 0.5 mm (0.125 mm^3) cut every 10 ms: 25 mm^3/s in every full window
    t = np.arange(101) * 0.01
    rate, force = fit_windows(t, np.full(101, 5.0), np.full(101, 2.0), 0.125, 0.05, 1.0)
    interior = rate[6:-6]
    np.testing.assert_allclose(interior, 25.0)
    assert force.tolist() == [5.0] * rate.size
    # under the force floor nothing is fitted
    assert fit_windows(t, np.full(101, 0.5), np.full(101, 2.0), 0.125, 0.05, 1.0)[0].size == 0


@settings(max_examples=40, deadline=None)
@given(st.floats(0.3, 30.0), st.floats(0.1, 1.5), st.integers(0, 2**32 - 1))
def test_the_fit_recovers_an_exact_law(c: float, p: float, seed: int) -> None:
    rate = np.exp(np.random.default_rng(seed).uniform(0.0, 6.0, 200))
    fit = fit_law(rate, c * rate**p, 0.1)
    assert fit.law.c_n == pytest.approx(c, rel=1e-8) and fit.law.p == pytest.approx(p, rel=1e-8)
    assert fit.points == 200 and fit.log_rms < 1e-8
    # and the law inverts its own forces
    np.testing.assert_allclose(fit.law.rate_mm3_s(c * rate**p)[c * rate**p > 1.0], rate[c * rate**p > 1.0],
                               rtol=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 4), min_size=0, max_size=30), st.sampled_from([0.0, 0.3, 0.5, 1.3, 4.0]),
       st.integers(0, 2**32 - 1))
def test_window_sums_against_a_loop(steps: list[int], half: float, seed: int) -> None:
    # times on a 0.5 s grid, so a window's edge is exactly on a time or clear of it
    t = np.cumsum(np.asarray(steps, float)) * 0.5
    x = np.random.default_rng(seed).normal(size=t.size)
    want = [x[np.abs(t - ti) <= half].sum() for ti in t]
    np.testing.assert_allclose(window_sums(t, x, half), want, atol=1e-9)


def test_the_fit_and_the_law_refuse_what_they_cannot_use() -> None:
    rate = np.linspace(1.0, 10.0, MIN_FIT_POINTS)
    with pytest.raises(InputError, match="only 19 entries"):
        fit_law(rate[:-1], rate[:-1])
    with pytest.raises(InputError, match="same rate"):
        fit_law(np.full(MIN_FIT_POINTS, 3.0), rate)
    with pytest.raises(InputError, match="does not grow"):
        fit_law(rate, 1.0 / rate)
    for bad in ({"c_n": 0.0}, {"p": float("nan")}, {"window_s": -1.0}, {"floor_n": -1.0}, {"tare_s": float("inf")}):
        with pytest.raises(InputError, match="removal law"):
            RemovalLaw(**{"c_n": 1.0, "p": 0.5, **bad})  # type: ignore[arg-type]
