"""Online control against a ControlField built from scratch for the map after every insertion."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.online import OnlineMap
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.voxel_map import MapSettings
from lmaps.navigation import ControlField, ControlSettings, Plan, Tool
from lmaps.navigation._field import segment_min_distance
from lmaps.navigation.online import OnlineControl

TABLE = LabelTable.default()
GRID = Grid((0.0, 0.0, 0.0), 0.5, (16, 16, 12))  # 8 x 8 x 6 mm


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.booleans(), st.sampled_from([1, 3, 10_000]))
def test_online_control_follows_the_map(seed: int, plan_knows: bool, rebuild_after: int) -> None:
    rng = np.random.default_rng(seed)
    plan_labels = None
    if plan_knows:  # the plan's images: bone in the lower half, dura in a corner
        plan_labels = np.zeros(GRID.shape, np.uint8)
        plan_labels[:, :, :6] = TABLE.code("bone")
        plan_labels[:3, :3, :2] = TABLE.code("dura")
    plan = Plan(GRID, np.ones(GRID.shape, dtype=bool), labels=plan_labels)
    tool = Tool(1.0)
    cs = ControlSettings(safety_mm=0.4, warning_mm=0.8, latency_s=0.05)
    online = OnlineMap(GRID, TABLE, MapSettings.from_level("opt1+2", ShapeSpec(1.0, 1.5)))
    control = OnlineControl(plan, GRID, TABLE, tool, cs, rebuild_after=rebuild_after)
    n = 24
    times = np.cumsum(rng.uniform(0.01, 0.2, n))
    pos = rng.uniform(0.5, 7.5, (n, 3)) * [1, 1, 0.7]
    labels = rng.choice([1, 2, 3], n, p=[0.5, 0.3, 0.2])
    cuts = np.unique(np.concatenate([[0, n], rng.integers(0, n, 5)]))
    tips = rng.uniform(0.6, 5.4, (20, 3))
    vel = rng.normal(0, 10.0, (20, 3))
    ever_risk = np.zeros(GRID.n_voxels, dtype=bool)
    for lo, hi in itertools.pairwise(cuts):
        _, changes = online.insert_batch(labels[lo:hi], times[lo:hi], pos[lo:hi], rng.normal(size=(hi - lo, 3)))
        control.update(changes)
        got = control.decide(tips, vel)
        ref = ControlField.build(plan, GRID, online.ptm(), TABLE, tool, cs).decide(tips, vel)
        np.testing.assert_array_equal(got.boundary_clearance_mm, ref.boundary_clearance_mm)
        # risk: never further than the rebuilt field says, never nearer than the truth
        assert np.all(got.risk_clearance_mm <= ref.risk_clearance_mm + 1e-12)
        ever_risk |= np.isin(online.ptm(), [TABLE.code("dura")]) | plan.risk_mask().ravel()
        risk = ever_risk  # a voxel that stopped being a risk may count until the next rebuild
        if risk.any():
            c = GRID.all_centres()[risk]
            truth = segment_min_distance(tips, tips + vel * cs.latency_s, np.broadcast_to(c, (20, *c.shape)))
            assert np.all(got.risk_clearance_mm >= truth - tool.radius_mm - 1e-9)
        # where the clearances agree, so do the decisions
        same = got.risk_clearance_mm == ref.risk_clearance_mm
        np.testing.assert_array_equal(got.state[same], ref.state[same])
    control.rebuild()
    final = ControlField.build(plan, GRID, online.ptm(), TABLE, tool, cs).decide(tips, vel)
    after = control.decide(tips, vel)
    np.testing.assert_array_equal(after.state, final.state)
    np.testing.assert_array_equal(after.risk_clearance_mm, final.risk_clearance_mm)
