"""Tool power control from the map and the plan: a decision per pose.

Convention (the map's: a voxel is its centre). For a pose with tip (tool centre) P and
velocity v, the tool sphere of radius r sweeps the segment P -> P + v * latency. With d the
distance (mm) from that segment to the nearest centre of a risk voxel (risk labels of the
map's label volume or of the plan), the *risk clearance* is d - r: zero when the swept
sphere reaches a risk voxel's centre. Approaching a risk voxel head-on at speed s, the
clearance is |P - risk| - s * latency - r, so the tool switches OFF exactly when
|P - risk| <= safety + s * latency + r. The *boundary clearance* is the same for the
nearest voxel outside the working volume (beyond the grid counts as outside).

- OFF: risk clearance <= safety (``RISK``), or boundary clearance <= safety (``OUTSIDE``:
  the sweep leaves the working volume shrunk by the margin);
- REDUCED: risk clearance <= warning (``RISK_WARNING``), boundary clearance <= warning
  (``BOUNDARY_WARNING``), or the swept sphere covers the centre of a voxel unknown in the
  map and outside the plan's known part (``UNKNOWN``; an exact check: unknown never gives FULL);
- FULL (``CLEAR``) otherwise.

:func:`hold` adds hysteresis: a state is left for a less restrictive one only after
``dwell_s`` in it (``DWELL`` marks the held decisions); a more restrictive state is taken at once.

Accuracy (``_field``): the risk and boundary distances are exact for a single nearest voxel
and along the grid axes, and otherwise at most a fraction of a voxel too large (rare; the
tests bound it at 0.2 voxel against brute force); the unknown check is exact (``_swept``: the
voxels around the swept sphere, compiled). Cost per pose: O(samples along the swept segment),
samples at most half a voxel apart, and O(voxels in the sphere's box) where the map and the plan
leave voxels unknown. :class:`ControlField` builds its fields for one map; as the map grows,
:class:`lmaps.navigation.online.OnlineControl` keeps them up to date without rebuilding them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN, LabelTable
from lmaps.mapping.views import mode_name, project
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.navigation._field import DistanceField
from lmaps.navigation._swept import sweep_covers
from lmaps.navigation.plan import ControlSettings, Plan, Tool


class PowerState(IntEnum):
    """Ordered by restriction: a lower value is more restrictive."""

    OFF = 0
    REDUCED = 1
    FULL = 2


class Reason(IntEnum):
    """Why: CLEAR (FULL), RISK / OUTSIDE (OFF: safety margin to a risk voxel / the working
    volume's outside), RISK_WARNING / BOUNDARY_WARNING / UNKNOWN (REDUCED), DWELL (held by
    the hysteresis)."""

    CLEAR = 0
    RISK = 1
    OUTSIDE = 2
    RISK_WARNING = 3
    BOUNDARY_WARNING = 4
    UNKNOWN = 5
    DWELL = 6


@dataclass(frozen=True, eq=False)
class Decisions:
    """One decision per pose: state, reason : (N,) uint8 (:class:`PowerState`, :class:`Reason`);
    risk_clearance_mm, boundary_clearance_mm : (N,) float64 (+inf without risk voxels)."""

    state: NDArray[np.uint8]
    reason: NDArray[np.uint8]
    risk_clearance_mm: NDArray[np.float64]
    boundary_clearance_mm: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.state.size)


@dataclass(frozen=True, eq=False)
class ControlField:
    """The distance fields of one map update (build with :meth:`build`); decide with :meth:`decide`."""

    plan: Plan
    tool: Tool
    settings: ControlSettings
    risk: DistanceField
    outside: DistanceField
    unknown: NDArray[np.bool_]

    @classmethod
    def build(
        cls,
        plan: Plan,
        grid: Grid,
        map_labels: ArrayLike,
        map_table: LabelTable,
        tool: Tool,
        settings: ControlSettings | None = None,
    ) -> ControlField:
        """Fields for the map's label volume (a projection, e.g. PTM: ``project(h, "ptm")``),
        (n_voxels,) flat or (nx, ny, nz), codes of ``map_table``, on ``grid``."""
        settings = settings or ControlSettings()
        if plan.grid != grid:
            raise InputError(
                f"the plan is on another grid ({plan.grid}) than the map ({grid}); resample it onto the map's grid"
            )
        lab = np.asarray(map_labels)
        if lab.size != grid.n_voxels:
            raise InputError(
                f"the map's label volume has {lab.size} voxels, its grid {grid.shape} holds {grid.n_voxels}"
            )
        lab = map_table.check_codes(lab.reshape(grid.shape), "the map's labels")
        risk = np.isin(lab, [map_table.code(n) for n in plan.risk]) | plan.risk_mask()
        outside = check_margins(plan, tool, settings)
        unknown = (lab == UNKNOWN) & ~plan.known()
        return cls(plan, tool, settings, DistanceField.of_mask(grid, risk), outside, unknown)

    @classmethod
    def from_map(
        cls,
        plan: Plan,
        voxel_map: VoxelMap,
        tool: Tool,
        settings: ControlSettings | None = None,
        *,
        projection: str = "ptm",
    ) -> ControlField:
        """Fields for a :class:`~lmaps.mapping.voxel_map.VoxelMap` seen through ``projection``
        (``ptm`` by default: a risk voxel stays a risk once seen, even after it reads empty;
        ``tfm``/``last`` reads the open runs without sorting the histories)."""
        if mode_name(projection) in ("at", "as_of"):
            raise InputError(f"projection {projection!r} needs a time; use ptm, tfm, first or last_occupied")
        if mode_name(projection) == "last":
            labels = voxel_map.tail_labels()
        else:
            labels = project(voxel_map.histories(), projection)
        return cls.build(plan, voxel_map.grid, labels, voxel_map.labels, tool, settings)

    def decide(self, tip_mm: ArrayLike, velocity_mm_s: ArrayLike) -> Decisions:
        """Raw decisions (no hysteresis) for (N, 3) tips (mm) and velocities (mm/s)."""
        p, end, risk, bound = self.distances(tip_mm, velocity_mm_s)
        r = self.tool.radius_mm
        unknown = (
            sweep_covers(self.plan.grid, self.unknown, p, end, r) if self.unknown.any() else np.zeros(p.shape[0], bool)
        )
        return classify(risk - r, bound - r, unknown, self.settings)

    def distances(
        self, tip_mm: ArrayLike, velocity_mm_s: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The checked tips, the sweeps' ends (N, 3) and the distances (mm) from each sweep
        to the nearest risk voxel and to the nearest voxel outside the working volume."""
        p = np.asarray(tip_mm, dtype=np.float64)
        v = np.asarray(velocity_mm_s, dtype=np.float64)
        if p.ndim == 1:
            p, v = p[None, :], v.reshape(1, -1)
        if p.ndim != 2 or p.shape[1] != 3 or v.shape != p.shape:
            raise InputError(f"tips and velocities must both be (N, 3), got {p.shape} and {v.shape}")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            raise InputError("tips and velocities must be finite (NaN or inf in a pose)")
        grid = self.plan.grid
        inside = grid.contains(grid.index_of(p))
        if not np.all(inside):
            i = int(np.argmin(inside))
            raise InputError(f"pose {i}: the tip {p[i].tolist()} mm lies outside the plan's grid")
        end = p + v * self.settings.latency_s
        step = grid.voxel_mm / 2
        return p, end, self.risk.upper_segments(p, end, step), self.outside.upper_segments(p, end, step)


def check_margins(plan: Plan, tool: Tool, settings: ControlSettings) -> DistanceField:
    """The distance field to the outside of the plan's working volume, refusing margins that
    leave nothing of it (its deepest voxel within the safety margin plus the tool radius)."""
    outside = DistanceField.of_mask(plan.grid, ~plan.working, pad=1, pad_value=True)
    deepest = outside.deepest()
    if deepest <= settings.safety_mm + tool.radius_mm:
        raise InputError(
            f"the safety margin ({settings.safety_mm} mm) and the tool radius ({tool.radius_mm} mm) leave nothing "
            f"of the working volume (its deepest voxel lies {deepest:.3g} mm from outside); use smaller margins"
        )
    return outside


def classify(
    risk_clearance: NDArray[np.float64],
    boundary_clearance: NDArray[np.float64],
    unknown_ahead: NDArray[np.bool_],
    settings: ControlSettings,
) -> Decisions:
    """The decision rule on clearances (mm) and the unknown flag, (N,) each."""
    s, w = settings.safety_mm, settings.warning_mm
    conditions = [
        risk_clearance <= s,
        boundary_clearance <= s,
        risk_clearance <= w,
        boundary_clearance <= w,
        unknown_ahead,
    ]
    reasons = [Reason.RISK, Reason.OUTSIDE, Reason.RISK_WARNING, Reason.BOUNDARY_WARNING, Reason.UNKNOWN]
    states = [PowerState.OFF, PowerState.OFF, PowerState.REDUCED, PowerState.REDUCED, PowerState.REDUCED]
    reason = np.full(risk_clearance.shape, int(Reason.CLEAR), np.uint8)
    state = np.full(risk_clearance.shape, int(PowerState.FULL), np.uint8)
    for c, x, st in zip(conditions[::-1], reasons[::-1], states[::-1], strict=True):  # the first that holds wins
        reason[c] = int(x)
        state[c] = int(st)
    return Decisions(state, reason, risk_clearance, boundary_clearance)


@dataclass(frozen=True)
class HoldState:
    """The hysteresis' memory between calls: the current state and when it was entered (s)."""

    state: PowerState
    since_s: float


def hold(
    t_s: ArrayLike, decisions: Decisions, dwell_s: float, initial: HoldState | None = None
) -> tuple[Decisions, HoldState]:
    """Hysteresis over raw decisions at increasing times ``t_s`` (N,): a state is relaxed only
    after ``dwell_s`` in it, restricting is immediate. Returns the held decisions (reason
    ``DWELL`` where the raw state was held back) and the memory for the next call."""
    t = np.asarray(t_s, dtype=np.float64)
    if t.shape != decisions.state.shape:
        raise InputError(f"{t.size} times for {len(decisions)} decisions")
    if t.size and (not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0)):
        raise InputError("decision times must be finite and increasing")
    if not (np.isfinite(dwell_s) and dwell_s >= 0):
        raise InputError(f"the dwell time must be a finite number >= 0 s, got {dwell_s}")
    state = decisions.state.copy()
    reason = decisions.reason.copy()
    if t.size == 0:
        return decisions, initial or HoldState(PowerState.OFF, float("-inf"))
    cur, since = (int(initial.state), initial.since_s) if initial else (int(state[0]), float(t[0]))
    raw_states = decisions.state.tolist()
    times = t.tolist()
    dwell = int(Reason.DWELL)
    for i, raw in enumerate(raw_states):
        if raw < cur or (raw > cur and times[i] - since >= dwell_s):
            cur, since = raw, times[i]
        elif raw > cur:
            state[i] = cur
            reason[i] = dwell
    held = Decisions(state, reason, decisions.risk_clearance_mm, decisions.boundary_clearance_mm)
    return held, HoldState(PowerState(cur), since)
