"""The closed loop of `lmaps experiment navigation` on a small block (each test well under 5 s)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.mapping.labels import EMPTY, UNKNOWN
from lmaps.mapping.online import OnlineMap
from lmaps.mapping.voxel_map import MapSettings
from lmaps.navigation import ControlField, HoldState, PowerState, hold
from lmaps.navigation.online import OnlineControl
from lmaps.simulation import navigation_loop as nl
from lmaps.simulation.experiment import misclassification

SMALL = nl.NavigationSetup(
    block_mm=(14.0, 14.0, 16.0),
    voxel_mm=1.0,
    air_mm=5.0,
    bone_mm=4.0,
    window_mm=(3.0, 3.0, 11.0, 11.0),
    feed_mm_s=40.0,
    safety_mm=0.0,
)


@pytest.fixture(scope="module")
def small() -> tuple[nl.NavigationSetup, object, np.ndarray]:
    env = SMALL.environment()
    return SMALL, env, SMALL.path()


def _run(controller: str, reg: float, seed: int = 2, latency: float = 0.02, **kw: object) -> nl.RunMetrics:
    env = SMALL.environment()
    plan = nl.shifted_plan(SMALL, env, nl.registration_shift(seed, reg))
    m, _ = nl.run_loop(SMALL, env, SMALL.path(), controller, plan, latency, seed=seed, **kw)  # type: ignore[arg-type]
    return m


def test_path_reaches_into_the_dura_at_constant_speed(small: tuple[nl.NavigationSetup, object, np.ndarray]) -> None:
    setup, _, path = small
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert np.all(step <= setup.step_mm + 1e-12)  # equal arc lengths; a chord where the path turns
    assert np.median(step) == pytest.approx(setup.step_mm, rel=0.01)
    assert path[:, 2].min() - setup.tool_diameter_mm / 2 == pytest.approx(setup.dura_top_mm - setup.overshoot_mm)


def test_none_removes_dura_and_all_planned_bone_but_the_pockets_corners() -> None:
    """A ball a radius inside the walls reaches every planned voxel but those of the four
    vertical corners (centre 1.75 mm from both walls, sqrt(2) * 1.75 > 2.25 mm from the tool)."""
    env = SMALL.environment()
    m, trace = nl.run_loop(SMALL, env, SMALL.path(), "none", nl.shifted_plan(SMALL, env, np.zeros(3)), 0.0)
    assert m.dura_removed > 0 and m.time_off_s == 0 and m.false_cutoffs == 0
    left = nl.planned_bone(SMALL, env) & (trace.final == env.labels.code("bone"))
    xy = env.grid.all_centres().reshape((*env.grid.shape, 3))[left][:, :2]
    assert {tuple(p) for p in xy.tolist()} == {(3.5, 3.5), (3.5, 10.5), (10.5, 3.5), (10.5, 10.5)}
    assert m.bone_removed == m.bone_planned - 4 * 4  # four voxels deep (the 4 mm bone)


def test_plan_at_zero_registration_removes_no_dura() -> None:
    m = _run("plan", 0.0)
    assert m.dura_removed == 0 and 0 < m.bone_removed <= m.bone_planned


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_a_controller_that_keeps_to_the_plan_removes_no_bone_outside_it(seed: int) -> None:
    """bone_in_plan bounds what plan and map control can remove (a removed voxel's centre lies
    within the tool, and the tool runs only where it keeps clear of the plan's walls and risk)."""
    for controller in ("plan", "map"):
        m = _run(controller, 2.0, seed)
        assert 0 < m.bone_removed <= m.bone_in_plan < m.bone_planned


def test_a_plan_too_deep_lets_the_tool_into_the_dura_and_the_map_removes_less() -> None:
    seed = next(s for s in range(50) if nl.registration_shift(s, 1.0)[2] < -0.8)  # plan 1.6+ mm too deep
    plan = _run("plan", 2.0, seed)
    mapped = _run("map", 2.0, seed)
    assert plan.dura_removed > 0
    assert mapped.dura_removed < plan.dura_removed
    assert mapped.readings > 0


def test_an_off_step_removes_nothing() -> None:
    env = SMALL.environment()
    path = SMALL.path()
    plan = nl.shifted_plan(SMALL, env, np.zeros(3))
    _, trace = nl.run_loop(SMALL, env, path, "plan", plan, 0.0)
    off = trace.state == int(PowerState.OFF)
    assert off.any() and (~off).any()
    sphere = nl._Sphere(env.grid, SMALL.tool_diameter_mm / 2)
    _, on_vox = sphere.cover(path[~off])
    cut_by_on = np.zeros(env.grid.n_voxels, bool)
    cut_by_on[on_vox] = True
    removed = (trace.final.ravel() == EMPTY) & (env.volume.ravel() != EMPTY)
    assert np.array_equal(removed, cut_by_on & (env.volume.ravel() != EMPTY))


def test_the_sphere_covers_exactly_the_centres_within_the_radius() -> None:
    env = SMALL.environment()
    g = env.grid
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 14.0, (40, 3)) * [1, 1, 16 / 14]
    entry, vox = nl._Sphere(g, 2.25).cover(pts)
    c = g.all_centres()
    for k in range(pts.shape[0]):
        want = np.flatnonzero(np.linalg.norm(c - pts[k], axis=1) <= 2.25)
        assert np.array_equal(np.sort(vox[entry == k]), want)


def _reference(
    setup: nl.NavigationSetup,
    env: object,
    path: np.ndarray,
    plan: object,
    latency: float,
    confusion: np.ndarray | None,
    seed: int,
) -> np.ndarray:
    """Step by step: enter the readings the decision may see, decide one pose, hold, cut, read."""
    g, table = env.grid, env.labels  # type: ignore[attr-defined]
    dt = setup.dt_s
    n = path.shape[0]
    t = np.arange(n) * dt
    vel = nl._velocities(path, dt)
    settings = setup.settings(latency)
    online = OnlineMap(g, table, MapSettings.from_level("opt1+2", setup.shapes))
    control = OnlineControl(plan, g, table, setup.tool, settings)  # type: ignore[arg-type]
    lag = nl._lag_steps(latency, dt)
    sphere = nl._Sphere(g, setup.tool_diameter_mm / 2)
    ranks = table.rank_array()
    cur = env.volume.ravel().copy()  # type: ignore[attr-defined]
    u = np.random.default_rng([seed, 1]).random(n)
    readings: list[tuple[int, int]] = []
    entered = 0
    memory: HoldState | None = None
    states = np.zeros(n, np.uint8)
    for i in range(n):
        while entered < len(readings) and readings[entered][0] + lag <= i:
            j, lab = readings[entered]
            _, ch = online.insert_batch([lab], [t[j]], path[j : j + 1], vel[j : j + 1])
            control.update(ch)
            entered += 1
        raw = control.decide(path[i : i + 1], vel[i : i + 1])
        held, memory = hold(t[i : i + 1], raw, settings.dwell_s, memory)
        states[i] = held.state[0]
        if held.state[0] == PowerState.OFF:
            continue
        _, vox = sphere.cover(path[i : i + 1])
        true = int(np.argmax(np.where(np.isin(np.arange(len(table)), cur[vox]), ranks, -1)))
        lab = true
        if confusion is not None:
            lab = min(int((u[i] > np.cumsum(confusion[true])).sum()), len(table) - 1)
        readings.append((i, lab))
        cur[vox] = EMPTY
    return states


@pytest.mark.parametrize(("latency", "p"), [(0.0, 0.0), (0.05, 0.0), (0.02, 0.2)])
def test_blocks_decide_as_the_step_by_step_loop(latency: float, p: float) -> None:
    setup = replace(SMALL, feed_mm_s=80.0)
    env = setup.environment()
    path = setup.path()
    seed = next(s for s in range(50) if nl.registration_shift(s, 1.0)[2] < -0.8)
    plan = nl.shifted_plan(setup, env, nl.registration_shift(seed, 2.0))
    conf = misclassification(len(env.labels), p)
    _, trace = nl.run_loop(setup, env, path, "map", plan, latency, confusion=conf, seed=seed)
    ref = _reference(setup, env, path, plan, latency, conf, seed)
    assert np.array_equal(trace.state, ref)
    _, plan_only = nl.run_loop(setup, env, path, "plan", plan, latency)
    if latency < 0.05:  # (at 50 ms the readings come 4 mm late on this coarse path)
        assert not np.array_equal(trace.state, plan_only.state)  # the map changed decisions


def test_a_false_cutoff_is_a_risk_cutoff_far_from_the_true_dura() -> None:
    # a sensor that reads dura often: the map stops the tool where the dura is far
    m = _run("map", 0.0, confusion=misclassification(4, 0.3))
    assert m.false_cutoffs > 0
    assert _run("plan", 0.0).false_cutoffs == 0


def test_shifted_plan_moves_labels_and_working_volume() -> None:
    env = SMALL.environment()
    plan = nl.shifted_plan(SMALL, env, np.array([0.0, 0.0, -2.0]))
    dura = env.labels.code("dura")
    top_true = np.flatnonzero((env.volume == dura).any(axis=(0, 1))).max()
    top_plan = np.flatnonzero((plan.labels == dura).any(axis=(0, 1))).max()  # type: ignore[union-attr]
    assert top_true - top_plan == 2
    assert plan.known().all() and not (plan.labels == UNKNOWN).any()  # type: ignore[union-attr]
    field = ControlField.build(
        plan, env.grid, np.zeros(env.grid.n_voxels, np.uint8), env.labels, SMALL.tool, SMALL.settings(0.0)
    )
    assert not field.unknown.any()


def test_bad_inputs_are_refused() -> None:
    env = SMALL.environment()
    plan = nl.shifted_plan(SMALL, env, np.zeros(3))
    with pytest.raises(InputError, match="latency"):
        nl.run_loop(SMALL, env, SMALL.path(), "plan", plan, -0.01)
    with pytest.raises(InputError, match="controller"):
        nl.run_loop(SMALL, env, SMALL.path(), "magic", plan, 0.0)
    with pytest.raises(InputError, match="window"):
        replace(SMALL, window_mm=(3.0, 3.0, 20.0, 11.0))


def test_experiment_rows_have_the_interface_keys() -> None:
    setup = replace(SMALL, feed_mm_s=80.0)
    rows = nl.run_experiment(setup, 2, (0.0, 2.0), (0.0, 20.0))
    assert len(rows) == len(nl.CONTROLLERS) * 2 * 2 * 2
    assert set(nl.CONTROLLERS) == {"none", "plan", "map", "registered"}
    assert all(tuple(r) == nl.ROW_KEYS for r in rows)
    none = {r["dura_removed"] for r in rows if r["controller"] == "none"}
    assert len(none) == 1


def test_a_contact_moves_a_plan_too_deep_up_to_the_tool() -> None:
    """Hand case (1 mm voxels): the plan's dura voxel centres reach z = 4.5 mm. A dura reading
    with the tool (radius 2.25 mm) centred at z = 7.5 mm says a dura centre lies within 2.25 mm
    of it; the plan's nearest is 3.0 mm straight below, so the plan moves 0.75 mm up, and the
    same contact again asks nothing more."""
    from lmaps.mapping.grid import Grid
    from lmaps.mapping.labels import LabelTable
    from lmaps.navigation.plan import Plan

    g = Grid((0.0, 0.0, 0.0), 1.0, (9, 9, 12))
    z = g.all_centres()[:, 2].reshape(g.shape)
    table = LabelTable.default()
    labels = np.where(z < 5.0, table.code("dura"), np.where(z < 8.0, table.code("bone"), EMPTY)).astype(np.uint8)
    plan = Plan.from_labels(g, labels, table, working=("bone",))  # dura centres up to z = 4.5
    reg = nl.ContactRegistration(plan, 2.25, max_mm=3.0)
    p = np.array([[4.5, 4.5, 7.5]])  # the nearest plan dura centre: (4.5, 4.5, 4.5), d = 3.0
    moved = reg.update(p)
    assert moved is not None and reg.corrections == 1
    np.testing.assert_allclose(reg.shift_mm, [0.0, 0.0, -(3.0 - 2.25)])  # x_plan = x - 0.75: the dura moves up
    assert moved.labels is not None
    top = z[moved.labels == table.code("dura")].max()
    assert top == pytest.approx(5.5)  # the centre at 5.5 holds the plan's at 4.75 (voxel 4, dura)
    assert reg.update(p) is None  # nothing more to ask: a dura centre within the radius
    far = nl.ContactRegistration(plan, 2.25, max_mm=0.5)
    far.update(p)
    assert np.linalg.norm(far.shift_mm) == pytest.approx(0.5)  # held within max_mm


def test_registering_the_plan_by_its_contacts_removes_less_dura_than_the_map() -> None:
    seed = next(s for s in range(50) if nl.registration_shift(s, 1.0)[2] < -0.8)  # plan 1.6+ mm too deep
    plan = _run("plan", 2.0, seed)
    mapped = _run("map", 2.0, seed)
    registered = _run("registered", 2.0, seed)
    assert plan.dura_removed > mapped.dura_removed > registered.dura_removed
    assert registered.bone_removed > 0.9 * mapped.bone_removed
    at_zero = _run("registered", 0.0, seed)  # a right plan: no contact, nothing moves
    assert at_zero.bone_removed == _run("map", 0.0, seed).bone_removed
