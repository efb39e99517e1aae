"""Invariants of power control and region skipping on random maps (brute force as the oracle)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable
from lmaps.navigation import ControlField, ControlSettings, Plan, PowerState, Tool, skippable_segments
from lmaps.navigation._field import segment_point_distance

TABLE = LabelTable.default()
GRID = Grid((0.0, 0.0, 0.0), 0.5, (14, 14, 14))  # 7 mm cube


@st.composite
def scenes(draw):  # type: ignore[no-untyped-def]
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    p = np.array(draw(st.lists(st.floats(0.05, 0.7), min_size=4, max_size=4)))
    labels = rng.choice(4, size=GRID.shape, p=p / p.sum()).astype(np.uint8)
    plan_labels = None
    if draw(st.booleans()):  # the plan knows a random part (bone), unknown elsewhere
        plan_labels = np.where(rng.random(GRID.shape) < 0.5, TABLE.code("bone"), UNKNOWN).astype(np.uint8)
    n = 30
    tips = rng.uniform(0.3, 6.7, (n, 3))
    vel = rng.normal(0.0, draw(st.sampled_from([0.0, 20.0, 80.0])), (n, 3))
    diameter = draw(st.floats(0.3, 2.0))
    return labels, plan_labels, tips, vel, diameter


def field_for(labels, plan_labels, diameter, safety, warning, latency=0.02):  # type: ignore[no-untyped-def]
    plan = Plan(GRID, np.ones(GRID.shape, dtype=bool), labels=plan_labels)
    s = ControlSettings(safety_mm=safety, warning_mm=warning, latency_s=latency)
    return ControlField.build(plan, GRID, labels, TABLE, Tool(diameter), s)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes(), st.floats(0.0, 1.2), st.floats(0.0, 1.2))
def test_off_is_monotone_in_the_safety_margin(scene, m1, m2) -> None:  # type: ignore[no-untyped-def]
    labels, plan_labels, tips, vel, diameter = scene
    lo, hi = sorted((m1, m2))
    small = field_for(labels, plan_labels, diameter, lo, 1.2).decide(tips, vel)
    large = field_for(labels, plan_labels, diameter, hi, 1.2).decide(tips, vel)
    off_small = small.state == PowerState.OFF
    assert np.all((large.state == PowerState.OFF)[off_small])
    assert np.all(large.state <= small.state)  # a larger margin is never less restrictive


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_never_full_where_a_swept_voxel_is_unknown_to_map_and_plan(scene) -> None:  # type: ignore[no-untyped-def]
    labels, plan_labels, tips, vel, diameter = scene
    field = field_for(labels, plan_labels, diameter, 0.5, 0.8)
    d = field.decide(tips, vel)
    plan_known = np.zeros(GRID.shape, dtype=bool) if plan_labels is None else plan_labels != UNKNOWN
    unknown = (labels == UNKNOWN) & ~plan_known
    centres = GRID.all_centres()[unknown.ravel()]
    if centres.size == 0:
        return
    end = tips + vel * 0.02
    dist = segment_point_distance(tips, end, np.broadcast_to(centres, (tips.shape[0], *centres.shape))).min(axis=1)
    swept_unknown = dist <= diameter / 2
    assert not np.any(d.state[swept_unknown] == PowerState.FULL)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.floats(0.3, 2.5))
def test_a_skipped_segment_never_sweeps_a_voxel_not_known_empty(seed, diameter) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    labels = np.full(GRID.shape, EMPTY, dtype=np.uint8)
    labels[rng.random(GRID.shape) < 0.01] = UNKNOWN
    labels[rng.random(GRID.shape) < 0.01] = TABLE.code("bone")
    path = rng.uniform(1.0, 6.0, (40, 3))
    plan = skippable_segments(GRID, labels, path, diameter, feed_mm_s=1.0, rapid_mm_s=10.0)
    centres = GRID.all_centres()[(labels != EMPTY).ravel()]
    a, b = path[:-1], path[1:]
    dist = segment_point_distance(a, b, np.broadcast_to(centres, (a.shape[0], *centres.shape))).min(axis=1)
    # the swept sphere may touch no cube of a non-empty voxel: centre farther than r + half diagonal
    assert np.all(dist[plan.skippable] > diameter / 2 + GRID.voxel_mm * np.sqrt(3) / 2)
    # and near the grid's faces nothing is skipped either
    lo = np.minimum(a, b).min(axis=1)
    hi = np.maximum(a, b).max(axis=1)
    near_face = (lo < diameter / 2) | (hi > 7.0 - diameter / 2)
    assert not np.any(plan.skippable & near_face)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_a_batch_decides_as_each_pose_alone(scene) -> None:  # type: ignore[no-untyped-def]
    labels, plan_labels, tips, vel, diameter = scene
    vel[::3] *= 10  # mixed speeds: several sampling groups in one batch
    field = field_for(labels, plan_labels, diameter, 0.5, 0.8)
    batch = field.decide(tips, vel)
    for i in range(0, tips.shape[0], 7):
        one = field.decide(tips[i], vel[i])
        assert (one.state[0], one.reason[0]) == (batch.state[i], batch.reason[i])
        assert one.risk_clearance_mm[0] == batch.risk_clearance_mm[i]
