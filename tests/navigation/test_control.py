"""Power control on hand-made cases with exact expectations.

Convention under test (lmaps.navigation.control): a voxel is its centre; the risk clearance
of a pose is the distance from the swept segment P -> P + v * latency to the nearest risk
voxel centre minus the tool radius. Head-on at speed s the tool is OFF exactly from
|P - risk| <= safety + s * latency + radius.
"""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.errors import InputError, LabelError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable
from lmaps.navigation import (
    ControlField,
    ControlSettings,
    Decisions,
    HoldState,
    Plan,
    PowerState,
    Reason,
    Tool,
    hold,
)

TABLE = LabelTable.default()
DURA = TABLE.code("dura")
BONE = TABLE.code("bone")
GRID = Grid((0.0, 0.0, 0.0), 0.5, (60, 24, 24))  # 30 x 12 x 12 mm
RISK_INDEX = (50, 12, 12)
RISK = GRID.centres(np.array([RISK_INDEX]))[0]  # (25.25, 6.25, 6.25)


def empty_map() -> np.ndarray:
    return np.full(GRID.shape, EMPTY, dtype=np.uint8)


def dura_map() -> np.ndarray:
    lab = empty_map()
    lab[RISK_INDEX] = DURA
    return lab


def whole_plan() -> Plan:
    return Plan(GRID, np.ones(GRID.shape, dtype=bool))


def approach(x: np.ndarray, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Tips on the line through the risk voxel's centre along x, moving +x at ``speed``."""
    tips = np.stack([x, np.full_like(x, RISK[1]), np.full_like(x, RISK[2])], axis=1)
    return tips, np.tile([speed, 0.0, 0.0], (x.size, 1))


@pytest.mark.parametrize("speed", [0.0, 20.0, 100.0, 250.0])
@pytest.mark.parametrize(("safety", "latency", "diameter"), [(2.0, 0.020, 2.0), (1.0, 0.050, 1.0), (0.5, 0.0, 3.0)])
def test_off_exactly_at_margin_plus_lookahead_plus_radius(speed, safety, latency, diameter) -> None:  # type: ignore[no-untyped-def]
    settings = ControlSettings(safety_mm=safety, warning_mm=safety, latency_s=latency)
    field = ControlField.build(whole_plan(), GRID, dura_map(), TABLE, Tool(diameter), settings)
    expected = RISK[0] - (safety + speed * latency + diameter / 2)
    x = np.union1d(np.arange(6.0, RISK[0], 0.01), np.arange(expected - 0.02, expected + 0.02, 0.0002))
    tips, vel = approach(x, speed)
    d = field.decide(tips, vel)
    # the clearance is the formula to rounding
    ahead = np.maximum(RISK[0] - x - speed * latency, 0.0)  # the sweep may pass the voxel's centre
    np.testing.assert_allclose(d.risk_clearance_mm, ahead - diameter / 2, atol=1e-9)
    off = d.state == PowerState.OFF
    first = x[np.argmax(off)]
    assert abs(first - expected) < 0.0003  # a fraction of the 0.5 mm voxel (the sampling: 0.2 um)
    assert np.all(off[x >= expected + 1e-9])
    assert not np.any(off[x < expected - 1e-9])
    assert np.all(d.reason[off] == Reason.RISK)


def test_off_exactly_on_a_diagonal_approach() -> None:
    settings = ControlSettings(safety_mm=1.0, warning_mm=1.0, latency_s=0.02)
    field = ControlField.build(whole_plan(), GRID, dura_map(), TABLE, Tool(2.0), settings)
    u = np.array([1.0, 1.0, 0.5]) / 1.5
    dist = np.arange(2.0, 5.0, 0.001)
    tips = RISK - dist[:, None] * u
    d = field.decide(tips, np.tile(80.0 * u, (dist.size, 1)))
    off_from = 1.0 + 80.0 * 0.02 + 1.0
    off = d.state == PowerState.OFF
    assert np.all(off[dist <= off_from - 1e-9])
    assert not np.any(off[dist > off_from + 1e-9])


def test_reduced_in_the_warning_band_full_beyond() -> None:
    settings = ControlSettings(safety_mm=2.0, warning_mm=3.0, latency_s=0.0)
    field = ControlField.build(whole_plan(), GRID, dura_map(), TABLE, Tool(2.0), settings)
    dist = np.array([2.9, 3.0, 3.01, 3.5, 4.0, 4.01, 6.0])
    tips, vel = approach(RISK[0] - dist, 0.0)
    d = field.decide(tips, vel)
    assert d.state.tolist() == [0, 0, 1, 1, 1, 2, 2]
    assert d.reason.tolist() == [Reason.RISK, Reason.RISK] + [Reason.RISK_WARNING] * 3 + [Reason.CLEAR] * 2


def test_plan_risk_voxels_count_like_the_maps() -> None:
    plan_labels = np.full(GRID.shape, UNKNOWN, dtype=np.uint8)
    plan_labels[RISK_INDEX] = DURA
    plan = Plan(GRID, np.ones(GRID.shape, dtype=bool), labels=plan_labels)
    field = ControlField.build(plan, GRID, empty_map(), TABLE, Tool(2.0), ControlSettings(latency_s=0.0))
    tips, vel = approach(RISK[0] - np.array([2.9, 3.5, 4.5]), 0.0)
    assert field.decide(tips, vel).state.tolist() == [0, 1, 2]


def test_unknown_ahead_is_reduced_never_full() -> None:
    lab = empty_map()
    lab[40:, :, :] = UNKNOWN  # centres from x = 20.25 mm
    settings = ControlSettings(latency_s=0.05)
    field = ControlField.build(whole_plan(), GRID, lab, TABLE, Tool(2.0), settings)
    x = np.arange(10.0, 19.5, 0.001)
    tips, vel = approach(x, 40.0)  # lookahead 2 mm
    d = field.decide(tips, vel)
    reduced_from = 20.25 - 2.0 - 1.0
    assert np.all(d.state[x >= reduced_from + 1e-9] == PowerState.REDUCED)
    assert np.all(d.reason[x >= reduced_from + 1e-9] == Reason.UNKNOWN)
    # the lower bound may reduce a little early, never late: FULL well before, never after
    assert np.all(d.state[x < reduced_from - GRID.voxel_mm] == PowerState.FULL)
    # standing still at the same place looks only at the sphere: FULL until it covers unknown
    still = field.decide(tips, np.zeros_like(vel))
    assert np.all(still.state[x >= 20.25 - 1.0 + 1e-9] == PowerState.REDUCED)
    assert np.all(still.state[x < 20.25 - 1.0 - GRID.voxel_mm] == PowerState.FULL)


def test_unknown_in_the_map_but_known_to_the_plan_allows_full() -> None:
    lab = empty_map()
    lab[40:, :, :] = UNKNOWN
    plan_labels = np.full(GRID.shape, BONE, dtype=np.uint8)
    plan = Plan(GRID, np.ones(GRID.shape, dtype=bool), labels=plan_labels)
    field = ControlField.build(plan, GRID, lab, TABLE, Tool(2.0), ControlSettings())
    tips, vel = approach(np.array([19.0, 21.0]), 40.0)
    d = field.decide(tips, vel)
    assert d.state.tolist() == [PowerState.FULL, PowerState.FULL]


def test_leaving_the_working_volume_is_off() -> None:
    plan = Plan.box(GRID, (0.0, 0.0, 0.0), (20.0, 12.0, 12.0))  # centres up to 19.75 mm
    settings = ControlSettings(safety_mm=2.0, warning_mm=3.0, latency_s=0.02)
    field = ControlField.build(plan, GRID, empty_map(), TABLE, Tool(2.0), settings)
    x = np.arange(8.0, 19.0, 0.001)
    tips = np.stack([x, np.full_like(x, 6.25), np.full_like(x, 6.25)], axis=1)
    d = field.decide(tips, np.tile([50.0, 0.0, 0.0], (x.size, 1)))
    outside_centre = 20.25  # the first voxel centre outside the box
    off_from = outside_centre - (2.0 + 50.0 * 0.02 + 1.0)
    reduced_from = outside_centre - (3.0 + 50.0 * 0.02 + 1.0)
    off = d.state == PowerState.OFF
    assert abs(x[np.argmax(off)] - off_from) < 0.0011
    assert np.all(d.reason[off] == Reason.OUTSIDE)
    band = (x > reduced_from + 1e-9) & (x < off_from - 1e-9)
    assert np.all(d.reason[band] == Reason.BOUNDARY_WARNING)
    assert np.all(d.state[x < reduced_from - 1e-9] == PowerState.FULL)


def test_beyond_the_grid_counts_as_outside() -> None:
    field = ControlField.build(whole_plan(), GRID, empty_map(), TABLE, Tool(2.0), ControlSettings(latency_s=0.0))
    tips = np.array([[29.0, 6.0, 6.0], [6.0, 6.0, 6.0]])  # 1 mm from the grid's end, then the middle
    d = field.decide(tips, np.zeros((2, 3)))
    assert d.state.tolist() == [PowerState.OFF, PowerState.FULL]
    assert d.reason.tolist() == [Reason.OUTSIDE, Reason.CLEAR]


def test_no_risk_voxels_gives_infinite_clearance() -> None:
    field = ControlField.build(whole_plan(), GRID, empty_map(), TABLE, Tool(2.0), ControlSettings())
    d = field.decide([6.0, 6.0, 6.0], [1.0, 0.0, 0.0])
    assert np.isinf(d.risk_clearance_mm[0]) and d.state[0] == PowerState.FULL


def raw(states: list[int]) -> Decisions:
    n = len(states)
    s = np.asarray(states, dtype=np.uint8)
    reason = np.where(s == PowerState.FULL, Reason.CLEAR, np.where(s == PowerState.OFF, Reason.RISK, Reason.UNKNOWN))
    return Decisions(s, reason.astype(np.uint8), np.zeros(n), np.zeros(n))


def test_hysteresis_restricts_at_once_and_relaxes_after_the_dwell() -> None:
    t = np.arange(10) * 0.01
    d = raw([2, 0, 2, 2, 2, 2, 1, 2, 2, 2])
    held, memory = hold(t, d, dwell_s=0.03)
    # OFF at 0.01 s is held until 0.04 s; REDUCED at 0.06 s until 0.09 s
    assert held.state.tolist() == [2, 0, 0, 0, 2, 2, 1, 1, 1, 2]
    assert held.reason.tolist() == [0, Reason.RISK, Reason.DWELL, Reason.DWELL, 0, 0, Reason.UNKNOWN] + [
        Reason.DWELL
    ] * 2 + [0]
    assert memory == HoldState(PowerState.FULL, 0.09)
    # zero dwell is no hysteresis
    assert hold(t, d, dwell_s=0.0)[0].state.tolist() == d.state.tolist()


def test_hysteresis_in_chunks_equals_one_call() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.001, 0.02, 500))
    d = raw(rng.integers(0, 3, 500).tolist())
    whole, last = hold(t, d, 0.05)
    first, memory = hold(t[:200], raw(d.state[:200].tolist()), 0.05)
    second, last2 = hold(t[200:], raw(d.state[200:].tolist()), 0.05, memory)
    assert np.concatenate([first.state, second.state]).tolist() == whole.state.tolist()
    assert last == last2
    # never less restrictive than the raw decision
    assert np.all(whole.state <= d.state)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: ControlSettings(safety_mm=-1.0), "safety margin must be a finite number >= 0"),
        (lambda: ControlSettings(warning_mm=-0.5, safety_mm=0.0), "warning margin must be a finite number >= 0"),
        (lambda: ControlSettings(safety_mm=3.0, warning_mm=2.0), "must not be smaller than the safety margin"),
        (lambda: ControlSettings(latency_s=-0.01), "latency must be a finite number >= 0"),
        (lambda: ControlSettings(dwell_s=float("nan")), "dwell time"),
        (lambda: Tool(0.0), "tool diameter must be a positive"),
        (lambda: Plan(GRID, np.zeros(GRID.shape, dtype=bool)), "working volume is empty"),
        (lambda: Plan(GRID, np.ones((2, 2, 2), dtype=bool)), "shape"),
        (lambda: Plan.box(GRID, (5, 5, 5), (1, 1, 1)), "box is empty"),
        (
            lambda: ControlField.build(whole_plan(), Grid((0, 0, 0), 0.25, (60, 24, 24)), empty_map(), TABLE, Tool(2)),
            "another grid",
        ),
        (
            lambda: ControlField.build(whole_plan(), GRID, np.ones(10, np.uint8), TABLE, Tool(2)),
            "label volume has 10 voxels",
        ),
        (
            lambda: ControlField.build(
                Plan.box(GRID, (0, 0, 0), (4, 4, 4)), GRID, empty_map(), TABLE, Tool(1.0), ControlSettings()
            ),
            "leave nothing of the working volume",
        ),
        (
            lambda: ControlField.build(whole_plan(), GRID, empty_map(), TABLE, Tool(2)).decide([40, 1, 1], [0, 0, 0]),
            "outside the plan's grid",
        ),
        (
            lambda: ControlField.build(whole_plan(), GRID, empty_map(), TABLE, Tool(2)).decide([[1, 1, 1]], [0, 0]),
            r"must both be \(N, 3\)",
        ),
        (
            lambda: ControlField.build(whole_plan(), GRID, empty_map(), TABLE, Tool(2)).decide([np.nan, 1, 1], [0] * 3),
            "finite",
        ),
        (lambda: hold([0.0, -1.0], raw([2, 2]), 0.1), "increasing"),
    ],
)
def test_bad_input_is_refused_with_one_line(make, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(InputError, match=match) as err:
        make()
    assert "\n" not in str(err.value)


def test_a_risk_label_missing_from_the_table_is_refused() -> None:
    with pytest.raises(LabelError, match="'vessel' is not in the table"):
        Plan(GRID, np.ones(GRID.shape, dtype=bool), risk=("vessel",))


@pytest.mark.parametrize("projection", ["ptm", "tfm"])
def test_from_a_voxel_map_the_dura_it_met_is_a_risk(projection) -> None:  # type: ignore[no-untyped-def]
    from lmaps.mapping.voxel_map import VoxelMap

    m = VoxelMap(GRID)
    x = np.arange(2.0, 20.0, 0.25)
    m.insert_batch(np.full(x.size, EMPTY), x / 10, np.stack([x, np.full_like(x, 6.0), np.full_like(x, 6.0)], 1))
    m.insert(DURA, 2.1, [24.0, 6.0, 6.0], [1.0, 0.0, 0.0])  # ahead of what the path emptied
    field = ControlField.from_map(whole_plan(), m, Tool(2.0), ControlSettings(latency_s=0.0), projection=projection)
    d = field.decide([[10.0, 6.0, 6.0], [21.5, 6.0, 6.0]], np.zeros((2, 3)))
    assert d.state[1] == PowerState.OFF and d.reason[1] == Reason.RISK
    assert d.state[0] == PowerState.FULL  # milled out, far from the dura
    with pytest.raises(InputError, match="needs a time"):
        ControlField.from_map(whole_plan(), m, Tool(2.0), projection="as_of")
