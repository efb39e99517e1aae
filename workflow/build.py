"""The build step: a map from a session, a classification timeline and a tool."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, step_scope

__all__ = ["BLOCK", "BuildOptions", "BuildResult", "build"]

#: samples per block of the poses, forces and timeline that build reads: 16,384 (about a
#: minute of poses or 1.5 of a fused timeline; the peak memory of a 15-min recording's build
#: at 0.25 mm is 10 % lower than with 65,536, whose temporaries fragment the heap, and it is
#: as fast)
BLOCK = 1 << 14


@dataclass(frozen=True)
class BuildOptions(StepOptions):
    """Options of :func:`build` (``lmaps build``). Lengths in mm, times in s. ``votes``: count
    the entries' reading votes too and store them in the map (``map view --view votes`` is
    then one argmax; 4 bytes per voxel and label more while building)."""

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
    votes: bool = arg(False)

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


def build(options: BuildOptions, reporter: Reporter = NO_REPORT, *, block: int | None = None) -> BuildResult:
    """Build a map from recorded logs: tips at every classification time (poses, tip
    offset, deflection subtracted), motion directions, the chosen optimisations.

    The session's poses (and forces) and the timeline are read in blocks of ``block``
    samples (default :data:`BLOCK`) and the map file's /timeline is written as the
    entries are made: memory holds the map and a few blocks, whatever the recording's
    duration; the map equals the one built from the whole logs at once."""
    from lmaps.building.build import EntryBlock, build_map_blocks
    from lmaps.building.tips import TipOptions
    from lmaps.calibration.tool import ToolModel
    from lmaps.errors import FormatError
    from lmaps.formats.compliance_file import read_compliance
    from lmaps.formats.map_file import MapWriter, open_map_writer, read_grid
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session_blocks import stream_blocks, stream_info
    from lmaps.formats.timeline_file import read_timeline_info, timeline_blocks
    from lmaps.formats.tool_file import read_tool
    from lmaps.mapping.shapes import ShapeSpec
    from lmaps.mapping.voxel_map import MapSettings

    o = options
    o.check()
    rows = BLOCK if block is None else block
    settings = MapSettings.from_level(o.opt, ShapeSpec(o.tool_diameter, o.active_diameter))
    with step_scope(), contextlib.ExitStack() as stack:
        force_info = stream_info(o.session, "force") if o.compliance is not None else None
        pose_info = stream_info(o.session, "pose")
        if pose_info is None:
            raise FormatError(f"{o.session}: session has no 'pose' stream")
        tl = read_timeline_info(o.classes)
        if o.tool is not None:
            tool_model = read_tool(o.tool)
        else:
            assert o.tip_offset is not None
            tool_model = ToolModel.from_blueprint(o.tip_offset, flange_frame=pose_info.child_frame_id)
        comp = read_compliance(o.compliance) if o.compliance is not None else None
        if comp is not None and force_info is None:
            raise FormatError(f"{o.session}: session has no 'force' stream")
        grid = labels = None
        if o.grid_from is not None:
            grid, labels = read_grid(o.grid_from)
        elif o.box is not None:
            grid = Grid.from_bounds(o.box[:3], o.box[3:], o.voxel)
        params = {
            "opt": settings.level,
            "voxel_mm": o.voxel if grid is None else grid.voxel_mm,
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
            "votes": o.votes,
        }
        inputs = [p for p in (o.session, o.classes, o.tool, o.compliance, o.grid_from) if p is not None]
        writers: list[MapWriter] = []
        prov: list[Provenance] = []

        def ready() -> None:
            # the refusals are behind: the inputs are registered (and hashed), the output opened
            prov.append(Provenance.capture(params, inputs, o.command_line()))
            writers.append(stack.enter_context(open_map_writer(o.output)))

        def entries(b: EntryBlock) -> None:
            writers[0].append_timeline({
                "t_ns": b.tips.t_ns,
                "times_s": b.times_s,
                "positions_mm": b.tips.tips_mm,
                "directions": b.tips.directions,
                "labels": b.labels,
                "deflection_mm": b.tips.deflection_mm,
            })

        with reporter.task("entering", tl.length) as advance:
            built = build_map_blocks(
                lambda: stream_blocks(o.session, "pose", rows),
                lambda: timeline_blocks(o.classes, rows),
                tool_model,
                n_times=tl.length,
                names=tl.names,
                frames=(pose_info.frame_id, pose_info.child_frame_id),
                sensor=tl.sensor,
                force=(lambda: stream_blocks(o.session, "force", rows)) if comp is not None else None,
                compliance=comp,
                settings=settings,
                grid=grid,
                voxel_mm=o.voxel,
                margin_mm=o.margin,
                labels=labels,
                tip_options=TipOptions(o.max_gap, o.direction_window, o.min_speed, o.trim),
                max_memory_mb=o.max_memory,
                on_ready=ready,
                on_entries=entries,
                on_chunk=advance,
                votes=o.votes,
            )
        m = built.map
        if built.report.entries_outside == built.report.entries:
            raise InputError(
                f"no tool position of {o.session} lies in the grid {m.grid.shape} at {m.grid.voxel_mm} mm "
                f"from {list(m.grid.origin_mm)} mm: check the grid, the tool offset and the units"
            )
        # second 0 of the map is the first entry's time on the recordings' clock
        writers[0].finish(m, prov[0], None, t0_ns=built.t0_ns, clock="recording", frame_id=pose_info.frame_id,
                          votes=built.votes)
    r = built.report
    h = m.histories()
    return BuildResult(
        output=o.output,
        entries=r.entries,
        dropped_uncovered=built.uncovered,
        grid=m.grid,
        voxels_known=int(h.known().sum()),
        runs=h.n_runs,
        naive_fallbacks=r.naive_fallbacks,
        clipped_events=r.clipped_events,
        state_mb=round(built.state_mb, 1),
        deflection_mm_max=built.deflection_mm_max,
    )
