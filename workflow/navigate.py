"""The navigate replay step: power control replayed on a recording (``lmaps navigate replay``).

The session's poses (and forces, with a compliance) and the classification timeline are read
whole (about 60 bytes per pose sample: 200 MB for four hours at 250 Hz), the tips computed
as ``lmaps build`` computes them, then :func:`lmaps.navigation.replay.replay` decides at every
pose sample with the map built as the recording goes. Writes the decision timeline
(:mod:`lmaps.formats.decisions_file`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, check_distinct, step_scope
from lmaps.workflow.navigate_common import check_latency_ms

__all__ = ["ReplayOptions", "ReplayResult", "navigate_replay"]


@dataclass(frozen=True)
class ReplayOptions(StepOptions):
    """Options of :func:`navigate_replay`. Lengths in mm, times in s (latency in ms)."""

    command: ClassVar[tuple[str, ...]] = ("navigate", "replay")

    session: Path = arg(positional=True)
    classes: Path = arg()
    plan: str = arg()
    output: Path = arg(flag="-o")
    tool: Path | None = arg(None)
    tip_offset: tuple[float, float, float] | None = arg(None)
    compliance: Path | None = arg(None)
    risk: tuple[str, ...] = arg(("dura",))
    working: tuple[str, ...] = arg(("bone",))
    plan_volume: str | None = arg(None)
    plan_in_base_frame: bool = arg(False)
    plan_registration: Path | None = arg(None)
    allow_unpinned: bool = arg(False)
    voxel: float = arg(0.25)
    grid_margin: float = arg(10.0)
    safety: float = arg(2.0)
    warning: float = arg(3.0)
    latency_ms: float = arg(20.0)
    dwell: float = arg(0.1)
    opt: str = arg("1+2")
    tool_diameter: float = arg(4.5)
    active_diameter: float = arg(5.5)
    max_gap: float = arg(0.1)
    direction_window: float = arg(0.04)
    min_speed: float = arg(0.5)
    trim: bool = arg(False)
    outside_off: bool = arg(False)

    def check(self) -> None:
        if (self.tool is None) == (self.tip_offset is None):
            raise InputError("give exactly one of --tool (a calibrated tool file) or --tip-offset (the blueprint)")
        if not (np.isfinite(self.voxel) and self.voxel > 0):
            raise InputError(f"--voxel must be a positive number of mm, got {self.voxel}")
        check_latency_ms(self.latency_ms)
        for name, value in (("--safety", self.safety), ("--warning", self.warning), ("--dwell", self.dwell)):
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"{name} must be a number >= 0, got {value}")
        if not self.risk:
            raise InputError("--risk needs at least one label (default: dura)")


@dataclass(frozen=True)
class ReplayResult(StepResult):
    """What ``lmaps navigate replay --json`` prints (the issue's keys first)."""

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
    real_time_multiple: float
    output: Path


def navigate_replay(options: ReplayOptions, reporter: Reporter = NO_REPORT) -> ReplayResult:
    """Replay power control on a recording (see the module notes)."""
    import time

    from lmaps.building.build import map_labels
    from lmaps.building.tips import TipOptions, tip_timeline
    from lmaps.calibration.tool import ToolModel
    from lmaps.errors import FormatError
    from lmaps.formats.compliance_file import read_compliance
    from lmaps.formats.decisions_file import DecisionTimeline, write_decisions
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.timeline_file import read_timeline
    from lmaps.formats.tool_file import read_tool
    from lmaps.navigation.control import PowerState, Reason
    from lmaps.navigation.plan import Tool
    from lmaps.navigation.replay import Track, replay, summarise
    from lmaps.workflow.navigate_common import plan_and_settings

    o = options
    o.check()
    inputs = [p for p in (o.session, o.classes, o.tool, o.compliance, o.plan_registration) if p is not None]
    if not o.plan.startswith("box:"):
        inputs.append(Path(o.plan))
    with step_scope():
        check_distinct([o.output], inputs)
        plan, table, settings, map_settings = plan_and_settings(o)
        streams = ("pose", "force") if o.compliance is not None else ("pose",)
        sess = read_session(o.session, streams)
        poses = sess.require("pose", o.session)
        force = sess.require("force", o.session) if o.compliance is not None else None
        comp = read_compliance(o.compliance) if o.compliance is not None else None
        tl = read_timeline(o.classes)
        if o.tool is not None:
            tool_model = read_tool(o.tool)
        else:
            assert o.tip_offset is not None
            tool_model = ToolModel.from_blueprint(o.tip_offset, flange_frame=poses.child_frame_id)
        if poses.t_ns.size == 0:
            raise FormatError(f"{o.session}: the session has no poses")
        topt = TipOptions(o.max_gap, o.direction_window, o.min_speed, o.trim)
        entries = tip_timeline(poses, tl.timeline.t_ns, tool_model, force=force, compliance=comp, options=topt)
        labels = map_labels(tl.timeline, tl.sensor, table)[entries.kept]
        pose_t = np.unique(poses.t_ns)
        at = tip_timeline(
            poses,
            pose_t,
            tool_model,
            force=force,
            compliance=comp,
            options=TipOptions(o.max_gap, o.direction_window, o.min_speed, drop_uncovered=False),
        )
        grid = plan.grid
        inside = grid.contains(grid.index_of(at.tips_mm))
        if not inside.all() and not o.outside_off:
            i = int(np.argmin(inside))
            raise InputError(
                f"{o.session}: {int((~inside).sum())} of {inside.size} tool positions lie outside the plan's grid "
                f"(first at {(pose_t[i] - pose_t[0]) * 1e-9:.3f} s: {np.round(at.tips_mm[i], 2).tolist()} mm); "
                "use a plan whose grid holds the recording (a box: widen it or --grid-margin), or --outside-off"
            )
        t0 = int(pose_t[0])
        track = Track(
            entry_t_s=(entries.t_ns - t0).astype(np.float64) * 1e-9,
            entry_labels=labels.astype(np.int64),
            entry_tips_mm=entries.tips_mm,
            entry_directions=entries.directions,
            pose_t_s=(pose_t - t0).astype(np.float64) * 1e-9,
            pose_tips_mm=at.tips_mm,
            pose_velocity_mm_s=at.directions * at.speed_mm_s[:, None],
        )
        params = {
            "plan": o.plan,
            "risk": list(o.risk),
            "working": list(o.working),
            "plan_volume": o.plan_volume,
            "plan_in_base_frame": o.plan_in_base_frame,
            "plan_registration": None if o.plan_registration is None else str(o.plan_registration),
            "allow_unpinned": o.allow_unpinned,
            "voxel_mm": grid.voxel_mm,
            "safety_mm": o.safety,
            "warning_mm": o.warning,
            "latency_s": settings.latency_s,
            "dwell_s": o.dwell,
            "opt": map_settings.level,
            "tool_diameter_mm": o.tool_diameter,
            "active_diameter_mm": o.active_diameter,
            "tip_offset_mm": tool_model.tip_offset_mm.tolist(),
            "t0_ns": t0,
            "clock": "recording",
            "outside_off": o.outside_off,
            "poses_off_grid": int((~inside).sum()),
        }
        prov = Provenance.capture(params, inputs, o.command_line())
        start = time.perf_counter()
        with reporter.task("deciding", float(pose_t.size)) as advance:
            r = replay(
                track,
                plan,
                Tool(o.tool_diameter),
                settings,
                map_settings,
                table,
                progress=lambda k: advance(k),
                off_grid=None if inside.all() else ~inside,
            )
        wall = time.perf_counter() - start
        s = summarise(track, r)
        duration = float(track.pose_t_s[-1] - track.pose_t_s[0])
        result = ReplayResult(
            states_s=s.states_s,
            cutoffs=s.cutoffs,
            min_risk_distance_mm=s.min_risk_distance_mm,
            risk_entries=s.risk_entries,
            risk_entries_prevented=s.risk_entries_prevented,
            decision_ms=s.decision_ms,
            update_ms=s.update_ms,
            poses=s.poses,
            updates=s.updates,
            rebuilds=s.rebuilds,
            real_time_multiple=round(duration / wall, 2) if wall > 0 else float("inf"),
            output=o.output,
        )
        d = r.decisions
        timeline = DecisionTimeline(
            t_ns=pose_t,
            state=d.state,
            raw_state=r.raw_state,
            reason=d.reason,
            risk_clearance_mm=d.risk_clearance_mm,
            boundary_clearance_mm=d.boundary_clearance_mm,
            tip_mm=at.tips_mm,
            decide_ms=r.decide_ms,
            entry_t_ns=pose_t[r.risk_entry],
            entry_pose=r.risk_entry,
            entry_prevented=r.prevented,
        )
        summary = {k: v for k, v in result.to_json().items() if k != "output"}
        write_decisions(
            o.output,
            timeline,
            summary,
            tuple(p.name for p in PowerState),
            tuple(x.name for x in Reason),
            prov,
        )
    return result
