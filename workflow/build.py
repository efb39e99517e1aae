"""The build step: a map from a session, a classification timeline and a tool."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, step_scope

__all__ = ["BuildOptions", "BuildResult", "build"]


@dataclass(frozen=True)
class BuildOptions(StepOptions):
    """Options of :func:`build` (``lmaps build``). Lengths in mm, times in s."""

    command: ClassVar[tuple[str, ...]] = ("build",)

    session: Path = arg(positional=True)
    classes: Path = arg()
    output: Path = arg(flag="-o")
    tool: Path | None = arg(None)
    tip_offset: tuple[float, float, float] | None = arg(None)
    compliance: Path | None = arg(None)
    opt: str = arg("1+2")
    voxel: float = arg(0.5)
    box: tuple[float, float, float, float, float, float] | None = arg(None)
    grid_from: Path | None = arg(None)
    margin: float = arg(1.0)
    tool_diameter: float = arg(4.5)
    active_diameter: float = arg(5.5)
    max_gap: float = arg(0.1)
    direction_window: float = arg(0.04)
    min_speed: float = arg(0.5)
    trim: bool = arg(False)
    max_memory: float = arg(8192.0)

    def check(self) -> None:
        """Refuse options that cannot be used, before reading anything."""
        if (self.tool is None) == (self.tip_offset is None):
            raise InputError("give exactly one of --tool (a calibrated tool file) or --tip-offset (the blueprint)")
        if self.grid_from is not None and self.box is not None:
            raise InputError("give the grid as --box or as --grid-from, not both")
        for name, value in (("--voxel", self.voxel), ("--max-memory", self.max_memory)):
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive number, got {value}")
        for name, value in (
            ("--margin", self.margin),
            ("--max-gap", self.max_gap),
            ("--direction-window", self.direction_window),
            ("--min-speed", self.min_speed),
        ):
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"{name} must be a non-negative number, got {value}")
        for name, vec in (("--tip-offset", self.tip_offset), ("--box", self.box)):
            if vec is not None and not np.all(np.isfinite(vec)):
                raise InputError(f"{name} must be finite numbers, got {list(vec)}")


@dataclass(frozen=True)
class BuildResult(StepResult):
    """What ``lmaps build --json`` prints."""

    output: Path
    entries: int
    dropped_uncovered: int
    grid: Grid
    voxels_known: int
    runs: int
    naive_fallbacks: int
    clipped_events: int
    state_mb: float
    deflection_mm_max: float


def build(options: BuildOptions, reporter: Reporter = NO_REPORT) -> BuildResult:
    """Build a map from recorded logs: tips at every classification time (poses, tip
    offset, deflection subtracted), motion directions, the chosen optimisations."""
    from lmaps.building.build import build_map
    from lmaps.building.tips import TipOptions
    from lmaps.calibration.tool import ToolModel
    from lmaps.formats.compliance_file import read_compliance
    from lmaps.formats.map_file import read_grid, write_map
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.timeline_file import read_timeline
    from lmaps.formats.tool_file import read_tool
    from lmaps.mapping.shapes import ShapeSpec
    from lmaps.mapping.voxel_map import MapSettings

    o = options
    o.check()
    settings = MapSettings.from_level(o.opt, ShapeSpec(o.tool_diameter, o.active_diameter))
    with step_scope():
        streams = ("pose", "force") if o.compliance is not None else ("pose",)
        sess = read_session(o.session, streams=streams)
        poses = sess.require("pose", o.session)
        tl = read_timeline(o.classes)
        if o.tool is not None:
            tool_model = read_tool(o.tool)
        else:
            assert o.tip_offset is not None
            tool_model = ToolModel.from_blueprint(o.tip_offset, flange_frame=poses.child_frame_id)
        comp = read_compliance(o.compliance) if o.compliance is not None else None
        force = sess.require("force", o.session) if comp is not None else None
        grid = labels = None
        if o.grid_from is not None:
            grid, labels = read_grid(o.grid_from)
        elif o.box is not None:
            grid = Grid.from_bounds(o.box[:3], o.box[3:], o.voxel)
        with reporter.task("entering", len(tl.timeline.t_ns)) as advance:
            built = build_map(
                poses,
                tl.timeline,
                tool_model,
                sensor=tl.sensor,
                force=force,
                compliance=comp,
                settings=settings,
                grid=grid,
                voxel_mm=o.voxel,
                margin_mm=o.margin,
                labels=labels,
                tip_options=TipOptions(o.max_gap, o.direction_window, o.min_speed, o.trim),
                max_memory_mb=o.max_memory,
                on_chunk=advance,
            )
        m = built.map
        if built.report.entries_outside == built.report.entries:
            raise InputError(
                f"no tool position of {o.session} lies in the grid {m.grid.shape} at {m.grid.voxel_mm} mm "
                f"from {list(m.grid.origin_mm)} mm: check the grid, the tool offset and the units"
            )
        params = {
            "opt": m.settings.level,
            "voxel_mm": m.grid.voxel_mm,
            "box": "auto" if o.box is None else ",".join(repr(x) for x in o.box),
            "grid_from": str(o.grid_from or ""),
            "margin_mm": o.margin,
            "tool_diameter_mm": o.tool_diameter,
            "active_diameter_mm": o.active_diameter,
            "max_gap_s": o.max_gap,
            "direction_window_s": o.direction_window,
            "min_speed_mm_s": o.min_speed,
            "trim": o.trim,
            "tip_offset_mm": tool_model.tip_offset_mm.tolist(),
            "tool": tool_model.name,
            "compliance": None if comp is None else comp.matrix_mm_per_n.tolist(),
            "sensor": tl.sensor,
        }
        inputs = [p for p in (o.session, o.classes, o.tool, o.compliance, o.grid_from) if p is not None]
        timeline: dict[str, NDArray[Any]] = {
            "t_ns": built.tips.t_ns,
            "times_s": built.times_s,
            "positions_mm": built.tips.tips_mm,
            "directions": built.tips.directions,
            "labels": built.labels,
            "deflection_mm": built.tips.deflection_mm,
        }
        prov = Provenance.capture(params, inputs, o.command_line())
        # second 0 of the map is the first entry's time on the recordings' clock
        write_map(
            o.output, m, prov, None, timeline, t0_ns=built.t0_ns, clock="recording", frame_id=poses.frame_id
        )
    r = built.report
    h = m.histories()
    return BuildResult(
        output=o.output,
        entries=r.entries,
        dropped_uncovered=built.tips.uncovered,
        grid=m.grid,
        voxels_known=int(h.known().sum()),
        runs=h.n_runs,
        naive_fallbacks=r.naive_fallbacks,
        clipped_events=r.clipped_events,
        state_mb=round(built.state_mb, 1),
        deflection_mm_max=float(np.linalg.norm(built.tips.deflection_mm, axis=1).max()),
    )
