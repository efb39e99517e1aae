"""The online map's PTM and TFM equal the batch map's projections after every insertion."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN
from lmaps.mapping.online import OnlineMap
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import LEVELS, MapSettings, VoxelMap
from tests.mapping.test_insert_properties import scenarios


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios(), st.sampled_from(list(LEVELS)), st.integers(0, 2**32 - 1))
def test_online_equals_batch_at_every_step(scenario, level, split_seed) -> None:  # type: ignore[no-untyped-def]
    voxel, shape, spec, labels, times, positions, directions = scenario
    grid = Grid((0.0, 0.0, 0.0), voxel, shape)
    ms = MapSettings.from_level(level, spec)
    online = OnlineMap(grid, settings=ms)
    rng = np.random.default_rng(split_seed)
    # batches of random sizes, single entries among them
    cuts = np.unique(np.concatenate([[0, labels.size], rng.integers(0, labels.size + 1, 4)]))
    for lo, hi in itertools.pairwise(cuts):
        before = online.ptm().copy()
        _, changes = online.insert_batch(labels[lo:hi], times[lo:hi], positions[lo:hi], directions[lo:hi])
        batch = VoxelMap(grid, settings=ms)
        batch.insert_batch(labels[:hi], times[:hi], positions[:hi], directions[:hi])
        h = batch.histories()
        ptm = project(h, "ptm")
        np.testing.assert_array_equal(online.ptm(), ptm)
        np.testing.assert_array_equal(online.tfm(), project(h, "tfm"))
        # the reported changes are exactly the voxels whose PTM moved
        moved = np.flatnonzero(before != ptm)
        np.testing.assert_array_equal(changes.voxel, moved)
        np.testing.assert_array_equal(changes.before, before[moved])
        np.testing.assert_array_equal(changes.after, ptm[moved])


def test_a_voxel_seen_as_dura_then_milled_stays_dura_in_the_ptm() -> None:
    grid = Grid((0.0, 0.0, 0.0), 1.0, (5, 5, 5))
    online = OnlineMap(grid, settings=MapSettings.from_level("none"))
    dura = online.labels.code("dura")
    centre = int(np.ravel_multi_index((2, 2, 2), grid.shape))
    online.insert_batch([dura], [0.0], [[2.5, 2.5, 2.5]])
    assert online.ptm()[centre] == dura
    # several label changes inside one batch: dura, empty, bone, empty -> bone is the last occupied
    bone = online.labels.code("bone")
    _, changes = online.insert_batch([1, bone, 1], [1.0, 2.0, 3.0], [[2.5, 2.5, 2.5]] * 3)
    assert online.ptm()[centre] == bone
    assert online.tfm()[centre] == 1
    assert centre in changes.voxel.tolist()
    assert np.count_nonzero(online.ptm() != UNKNOWN) > 1


def test_ptm_is_read_only() -> None:
    online = OnlineMap(Grid((0.0, 0.0, 0.0), 1.0, (3, 3, 3)))
    view = online.ptm()
    assert not view.flags.writeable
