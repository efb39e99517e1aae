"""Closed-loop tool power control in the paper's simulator (issue 15, ``lmaps experiment navigation``).

The setup (:class:`NavigationSetup`, every choice a field):

- **Block**: the layered block of the paper (``layered_block``: air over 6 mm of bone over
  dura), here 30 x 30 x 22 mm at 0.5 mm voxels (air 8 mm, bone 6 mm, dura 8 mm), so that
  registration errors of 1 and 2 mm are several voxels.
- **Plan** (Navigated Control, planned on "preoperative images" = the truth): the working
  volume is the column over a 20 x 20 mm window (x, y in [5, 25] mm) above the dura: the bone
  to remove and the air the tool comes through. Its label volume is the true segmentation.
  Both are moved by the registration error ``s``: the plan's voxel at centre c holds the truth
  at ``c - s`` (the voxel containing that point; the grid's edge voxels beyond). ``s`` has
  the length ``registration_mm`` and a direction drawn uniformly on the sphere per seed
  (``default_rng(seed)``; the same direction for every length, latency and controller).
- **Path** (the surgeon's motion, in true coordinates: the registration error is the plan's,
  not the hand's): a raster over the window (lines along x, 75 % of the tool radius apart,
  back and forth), in layers 1 mm apart by the depth of the tool sphere's bottom below the bone
  top, from 1 mm down to ``overshoot_mm`` = 2 mm below the dura top; resampled to constant
  speed ``feed_mm_s`` = 10 mm/s with a pose (and a sensor reading) every 10 ms (100 Hz).
- **Tool**: a 4.5 mm sphere (the paper's); a voxel is removed at step i when its centre lies
  within the tool radius of the tip P_i and the decision at step i is not OFF. REDUCED removes
  as FULL (the simulator knows no cutting rate). When OFF, the tool removes nothing and moves
  on along the path.
- **Sensor** (as ``miller.py``): the dominant label (hierarchy) of the voxels the tool sphere
  covers at step i, before that step's removal; optionally misreported through a confusion
  matrix (P(reported | true), seeded by ``(seed, 1)``). It reads only while the tool cuts (not
  OFF): it classifies the milling. Readings enter an online map (Opt 1+2, the paper's tool and
  active shapes) entry by entry, seen through the PTM.
- **Latency**: a reading of step j is visible to the decision of step i when
  ``t_j <= t_i - latency`` and j < i (a reading describes the cut of its own step and cannot
  stop it); the decision is for the sweep P_i -> P_i + v_i * latency, v_i the backward
  difference (what a tracker measures).
- **Controllers**: ``none`` mills the whole path; ``plan`` (Navigated Control) decides from the
  shifted plan only (map all unknown; the plan's label volume is known everywhere, so the
  unknown rule never fires); ``map`` decides from the plan and the online map
  (:class:`~lmaps.navigation.online.OnlineControl`: the map's dura is a risk as the plan's is).
  All use the hysteresis (:func:`~lmaps.navigation.hold`, 0.1 s dwell) and the margins of
  :class:`~lmaps.navigation.ControlSettings` (safety 2 mm, warning 3 mm by default).

Metrics of one run (:class:`RunMetrics`): ``dura_removed`` true dura voxels removed;
``bone_planned`` true bone voxels in the unshifted working volume; ``bone_removed`` of those,
removed; ``bone_in_plan`` of those, the ones inside the shifted plan's working volume and outside
its risk labels (what a controller that keeps to the plan as given can remove at most);
``time_off_s`` steps held OFF times the step time; ``false_cutoffs``: cut-offs (a step held
OFF after a step not held OFF, or the first step when OFF) whose raw reason is ``RISK``
while the *true* risk clearance exceeds the safety margin; the true clearance is the distance
from the step's swept segment to the nearest centre of a voxel that is dura in the true
(initial) environment, minus the tool radius, computed as ``ControlField`` computes clearances.
Cut-offs at the working volume's boundary (``OUTSIDE``) are the plan at work and not counted.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN
from lmaps.mapping.online import Changes, OnlineMap
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.voxel_map import MapSettings
from lmaps.navigation import ControlField, ControlSettings, Decisions, HoldState, Plan, PowerState, Reason, Tool, hold
from lmaps.navigation.online import OnlineControl
from lmaps.simulation.environment import Environment, layered_block
from lmaps.simulation.experiment import Check
from lmaps.simulation.paths import raster_path

CONTROLLERS = ("none", "plan", "map", "registered")
ROW_KEYS = (
    "controller",
    "registration_mm",
    "seed",
    "latency_ms",
    "dura_removed",
    "bone_planned",
    "bone_removed",
    "bone_in_plan",
    "time_off_s",
    "false_cutoffs",
)
#: steps decided and simulated at a time (a block is cut short where the map's risk changes)
BLOCK_STEPS = 256


@dataclass(frozen=True)
class NavigationSetup:
    """The closed loop's parameters (see the module notes); lengths in mm, times in s."""

    block_mm: tuple[float, float, float] = (30.0, 30.0, 22.0)
    voxel_mm: float = 0.5
    air_mm: float = 8.0
    bone_mm: float = 6.0
    window_mm: tuple[float, float, float, float] = (5.0, 5.0, 25.0, 25.0)  # x0, y0, x1, y1
    tool_diameter_mm: float = 4.5
    active_diameter_mm: float = 5.5
    subvoxel: int = 4
    feed_mm_s: float = 10.0
    rate_hz: float = 100.0
    layer_step_mm: float = 1.0
    line_offset_frac: float = 0.75
    overshoot_mm: float = 2.0
    safety_mm: float = 2.0
    warning_mm: float = 3.0
    dwell_s: float = 0.1
    max_correction_mm: float = 3.0

    def __post_init__(self) -> None:
        for name in ("voxel_mm", "feed_mm_s", "rate_hz", "layer_step_mm", "line_offset_frac", "bone_mm"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number, got {v}")
        if self.air_mm < self.tool_diameter_mm / 2 + 1:
            raise InputError(f"air_mm ({self.air_mm}) must leave room for the tool above the bone")
        if self.air_mm + self.bone_mm + self.overshoot_mm >= self.block_mm[2]:
            raise InputError("the block is too low for air, bone and the overshoot into the dura")
        x0, y0, x1, y1 = self.window_mm
        if not (0 < x0 < x1 < self.block_mm[0] and 0 < y0 < y1 < self.block_mm[1]):
            raise InputError(f"the window {self.window_mm} must lie inside the block {self.block_mm[:2]}")
        if min(x1 - x0, y1 - y0) <= self.tool_diameter_mm:
            raise InputError(f"the window {self.window_mm} must be wider than the tool ({self.tool_diameter_mm} mm)")
        self.settings(0.0)  # validates the margins

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def step_mm(self) -> float:
        return self.feed_mm_s / self.rate_hz

    @property
    def dura_top_mm(self) -> float:
        return self.block_mm[2] - self.air_mm - self.bone_mm

    @property
    def tool(self) -> Tool:
        return Tool(self.tool_diameter_mm)

    @property
    def shapes(self) -> ShapeSpec:
        return ShapeSpec(self.tool_diameter_mm, self.active_diameter_mm, self.subvoxel)

    def settings(self, latency_s: float) -> ControlSettings:
        return ControlSettings(self.safety_mm, self.warning_mm, latency_s, self.dwell_s)

    def environment(self) -> Environment:
        dura = self.block_mm[2] - self.air_mm - self.bone_mm
        return layered_block(
            self.block_mm, self.voxel_mm, (("empty", self.air_mm), ("bone", self.bone_mm), ("dura", dura))
        )

    def path(self) -> NDArray[np.float64]:
        """(N, 3) tool centres at constant speed, a pose per ``dt_s``: a pocket path, the
        centres a tool radius inside the window's walls (as CAM offsets a pocket), so that the
        tool can reach every planned voxel; only its depth overshoots, into the dura."""
        r = self.tool_diameter_mm / 2
        bone_top = self.block_mm[2] - self.air_mm
        z_high = bone_top - self.layer_step_mm + r
        z_low = self.dura_top_mm - self.overshoot_mm + r
        x0, y0, x1, y1 = np.asarray(self.window_mm, dtype=np.float64) + np.array([r, r, -r, -r])
        corners = raster_path(
            (x0, y0, z_low),
            (x1, y1, z_high),
            line_offset_mm=self.line_offset_frac * r,
            step_mm=x1 - x0,
            layer_step_mm=self.layer_step_mm,
            z_top_mm=z_high,
        )
        return resample(corners, self.step_mm)

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def resample(polyline: NDArray[np.float64], step_mm: float) -> NDArray[np.float64]:
    """Points every ``step_mm`` along a polyline (N, 3), its first and last point included."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 0])
    s, pts = s[keep], polyline[keep]
    n = max(1, int(np.ceil(s[-1] / step_mm - 1e-9)))
    at = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(at, s, pts[:, k]) for k in range(3)])


def registration_shift(seed: int, magnitude_mm: float) -> NDArray[np.float64]:
    """(3,) the plan's registration error: ``magnitude_mm`` long, direction uniform on the
    sphere from ``default_rng(seed)`` (the same direction for every magnitude)."""
    d = np.random.default_rng(seed).normal(size=3)
    out: NDArray[np.float64] = float(magnitude_mm) * d / np.linalg.norm(d)
    return out


def _working(setup: NavigationSetup, centres: NDArray[np.float64]) -> NDArray[np.bool_]:
    x0, y0, x1, y1 = setup.window_mm
    c = centres
    inside: NDArray[np.bool_] = (
        (c[:, 0] >= x0) & (c[:, 0] <= x1) & (c[:, 1] >= y0) & (c[:, 1] <= y1) & (c[:, 2] > setup.dura_top_mm)
    )
    return inside


def shifted_plan(setup: NavigationSetup, env: Environment, shift_mm: NDArray[np.float64]) -> Plan:
    """The plan moved by ``shift_mm``: working volume and label volume at ``c - shift``."""
    g = env.grid
    src = g.all_centres() - np.asarray(shift_mm, dtype=np.float64)
    idx = np.clip(g.index_of(src), 0, np.asarray(g.shape) - 1)
    labels = env.volume[idx[:, 0], idx[:, 1], idx[:, 2]].reshape(g.shape)
    working = _working(setup, src).reshape(g.shape)
    return Plan(g, working, labels, env.labels, ("dura",))


def planned_bone(setup: NavigationSetup, env: Environment) -> NDArray[np.bool_]:
    """(nx, ny, nz) the true bone voxels of the unshifted working volume."""
    w = _working(setup, env.grid.all_centres()).reshape(env.grid.shape)
    out: NDArray[np.bool_] = w & (env.volume == env.labels.code("bone"))
    return out


@dataclass(frozen=True)
class RunMetrics:
    """One closed-loop run (see the module notes): voxel counts and seconds, and what the loop
    did: steps, cut-offs (all reasons), readings entered into the map, risk-field rebuilds."""

    dura_removed: int
    bone_planned: int
    bone_removed: int
    bone_in_plan: int
    time_off_s: float
    false_cutoffs: int
    steps: int
    cutoffs: int
    readings: int
    rebuilds: int


@dataclass(frozen=True)
class RunTrace:
    """The per-step record of a run: held state, reason (N,) uint8, and the final environment."""

    state: NDArray[np.uint8]
    reason: NDArray[np.uint8]
    final: NDArray[np.uint8]


class _Sphere:
    """Voxels whose centres lie within ``radius`` of points (exact, the control rule's convention)."""

    def __init__(self, grid: Grid, radius: float) -> None:
        self.grid = grid
        self.radius = radius
        k = int(np.ceil(radius / grid.voxel_mm)) + 1
        r = np.arange(-k, k + 1)
        off = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        keep = np.linalg.norm(off, axis=1) <= radius / grid.voxel_mm + np.sqrt(3) / 2 + 1e-9
        self.offsets = off[keep]

    def cover(self, points: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(entry, flat voxel) pairs, entry indexing ``points`` (B, 3)."""
        g = self.grid
        u = g.to_voxel_coords(points)
        base = np.floor(u).astype(np.int64)
        shape = np.asarray(g.shape)
        # squared distances in voxel units, one axis at a time: (base + off + 0.5 - u)
        rel = base - u + 0.5
        d2 = np.zeros((points.shape[0], self.offsets.shape[0]))
        for k in range(3):
            d2 += (rel[:, k, None] + self.offsets[None, :, k]) ** 2
        ok = d2 <= (self.radius / g.voxel_mm) ** 2
        reach = int(np.abs(self.offsets).max())
        if np.any(base - reach < 0) or np.any(base + reach >= shape):
            idx_all = base[:, None, :] + self.offsets[None, :, :]
            ok &= np.all((idx_all >= 0) & (idx_all < shape), axis=-1)
        entry, which = np.nonzero(ok)
        i = base[entry] + self.offsets[which]
        flat = (i[:, 0] * g.shape[1] + i[:, 1]) * g.shape[2] + i[:, 2]
        return entry.astype(np.int64), flat.astype(np.int64)


def _velocities(path: NDArray[np.float64], dt: float) -> NDArray[np.float64]:
    v = np.zeros_like(path)
    v[1:] = np.diff(path, axis=0) / dt
    return v


def _lag_steps(latency_s: float, dt: float) -> int:
    """Steps from a reading to the first decision that sees it (at least one)."""
    return max(1, int(np.ceil(latency_s / dt - 1e-9)))


def run_loop(
    setup: NavigationSetup,
    env: Environment,
    path: NDArray[np.float64],
    controller: str,
    plan: Plan,
    latency_s: float,
    *,
    confusion: NDArray[np.float64] | None = None,
    seed: int = 0,
    true_field: ControlField | None = None,
) -> tuple[RunMetrics, RunTrace]:
    """Mill ``path`` under ``controller`` (none, plan, map) with ``plan`` (shifted) and return
    the metrics and the per-step trace. ``true_field``: the unshifted plan's field for the true
    clearances (built here when not given)."""
    if controller not in CONTROLLERS:
        raise InputError(f"unknown controller {controller!r}; use one of {', '.join(CONTROLLERS)}")
    if not (np.isfinite(latency_s) and latency_s >= 0):
        raise InputError(f"the latency must be a finite number >= 0 s, got {latency_s}")
    g, table = env.grid, env.labels
    dt = setup.dt_s
    n = path.shape[0]
    t: NDArray[np.float64] = np.arange(n, dtype=np.float64) * dt
    vel = _velocities(path, dt)
    settings = setup.settings(latency_s)
    tool = setup.tool
    sphere = _Sphere(g, tool.radius_mm)
    ranks = table.rank_array()
    by_rank = np.zeros(int(ranks.max()) + 1, dtype=np.uint8)
    by_rank[ranks] = np.arange(ranks.size, dtype=np.uint8)
    cur = env.volume.ravel().copy()
    state = np.full(n, int(PowerState.FULL), dtype=np.uint8)
    reason = np.full(n, int(Reason.CLEAR), dtype=np.uint8)
    lag = _lag_steps(latency_s, dt)
    u: NDArray[np.float64] | None = None
    if confusion is not None:
        u = np.asarray(np.random.default_rng([seed, 1]).random(n), dtype=np.float64)
    cum = np.cumsum(np.asarray(confusion, dtype=float), axis=1) if confusion is not None else None

    nothing = np.full(g.n_voxels, UNKNOWN, np.uint8)
    online: OnlineMap | None = None
    control: OnlineControl | None = None
    static: ControlField | None = None
    if controller == "plan":
        static = ControlField.build(plan, g, nothing, table, tool, settings)
    elif controller in ("map", "registered"):
        online = OnlineMap(g, table, MapSettings.from_level("opt1+2", setup.shapes))
        control = OnlineControl(plan, g, table, tool, settings)
    aligner = ContactRegistration(plan, tool.radius_mm, setup.max_correction_mm) if controller == "registered" else None
    contacts: list[int] = []  # risk readings entered since the last correction
    risk_codes = np.array([table.code(x) for x in plan.risk], dtype=np.uint8)
    map_risk = np.zeros(g.n_voxels, dtype=bool)  # the map's own risk voxels (PTM)
    reach = online.map.stencils.reach + 1 if online is not None else 0
    pending: list[int] = []  # steps whose readings are not yet in the map
    readings = np.zeros(n, dtype=np.uint8)
    n_readings = 0
    memory: HoldState | None = None

    i = 0
    while i < n:
        if aligner is not None and online is not None and contacts:
            moved = aligner.update(path[contacts])
            contacts = []
            if moved is not None:  # the corrected plan's control, with the map as it stands
                control = OnlineControl(moved, g, table, tool, settings)
                ptm = online.ptm()
                known = np.flatnonzero(ptm != UNKNOWN)
                control.update(Changes(known, np.full(known.size, UNKNOWN, np.uint8), ptm[known]))
        hi = min(n, i + BLOCK_STEPS)
        p, v = path[i:hi], vel[i:hi]
        raw: Decisions | None = None
        if static is not None:
            raw = static.decide(p, v)
        elif control is not None:
            raw = control.decide(p, v)
        if raw is None:
            held_state = np.full(hi - i, int(PowerState.FULL), np.uint8)
            held_reason = np.full(hi - i, int(Reason.CLEAR), np.uint8)
        else:
            held, _ = hold(t[i:hi], raw, settings.dwell_s, memory)
            held_state, held_reason = held.state, held.reason
        # removal and readings of the block, given its decisions
        entry, vox = sphere.cover(p)
        on = held_state[entry] != int(PowerState.OFF)
        removal = np.full(g.n_voxels, hi - i, dtype=np.int64)
        np.minimum.at(removal, vox[on], entry[on])
        present = removal[vox] >= entry
        rank = np.where(present, ranks[cur[vox]], ranks[EMPTY])
        best = np.full(hi - i, ranks[EMPTY], dtype=np.int64)
        np.maximum.at(best, entry, rank)
        true_read = by_rank[best]
        end = hi
        if online is not None and control is not None:
            cut_steps = [i + k for k in np.flatnonzero(held_state != int(PowerState.OFF)).tolist()]
            readings[i:hi] = true_read
            if u is not None and cum is not None:
                rep = (u[i:hi, None] > cum[true_read]).sum(axis=1)
                readings[i:hi] = np.minimum(rep, len(table) - 1).astype(np.uint8)
            queue = pending + cut_steps
            end, entered = _enter(online, control, queue, readings, t, path, vel, risk_codes, map_risk, reach, lag, hi)
            n_readings += entered
            if aligner is not None:
                contacts += [j for j in queue[:entered] if readings[j] in risk_codes]
            pending = [j for j in queue[entered:] if j < end]
        k_end = end - i
        gone = vox[removal[vox] < k_end]
        cur[gone] = EMPTY
        state[i:end] = held_state[:k_end]
        reason[i:end] = held_reason[:k_end]
        if raw is not None:
            part = Decisions(
                raw.state[:k_end], raw.reason[:k_end], raw.risk_clearance_mm[:k_end], raw.boundary_clearance_mm[:k_end]
            )
            _, memory = hold(t[i:end], part, settings.dwell_s, memory)
        i = end

    metrics = _metrics(setup, env, plan, path, vel, latency_s, state, reason, cur, true_field)
    rebuilds = control.rebuilds if control is not None else 0
    metrics = RunMetrics(**{**asdict(metrics), "readings": n_readings, "rebuilds": rebuilds})
    return metrics, RunTrace(state, reason, cur.reshape(g.shape))


class ContactRegistration:
    """The ``registered`` controller's plan correction from the sensor's risk contacts.

    A reading of a risk label with the tool at P says that a risk voxel's centre lies within
    the tool radius r of P (the sensor reads the voxels the tool sphere covers). Where the
    plan's nearest risk voxel centre q lies farther (d = |q - P| > r), the plan is off by at
    least d - r along q - P: it is moved by that much toward P (the smallest translation that
    makes the contact possible), contact after contact, the translations added up and held
    within ``max_mm`` (a registration error beyond it is not believed). What a contact cannot
    tell, it leaves alone: a plan whose risk is nearer than the contact needs no correction,
    and sliding along a surface is never seen. ``shift_mm`` is the plan's translation so far.
    """

    def __init__(self, plan: Plan, radius_mm: float, max_mm: float) -> None:
        self.base, self.plan, self.radius, self.max = plan, plan, float(radius_mm), float(max_mm)
        self.shift_mm = np.zeros(3)
        self.corrections = 0
        self._index()

    def _index(self) -> None:
        from scipy.spatial import cKDTree

        g = self.plan.grid
        self.centres = g.centres(np.argwhere(self.plan.risk_mask()))
        self.tree = cKDTree(self.centres) if self.centres.size else None

    def update(self, points: NDArray[np.float64]) -> Plan | None:
        """The plan corrected by these contacts (tool centres, (K, 3)), or None if none needs it."""
        changed = False
        for _ in range(8):  # each correction moves the plan toward the farthest contact
            if self.tree is None:
                break
            d, k = self.tree.query(points)
            need = d - self.radius
            i = int(np.argmax(need))
            if need[i] <= 1e-6:
                break
            step = need[i] * (self.centres[k[i]] - points[i]) / d[i]
            shift = self.shift_mm + step
            length = float(np.linalg.norm(shift))
            if length > self.max:
                shift *= self.max / length
            if np.allclose(shift, self.shift_mm):
                break
            self.shift_mm = shift
            T = np.eye(4)
            T[:3, 3] = shift  # the corrected plan's voxel at c holds the plan's at c + shift
            self.plan = self.base.moved(T, self.base.grid)
            self.corrections += 1
            changed = True
            self._index()
        return self.plan if changed else None


def _enter(
    online: OnlineMap,
    control: OnlineControl,
    queue: list[int],
    readings: NDArray[np.uint8],
    t: NDArray[np.float64],
    path: NDArray[np.float64],
    vel: NDArray[np.float64],
    risk_codes: NDArray[np.uint8],
    map_risk: NDArray[np.bool_],
    reach: int,
    lag: int,
    hi: int,
) -> tuple[int, int]:
    """Enter the queued readings (step indices, in order) into the map: runs of readings that
    cannot change the map's risk voxels in one batch, the others one at a time. Stops after the
    first reading that changes them: its step plus ``lag`` is where the block must end. Returns
    (the block's end, readings entered)."""
    grid = online.grid
    k = 0
    shape = np.asarray(grid.shape)
    while k < len(queue):
        # the next reading that may change the risk voxels: a risk label, or an occupied label
        # near a voxel the map holds as a risk (it may overwrite that voxel's PTM)
        m = k
        while m < len(queue):
            j = queue[m]
            lab = readings[j]
            if lab in risk_codes:
                break
            if lab != EMPTY and lab != UNKNOWN and map_risk.any():
                c = np.floor(grid.to_voxel_coords(path[j : j + 1])[0]).astype(np.int64)
                lo, up = np.clip(c - reach, 0, shape), np.clip(c + reach + 1, 0, shape)
                box = map_risk.reshape(grid.shape)[lo[0] : up[0], lo[1] : up[1], lo[2] : up[2]]
                if box.any():
                    break
            m += 1
        last = min(m + 1, len(queue))
        steps = np.asarray(queue[k:last], dtype=np.int64)
        _, changes = online.insert_batch(readings[steps], t[steps], path[steps], vel[steps])
        control.update(changes)
        k = last
        if len(changes):
            was = np.isin(changes.before, risk_codes)
            now = np.isin(changes.after, risk_codes)
            if np.any(was != now):
                map_risk[changes.voxel] = now
                return min(hi, int(steps[-1]) + lag), k
    return hi, k


def _metrics(
    setup: NavigationSetup,
    env: Environment,
    plan: Plan,
    path: NDArray[np.float64],
    vel: NDArray[np.float64],
    latency_s: float,
    state: NDArray[np.uint8],
    reason: NDArray[np.uint8],
    final: NDArray[np.uint8],
    true_field: ControlField | None,
) -> RunMetrics:
    table = env.labels
    initial = env.volume.ravel()
    removed = (final == EMPTY) & (initial != EMPTY)
    dura = initial == table.code("dura")
    bone = planned_bone(setup, env).ravel()
    allowed = plan.working.ravel()
    if plan.labels is not None:
        allowed = allowed & ~np.isin(plan.labels.ravel(), [plan.table.code(n) for n in plan.risk])
    off = state == int(PowerState.OFF)
    start = off & np.concatenate([[True], ~off[:-1]])
    cut = np.flatnonzero(start)
    risky = cut[reason[cut] == int(Reason.RISK)]
    false = 0
    if risky.size:
        field = true_field or truth_field(setup, env, latency_s)
        clearance = field.decide(path[risky], vel[risky]).risk_clearance_mm
        false = int(np.count_nonzero(clearance > setup.safety_mm))
    return RunMetrics(
        dura_removed=int(np.count_nonzero(removed & dura)),
        bone_planned=int(np.count_nonzero(bone)),
        bone_removed=int(np.count_nonzero(removed & bone)),
        bone_in_plan=int(np.count_nonzero(allowed & bone)),
        time_off_s=float(np.count_nonzero(off) * setup.dt_s),
        false_cutoffs=false,
        steps=int(state.size),
        cutoffs=int(cut.size),
        readings=0,
        rebuilds=0,
    )


def truth_field(setup: NavigationSetup, env: Environment, latency_s: float) -> ControlField:
    """The unshifted plan's field: true clearances to the true dura."""
    g = env.grid
    plan = shifted_plan(setup, env, np.zeros(3))
    return ControlField.build(
        plan, g, np.full(g.n_voxels, UNKNOWN, np.uint8), env.labels, setup.tool, setup.settings(latency_s)
    )


def run_experiment(
    setup: NavigationSetup,
    seeds: int,
    registrations_mm: Sequence[float],
    latencies_ms: Sequence[float],
    *,
    confusion: NDArray[np.float64] | None = None,
    on_run: Callable[[dict[str, object]], None] | None = None,
) -> list[dict[str, object]]:
    """Rows of results.json (``ROW_KEYS``) for every controller, registration error, seed and
    latency. ``none`` ignores plan and latency: it is run once and its row repeated."""
    env = setup.environment()
    path = setup.path()
    rows: list[dict[str, object]] = []
    zero = shifted_plan(setup, env, np.zeros(3))
    base, _ = run_loop(setup, env, path, "none", zero, 0.0)
    truths = {lat: truth_field(setup, env, lat / 1000) for lat in latencies_ms}
    for reg in registrations_mm:
        for seed in range(seeds):
            plan = shifted_plan(setup, env, registration_shift(seed, reg))
            for lat in latencies_ms:
                for controller in CONTROLLERS:
                    if controller == "none":
                        m = base
                    else:
                        m, _ = run_loop(
                            setup,
                            env,
                            path,
                            controller,
                            plan,
                            lat / 1000,
                            confusion=confusion,
                            seed=seed,
                            true_field=truths[lat],
                        )
                    row: dict[str, object] = {
                        "controller": controller,
                        "registration_mm": float(reg),
                        "seed": seed,
                        "latency_ms": float(lat),
                        "dura_removed": m.dura_removed,
                        "bone_planned": m.bone_planned,
                        "bone_removed": m.bone_removed,
                        "bone_in_plan": m.bone_in_plan,
                        "time_off_s": round(m.time_off_s, 6),
                        "false_cutoffs": m.false_cutoffs,
                    }
                    rows.append(row)
                    if on_run is not None:
                        on_run(row)
    return rows


def summarise(rows: Sequence[dict[str, object]]) -> list[dict[str, object]]:
    """Per controller x registration x latency: mean and sd (over seeds, ddof 1) of each metric,
    the share of the planned bone removed (%), and the number of seeds."""
    keys = sorted(
        {(str(r["controller"]), float(str(r["registration_mm"])), float(str(r["latency_ms"]))) for r in rows},
        key=lambda k: (float(k[1]), float(k[2]), CONTROLLERS.index(k[0])),
    )
    out: list[dict[str, object]] = []
    for c, reg, lat in keys:
        group = [r for r in rows if (r["controller"], r["registration_mm"], r["latency_ms"]) == (c, reg, lat)]
        row: dict[str, object] = {"controller": c, "registration_mm": reg, "latency_ms": lat, "seeds": len(group)}
        for name in ("dura_removed", "bone_removed", "bone_planned", "bone_in_plan", "time_off_s", "false_cutoffs"):
            x = np.array([float(str(r[name])) for r in group])
            row[name] = float(x.mean())
            row[f"{name}_sd"] = float(x.std(ddof=1)) if x.size > 1 else 0.0
        for name in ("bone_removed", "bone_in_plan"):
            share = np.array([float(str(r[name])) / float(str(r["bone_planned"])) for r in group]) * 100
            row[f"{name}_pct"] = float(share.mean())
            row[f"{name}_pct_sd"] = float(share.std(ddof=1)) if share.size > 1 else 0.0
        out.append(row)
    return out


def check_targets(summary: Sequence[dict[str, object]]) -> list[Check]:
    """Issue 15's targets per latency, for the map controller and the registered one: at 2 mm
    it removes <= 5 % of the dura that plan-only removes and >= 95 % of the planned bone; at
    0 mm it removes >= 98 % of plan-only's bone."""

    def get(c: str, reg: float, lat: float) -> dict[str, object] | None:
        return next(
            (r for r in summary if (r["controller"], r["registration_mm"], r["latency_ms"]) == (c, reg, lat)), None
        )

    def num(r: dict[str, object], k: str) -> float:
        return float(str(r[k]))

    out: list[Check] = []
    for lat in sorted({float(str(r["latency_ms"])) for r in summary}):
        for c in ("map", "registered"):
            m2, p2 = get(c, 2.0, lat), get("plan", 2.0, lat)
            if m2 is not None and p2 is not None:
                md, pd = num(m2, "dura_removed"), num(p2, "dura_removed")
                detail = f"{c} {md:.1f}, plan {pd:.1f} voxels"
                nothing = " (plan-only removes no dura: nothing to compare, not met)"
                detail += f" ({100 * md / pd:.1f} %)" if pd > 0 else nothing
                out.append(
                    Check(
                        f"2 mm, {lat:g} ms: {c} removes <= 5 % of the dura plan-only removes",
                        pd > 0 and md <= 0.05 * pd,
                        detail,
                    )
                )
                share = num(m2, "bone_removed_pct")
                within = num(m2, "bone_in_plan_pct")
                out.append(
                    Check(
                        f"2 mm, {lat:g} ms: {c} removes >= 95 % of the planned bone",
                        share >= 95.0,
                        f"{share:.1f} % of {num(m2, 'bone_planned'):.0f} voxels"
                        f" ({within:.1f} % lie inside the shifted plan's working volume, outside its risk)",
                    )
                )
            m0, p0 = get(c, 0.0, lat), get("plan", 0.0, lat)
            if m0 is not None and p0 is not None:
                mb, pb = num(m0, "bone_removed"), num(p0, "bone_removed")
                out.append(
                    Check(
                        f"0 mm, {lat:g} ms: {c} costs <= 2 % of the bone plan-only removes",
                        mb >= 0.98 * pb,
                        f"{c} {mb:.1f}, plan {pb:.1f} voxels"
                        + (f" ({100 * (1 - mb / pb):.2f} % less)" if pb > 0 else ""),
                    )
                )
    return out
