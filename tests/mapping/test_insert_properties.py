"""The vectorised insertion equals the slow reference, for every optimisation level."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import LEVELS, NEW_LEVELS, MapSettings, VoxelMap
from tests.reference_map import ReferenceMap

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

LEVEL_NAMES = [*LEVELS, *NEW_LEVELS]  # the paper's four and Optimization 3


@st.composite
def scenarios(draw):  # type: ignore[no-untyped-def]
    voxel = draw(st.sampled_from([0.5, 0.75, 1.0]))
    shape = tuple(draw(st.integers(3, 7)) for _ in range(3))
    tool_d = draw(st.floats(0.8, 3.0))
    active_d = tool_d + draw(st.floats(0.0, 1.5))
    n = draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    ext = np.asarray(shape) * voxel
    labels = rng.integers(0, 4, n)
    times = np.cumsum(rng.uniform(0.01, 1.0, n))
    positions = rng.uniform(-0.5, 1.5, (n, 3)) * ext * 0.8 + ext * 0.1
    directions = rng.normal(size=(n, 3))
    directions[rng.random(n) < 0.2] = 0.0  # no motion: naive fallback
    # Runs of repeated labels and revisits make histories interesting.
    if n > 3 and draw(st.booleans()):
        positions[n // 2 :] = positions[: n - n // 2]
    return voxel, shape, ShapeSpec(tool_d, active_d, 4), labels, times, positions, directions


def _reference(voxel, shape, spec, level, labels, times, positions, directions):  # type: ignore[no-untyped-def]
    s = MapSettings.from_level(level)
    ref = ReferenceMap(
        (0.0, 0.0, 0.0), voxel, shape, spec.tool_diameter_mm, spec.active_diameter_mm, spec.subvoxel,
        s.directional, s.no_refill, s.cut_reading,
    )
    for i in range(labels.size):
        ref.insert(int(labels[i]), float(times[i]), tuple(positions[i]), tuple(directions[i]))
    return ref


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios(), st.sampled_from(LEVEL_NAMES), st.sampled_from(["sorted", "dense", "compiled"]))
def test_batch_insert_equals_reference(scenario, level, method) -> None:  # type: ignore[no-untyped-def]
    voxel, shape, spec, labels, times, positions, directions = scenario
    grid = Grid((0.0, 0.0, 0.0), voxel, shape)
    m = VoxelMap(grid, settings=MapSettings.from_level(level, spec))
    m.insert_batch(labels, times, positions, directions, method=method)
    ref = _reference(voxel, shape, spec, level, labels, times, positions, directions)
    h = m.histories()
    for f in range(grid.n_voxels):
        assert h.of_voxel(f) == ref.runs(f), f"voxel {f}"
    # Run-length storage answers every projection as the full list does.
    for mode in ("first", "last", "last_occupied"):
        np.testing.assert_array_equal(project(h, mode), [ref.project(f, mode) for f in range(grid.n_voxels)])
    for t in (times[0] - 1.0, float(np.median(times)), times[-1] + 1.0, float(times[0] + 0.37)):
        np.testing.assert_array_equal(
            project(h, "at", t), [ref.project(f, "at", t) for f in range(grid.n_voxels)]
        )


@settings(max_examples=40, deadline=None)
@given(scenarios(), st.sampled_from(LEVEL_NAMES), st.data())
def test_batch_equals_one_by_one_and_any_split(scenario, level, data) -> None:  # type: ignore[no-untyped-def]
    voxel, shape, spec, labels, times, positions, directions = scenario
    grid = Grid((0.0, 0.0, 0.0), voxel, shape)
    s = MapSettings.from_level(level, spec)
    whole = VoxelMap(grid, settings=s)
    whole.insert_batch(labels, times, positions, directions)
    single = VoxelMap(grid, settings=s)
    for i in range(labels.size):
        single.insert(int(labels[i]), float(times[i]), positions[i], directions[i])
    split = VoxelMap(grid, settings=s)
    k = data.draw(st.integers(0, labels.size))
    split.insert_batch(labels[:k], times[:k], positions[:k], directions[:k], method="sorted")
    split.insert_batch(labels[k:], times[k:], positions[k:], directions[k:], method="dense")
    assert whole.histories().equals(single.histories())
    assert whole.histories().equals(split.histories())


@settings(max_examples=40, deadline=None)
@given(scenarios(), st.sampled_from(["opt2", "opt1+2", "opt1+2+3"]))
def test_insert_never_refills_after_empty(scenario, level) -> None:  # type: ignore[no-untyped-def]
    voxel, shape, spec, labels, times, positions, directions = scenario
    m = VoxelMap(Grid((0.0, 0.0, 0.0), voxel, shape), settings=MapSettings.from_level(level, spec))
    m.insert_batch(labels, times, positions, directions)
    h = m.histories()
    was_empty = (h.label == EMPTY) & ~h.last_of_voxel()
    # After an empty run, the next run of the same voxel can only be... nothing: runs are
    # changes, so an empty run followed by any run is a refill.
    assert not np.any(was_empty)


def test_unknown_reading_enters_only_the_passive_shape() -> None:
    grid = Grid((0.0, 0.0, 0.0), 1.0, (9, 9, 9))
    m = VoxelMap(grid, settings=MapSettings.from_level("opt1+2"))
    m.insert(0, 0.0, (4.5, 4.5, 4.5), (1.0, 0.0, 0.0))
    h = m.histories()
    assert h.n_runs == 18  # the passive half of the 4.5 mm sphere, all empty
    assert set(h.label.tolist()) == {EMPTY}


@pytest.mark.parametrize("level", LEVEL_NAMES)
def test_growing_log_keeps_histories_exact(level: str) -> None:
    """Many entries (beyond the log's first capacity and one sort chunk) against the reference."""
    rng = np.random.default_rng(7)
    grid = Grid((0.0, 0.0, 0.0), 1.0, (10, 10, 10))
    n = 300
    p = np.clip(5 + np.cumsum(rng.normal(0, 0.8, (n, 3)), axis=0), -1, 11)
    labels = rng.choice([1, 2, 3], n, p=[0.5, 0.3, 0.2])
    t = np.arange(n, dtype=float)
    d = np.gradient(p, axis=0)
    m = VoxelMap(grid, settings=MapSettings.from_level(level))
    m.insert_batch(labels, t, p, d)
    ref = _reference(1.0, (10, 10, 10), ShapeSpec(), level, labels, t, p, d)
    h = m.histories()
    assert all(h.of_voxel(f) == ref.runs(f) for f in range(grid.n_voxels))


@given(scenarios(), st.sampled_from(LEVEL_NAMES), st.lists(st.floats(-1.0, 14.0), min_size=1, max_size=6))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_as_of_frames_are_the_map_built_from_the_entries_up_to_t(scenario, level, frame_times) -> None:  # type: ignore[no-untyped-def]
    from lmaps.mapping.views import frames_as_of

    voxel, shape, shapes, labels, times, positions, directions = scenario
    grid = Grid((0.0, 0.0, 0.0), voxel, shape)
    full = VoxelMap(grid, settings=MapSettings.from_level(level, shapes))
    full.insert_batch(labels, times, positions, directions)
    ts = np.sort(np.asarray(frame_times))
    for t, frame in frames_as_of(full.histories(), ts):
        upto = times <= t
        part = VoxelMap(grid, settings=MapSettings.from_level(level, shapes))
        if upto.any():
            part.insert_batch(labels[upto], times[upto], positions[upto], directions[upto])
        assert np.array_equal(frame, project(part.histories(), "last")), t
        assert np.array_equal(frame, project(full.histories(), "as_of", t))
