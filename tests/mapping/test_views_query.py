"""Projections and queries on hand-made histories."""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN
from lmaps.mapping.query import query, query_many
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import MapSettings, VoxelMap

BONE, DURA = 2, 3
CENTRE = (10.5, 10.5, 10.5)


def one_spot_map(level: str = "none") -> VoxelMap:
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (21, 21, 21)), settings=MapSettings.from_level(level))
    for t, lab in ((0.0, BONE), (1.0, BONE), (2.0, DURA), (5.0, EMPTY)):
        m.insert(lab, t, CENTRE)
    return m


def test_history_of_a_voxel_is_its_label_changes() -> None:
    m = one_spot_map()
    centre = int(m.grid.ravel(m.grid.index_of(CENTRE)))
    assert m.histories().of_voxel(centre) == [(BONE, 0.0, 1.0, 2), (DURA, 2.0, 2.0, 1), (EMPTY, 5.0, 5.0, 1)]


@pytest.mark.parametrize(
    ("mode", "t", "expected"),
    [
        ("first", None, BONE),
        ("last", None, EMPTY),
        ("tfm", None, EMPTY),
        ("ptm", None, DURA),
        ("at", 0.5, BONE),
        ("at", 1.4, BONE),
        ("at", 1.5, BONE),
        ("at", 1.6, DURA),
        ("at", 3.6, EMPTY),
        ("at", 3.5, DURA),
        ("at", -9.0, UNKNOWN),  # before the map's first entry nothing was known
        ("at", -0.001, UNKNOWN),
        ("at", 0.0, BONE),
        ("at", 99.0, EMPTY),
    ],
)
def test_projections(mode: str, t: float | None, expected: int) -> None:
    m = one_spot_map()
    centre = int(m.grid.ravel(m.grid.index_of(CENTRE)))
    v = project(m.histories(), mode, t)
    assert v[centre] == expected
    assert v[0] == UNKNOWN


def test_ptm_of_an_only_empty_voxel_is_empty() -> None:
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (9, 9, 9)))
    m.insert(EMPTY, 0.0, (4.5, 4.5, 4.5))
    v = project(m.histories(), "ptm")
    assert set(v.tolist()) == {UNKNOWN, EMPTY}


def test_query_fuses_by_hierarchy_or_majority() -> None:
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (21, 21, 21)), settings=MapSettings.from_level("none"))
    m.insert(DURA, 0.0, (10.5, 10.5, 10.5))  # 57 dura voxels
    m.insert(BONE, 1.0, (13.5, 10.5, 10.5))  # overlapping bone stamp 3 mm away
    p = (11.0, 10.5, 10.5)
    assert query(m, 1.0, p, mode="last") == BONE
    # Majority, counted independently from the dense view and the voxel centres.
    last = project(m.histories(), "last")
    centres = m.grid.all_centres()
    inside = np.linalg.norm(centres - np.array(p), axis=1) <= 2.25
    n_bone = int(np.sum(last[inside] == BONE))
    n_dura = int(np.sum(last[inside] == DURA))
    assert n_bone != n_dura
    expected = BONE if n_bone > n_dura else DURA
    assert query(m, 1.0, p, mode="last", fusion="majority") == expected
    far = (1.5, 1.5, 1.5)
    assert query(m, 1.0, far) == UNKNOWN


def test_relative_query_sees_only_the_front() -> None:
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (21, 21, 21)), settings=MapSettings.from_level("none"))
    m.insert(DURA, 0.0, (7.5, 10.5, 10.5))  # dura behind (x < 10)
    m.insert(BONE, 1.0, (14.5, 10.5, 10.5))  # bone ahead
    here = (10.5, 10.5, 10.5)
    assert query(m, 1.0, here, (1.0, 0.0, 0.0), mode="last") == BONE
    assert query(m, 1.0, here, (-1.0, 0.0, 0.0), mode="last") == DURA


def test_batched_queries_equal_single_queries() -> None:
    rng = np.random.default_rng(5)
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (16, 16, 16)))
    n = 60
    p = rng.uniform(0, 16, (n, 3))
    m.insert_batch(rng.integers(1, 4, n), np.arange(n, dtype=float), p, rng.normal(size=(n, 3)))
    qp = rng.uniform(0, 16, (25, 3))
    qt = rng.uniform(0, n, 25)
    qd = rng.normal(size=(25, 3))
    for mode in ("at", "first", "ptm"):
        batch = query_many(m, qt, qp, qd, mode=mode)
        single = [query(m, float(qt[i]), qp[i], qd[i], mode=mode) for i in range(25)]
        assert batch.tolist() == single


def test_query_refuses_nan_and_at_without_time() -> None:
    m = one_spot_map()
    with pytest.raises(InputError):
        query(m, 0.0, (np.nan, 0.0, 0.0))
    with pytest.raises(InputError, match="finite time"):
        project(m.histories(), "at", None)


def test_compiled_and_numpy_at_queries_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    import lmaps.mapping.query as q

    rng = np.random.default_rng(9)
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (16, 16, 16)), settings=MapSettings.from_level("none"))
    n = 80
    m.insert_batch(rng.integers(1, 4, n), np.arange(n, dtype=float), rng.uniform(0, 16, (n, 3)))
    qp, qt = rng.uniform(0, 16, (40, 3)), rng.uniform(-5, n + 5, 40)
    fast = query_many(m, qt, qp, mode="at")
    monkeypatch.setattr(q, "compiled_available", lambda: False)
    assert query_many(m, qt, qp, mode="at").tolist() == fast.tolist()


@pytest.mark.parametrize("fusion", ["hierarchy", "majority"])
@pytest.mark.parametrize("mode", ["at", "first", "last", "last_occupied"])
def test_compiled_and_numpy_queries_agree(monkeypatch: pytest.MonkeyPatch, mode: str, fusion: str) -> None:
    import lmaps.mapping.query as q

    rng = np.random.default_rng(11)
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 0.5, (24, 24, 24)), settings=MapSettings.from_level("opt1"))
    n = 120
    m.insert_batch(
        rng.integers(0, 4, n), np.arange(n, dtype=float), rng.uniform(0, 12, (n, 3)), rng.normal(size=(n, 3))
    )
    qp, qt = rng.uniform(-2, 14, (60, 3)), rng.uniform(-5, n + 5, 60)
    qd = rng.normal(size=(60, 3))
    qd[::7] = 0.0  # no direction: the whole tool shape
    for d in (None, qd):
        fast = query_many(m, qt, qp, d, mode=mode, fusion=fusion)
        with monkeypatch.context() as mp:
            mp.setattr(q, "compiled_available", lambda: False)
            slow = query_many(m, qt, qp, d, mode=mode, fusion=fusion)
        assert fast.tolist() == slow.tolist()


@pytest.mark.parametrize("level", ["none", "1+2"])
def test_query_before_the_first_entry_is_unknown_after_the_last_the_last_state(level: str) -> None:
    m = one_spot_map(level)
    assert query(m, -1000.0, CENTRE) == UNKNOWN
    assert query(m, -1e-3, CENTRE) == UNKNOWN
    assert query(m, 0.0, CENTRE) == BONE
    assert query(m, 1000.0, CENTRE) == EMPTY
    got = query_many(m, [-5.0, 0.5, 99.0], [CENTRE] * 3)
    assert got.tolist() == [UNKNOWN, BONE, EMPTY]
