"""Power control replayed on a recording: the map built as the recording goes, a decision per pose.

Time runs on the recording's clock (seconds from its first pose). The classifier results are
entered into an :class:`~lmaps.mapping.online.OnlineMap` in time order; the decision at pose
time t sees every result at or before t (the map a controller would hold if results arrived
without delay; a classifier's own delay is part of what ``latency`` should cover). Poses are
decided in groups, one group per map update (the classifier rate), each group at once.

Risk entries: the poses at which the recorded tool sphere first covered a risk voxel of the
*final* map (its PTM) or of the plan, after not covering one; an entry is *prevented* when
the (held) decision at the pose before it was OFF: control would have stopped the tool
before it reached the voxel.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.online import OnlineMap
from lmaps.mapping.voxel_map import MapSettings
from lmaps.navigation._swept import sweep_covers
from lmaps.navigation.control import Decisions, HoldState, PowerState, Reason, hold
from lmaps.navigation.online import OnlineControl
from lmaps.navigation.plan import ControlSettings, Plan, Tool


@dataclass(frozen=True, eq=False)
class Track:
    """The recording as replay needs it. Entries (classifier results): t_s (M,), labels (M,)
    codes of the map's table, tips_mm (M, 3), directions (M, 3). Poses: t_s (N,) increasing,
    tips_mm (N, 3), velocity_mm_s (N, 3)."""

    entry_t_s: NDArray[np.float64]
    entry_labels: NDArray[np.int64]
    entry_tips_mm: NDArray[np.float64]
    entry_directions: NDArray[np.float64]
    pose_t_s: NDArray[np.float64]
    pose_tips_mm: NDArray[np.float64]
    pose_velocity_mm_s: NDArray[np.float64]

    def __post_init__(self) -> None:
        n, m = self.pose_t_s.size, self.entry_t_s.size
        if n == 0:
            raise InputError("the recording has no poses to decide for")
        if self.pose_tips_mm.shape != (n, 3) or self.pose_velocity_mm_s.shape != (n, 3):
            raise InputError(
                f"{n} pose times but tips {self.pose_tips_mm.shape}, velocities {self.pose_velocity_mm_s.shape}"
            )
        if (
            self.entry_labels.shape != (m,)
            or self.entry_tips_mm.shape != (m, 3)
            or self.entry_directions.shape != (m, 3)
        ):
            raise InputError(f"{m} entry times but labels, tips or directions of other lengths")
        if np.any(np.diff(self.pose_t_s) < 0) or np.any(np.diff(self.entry_t_s) < 0):
            raise InputError("pose and entry times must be increasing")


@dataclass(frozen=True, eq=False)
class Replay:
    """decisions : held decisions per pose; raw_state : (N,) before the hysteresis;
    decide_ms : (N,) wall time of the decision call per pose of its group (the call's time
    divided by the group's size); update_ms : (G,) wall time of each map update (insertion
    and control update); risk_entry : (K,) pose indices of risk entries; prevented : (K,) bool;
    rebuilds : how often the risk field was rebuilt."""

    decisions: Decisions
    raw_state: NDArray[np.uint8]
    decide_ms: NDArray[np.float64]
    update_ms: NDArray[np.float64]
    risk_entry: NDArray[np.int64]
    prevented: NDArray[np.bool_]
    rebuilds: int
    final: OnlineMap


def replay(
    track: Track,
    plan: Plan,
    tool: Tool,
    settings: ControlSettings,
    map_settings: MapSettings,
    table: LabelTable,
    *,
    progress: Callable[[int], None] | None = None,
    off_grid: NDArray[np.bool_] | None = None,
) -> Replay:
    """Replay ``track`` under power control (see the module notes). ``off_grid`` (N,) marks
    poses beyond the plan's grid: decided OFF (``OUTSIDE``) without a query; otherwise every
    pose must lie in the grid."""
    grid = plan.grid
    online = OnlineMap(grid, table, map_settings)
    control = OnlineControl(plan, grid, table, tool, settings)
    n = track.pose_t_s.size
    state = np.empty(n, np.uint8)
    reason = np.empty(n, np.uint8)
    risk = np.empty(n)
    bound = np.empty(n)
    decide_ms = np.empty(n)
    # poses grouped by how many entries they see: one group per map update
    seen = np.searchsorted(track.entry_t_s, track.pose_t_s, side="right")
    cuts = np.flatnonzero(np.diff(seen)) + 1
    starts = np.concatenate([[0], cuts]).astype(np.int64)
    ends = np.concatenate([cuts, [n]]).astype(np.int64)
    update_ms = np.zeros(starts.size)
    entered = 0
    for g, (lo, hi) in enumerate(zip(starts.tolist(), ends.tolist(), strict=True)):
        upto = int(seen[lo])
        if upto > entered:
            t0 = time.perf_counter()
            sl = slice(entered, upto)
            _, changes = online.insert_batch(
                track.entry_labels[sl], track.entry_t_s[sl], track.entry_tips_mm[sl], track.entry_directions[sl]
            )
            control.update(changes)
            update_ms[g] = (time.perf_counter() - t0) * 1e3
            entered = upto
        t0 = time.perf_counter()
        sel = np.arange(lo, hi) if off_grid is None else lo + np.flatnonzero(~off_grid[lo:hi])
        d = control.decide(track.pose_tips_mm[sel], track.pose_velocity_mm_s[sel])
        decide_ms[lo:hi] = (time.perf_counter() - t0) * 1e3 / (hi - lo)
        if sel.size < hi - lo:  # beyond the grid is outside the working volume
            state[lo:hi], reason[lo:hi] = PowerState.OFF, Reason.OUTSIDE
            risk[lo:hi], bound[lo:hi] = np.inf, -np.inf
        state[sel], reason[sel] = d.state, d.reason
        risk[sel], bound[sel] = d.risk_clearance_mm, d.boundary_clearance_mm
        if progress is not None:
            progress(hi - lo)
    raw = Decisions(state, reason, risk, bound)
    held, _ = hold(track.pose_t_s, raw, settings.dwell_s, HoldState(PowerState.OFF, float("-inf")))
    entry, prevented = risk_entries(track, plan, tool, online, held)
    return Replay(held, state.copy(), decide_ms, update_ms, entry, prevented, control.rebuilds, online)


def risk_entries(
    track: Track, plan: Plan, tool: Tool, final: OnlineMap, held: Decisions
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Pose indices where the tool sphere began to cover a risk voxel of the final map or the
    plan, and whether the decision at the pose before was OFF."""
    codes = [final.labels.code(name) for name in plan.risk]
    mask = (np.isin(final.ptm(), codes) | plan.risk_mask().ravel()).reshape(plan.grid.shape)
    p = track.pose_tips_mm
    inside = sweep_covers(plan.grid, mask, p, p, tool.radius_mm)
    starts = np.flatnonzero(inside & ~np.concatenate([[False], inside[:-1]]))
    before = np.maximum(starts - 1, 0)
    prevented = (held.state[before] == PowerState.OFF) & (starts > 0)
    return starts.astype(np.int64), prevented


@dataclass(frozen=True)
class ReplaySummary:
    """What ``lmaps navigate replay --json`` prints (seconds, mm, ms)."""

    states_s: dict[str, float]
    cutoffs: int
    min_risk_distance_mm: float | None
    risk_entries: int
    risk_entries_prevented: int
    decision_ms: dict[str, float]
    update_ms: dict[str, float]
    poses: int
    updates: int
    rebuilds: int


def summarise(track: Track, r: Replay) -> ReplaySummary:
    """Time per state (each pose holds until the next; the last for the median interval),
    cut-offs (entries into OFF after another state), the smallest risk clearance, entries."""
    t = track.pose_t_s
    dt = np.diff(t)
    last = float(np.median(dt)) if dt.size else 0.0
    hold_s = np.concatenate([dt, [last]])
    s = r.decisions.state
    states = {
        p.name: round(float(hold_s[s == p].sum()), 6) for p in (PowerState.FULL, PowerState.REDUCED, PowerState.OFF)
    }
    off = s == PowerState.OFF
    cutoffs = int(np.count_nonzero(off[1:] & ~off[:-1]))
    finite = r.decisions.risk_clearance_mm[np.isfinite(r.decisions.risk_clearance_mm)]
    upd = r.update_ms[r.update_ms > 0]

    def pct(x: NDArray[np.float64]) -> dict[str, float]:
        if x.size == 0:
            return {"p50": 0.0, "p99": 0.0}
        return {"p50": round(float(np.percentile(x, 50)), 4), "p99": round(float(np.percentile(x, 99)), 4)}

    return ReplaySummary(
        states_s=states,
        cutoffs=cutoffs,
        min_risk_distance_mm=round(float(finite.min()), 4) if finite.size else None,
        risk_entries=int(r.risk_entry.size),
        risk_entries_prevented=int(np.count_nonzero(r.prevented)),
        decision_ms=pct(r.decide_ms),
        update_ms=pct(upd),
        poses=int(t.size),
        updates=int(upd.size),
        rebuilds=r.rebuilds,
    )
