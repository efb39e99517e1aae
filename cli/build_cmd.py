"""`lmaps build`: a map from a session and a classification timeline."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import emit_json, parse_vector, progress


def build(
    session: Annotated[Path, typer.Argument(help="Session (HDF5 from lmaps ingest): poses, forces.")],
    classes: Annotated[
        Path, typer.Option("--classes", help="Classification timeline (lmaps classify ... apply / fuse).")
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Map file to write.")],
    tool: Annotated[Path | None, typer.Option(help="Tool file (lmaps calibrate pivot).")] = None,
    tip_offset: Annotated[
        str | None, typer.Option(help="Tip offset X,Y,Z (mm, flange frame) instead of a tool file: the blueprint.")
    ] = None,
    compliance: Annotated[Path | None, typer.Option(help="Compliance file: subtract the deflection.")] = None,
    opt: Annotated[str, typer.Option("--opt", help="none, 1, 2 or 1+2.")] = "1+2",
    voxel: Annotated[float, typer.Option(help="Voxel size (mm) of an auto or explicit box.")] = 0.5,
    box: Annotated[str, typer.Option(help="'auto' (swept volume + margin) or X0,Y0,Z0,X1,Y1,Z1 in mm.")] = "auto",
    grid_from: Annotated[Path | None, typer.Option(help="Use the grid of this map, volume or truth file.")] = None,
    margin: Annotated[float, typer.Option(help="Margin around the swept volume (mm).")] = 1.0,
    tool_diameter: Annotated[float, typer.Option(help="Tool sphere diameter (mm).")] = 4.5,
    active_diameter: Annotated[float, typer.Option(help="Active shape diameter (mm).")] = 5.5,
    max_gap: Annotated[float, typer.Option(help="Longest pose gap to interpolate across (s).")] = 0.1,
    direction_window: Annotated[float, typer.Option(help="Window of the motion direction (s).")] = 0.04,
    min_speed: Annotated[float, typer.Option(help="Below this tip speed (mm/s): naive shape.")] = 0.5,
    trim: Annotated[bool, typer.Option(help="Drop classification times outside the pose coverage.")] = False,
    max_memory: Annotated[float, typer.Option(help="Refuse grids whose map state exceeds this (MB).")] = 8192.0,
    json: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Build a map from recorded logs: tips at every classification time, the chosen optimisations."""
    import numpy as np

    from lmaps.building.build import build_map
    from lmaps.building.tips import TipOptions
    from lmaps.calibration.tool import ToolModel
    from lmaps.errors import InputError
    from lmaps.formats.compliance_file import read_compliance
    from lmaps.formats.map_file import read_grid, write_map
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.timeline_file import read_timeline
    from lmaps.formats.tool_file import read_tool
    from lmaps.mapping.grid import Grid
    from lmaps.mapping.shapes import ShapeSpec
    from lmaps.mapping.voxel_map import MapSettings

    if (tool is None) == (tip_offset is None):
        raise InputError("give exactly one of --tool (a calibrated tool file) or --tip-offset (the blueprint)")
    if grid_from is not None and box != "auto":
        raise InputError("give the grid as --box or as --grid-from, not both")
    for name, value, low in (("--voxel", voxel, 0.0), ("--max-memory", max_memory, 0.0)):
        if not (np.isfinite(value) and value > low):
            raise InputError(f"{name} must be a positive number, got {value}")
    for name, value in (("--margin", margin), ("--max-gap", max_gap), ("--direction-window", direction_window),
                        ("--min-speed", min_speed)):
        if not (np.isfinite(value) and value >= 0):
            raise InputError(f"{name} must be a non-negative number, got {value}")
    sess = read_session(session)
    poses = sess.require("pose", session)
    tl = read_timeline(classes)
    if tool is not None:
        tool_model = read_tool(tool)
    else:
        tool_model = ToolModel.from_blueprint(
            parse_vector(tip_offset or "", 3, "--tip-offset"), flange_frame=poses.child_frame_id
        )
    comp = read_compliance(compliance) if compliance is not None else None
    force = sess.require("force", session) if comp is not None else None
    grid = labels = None
    if grid_from is not None:
        grid, labels = read_grid(grid_from)
    elif box != "auto":
        b = parse_vector(box, 6, "--box")
        if not np.all(np.isfinite(b)):
            raise InputError(f"--box must be six finite numbers, got {box!r}")
        grid = Grid.from_bounds(b[:3], b[3:], voxel)
    settings = MapSettings.from_level(opt, ShapeSpec(tool_diameter, active_diameter))
    n = len(tl.timeline.t_ns)
    with progress("entering", n, not quiet) as advance:
        built = build_map(
            poses,
            tl.timeline,
            tool_model,
            sensor=tl.sensor,
            force=force,
            compliance=comp,
            settings=settings,
            grid=grid,
            voxel_mm=voxel,
            margin_mm=margin,
            labels=labels,
            tip_options=TipOptions(max_gap, direction_window, min_speed, trim),
            max_memory_mb=max_memory,
            on_chunk=advance,
        )
    m = built.map
    if built.report.entries_outside == built.report.entries:
        raise InputError(f"no tool position of {session} lies in the grid {m.grid.shape} at {m.grid.voxel_mm} mm "
                         f"from {list(m.grid.origin_mm)} mm: check the grid, the tool offset and the units")
    params = {
        "opt": m.settings.level,
        "voxel_mm": m.grid.voxel_mm,
        "box": box,
        "grid_from": str(grid_from or ""),
        "margin_mm": margin,
        "tool_diameter_mm": tool_diameter,
        "active_diameter_mm": active_diameter,
        "max_gap_s": max_gap,
        "direction_window_s": direction_window,
        "min_speed_mm_s": min_speed,
        "trim": trim,
        "tip_offset_mm": tool_model.tip_offset_mm.tolist(),
        "tool": tool_model.name,
        "compliance": None if comp is None else comp.matrix_mm_per_n.tolist(),
        "sensor": tl.sensor,
    }
    inputs = [p for p in (session, classes, tool, compliance, grid_from) if p is not None]
    timeline = {
        "t_ns": built.tips.t_ns,
        "times_s": built.times_s,
        "positions_mm": built.tips.tips_mm,
        "directions": built.tips.directions,
        "labels": built.labels,
        "deflection_mm": built.tips.deflection_mm,
    }
    write_map(output, m, Provenance.capture(params, inputs), None, timeline)
    r = built.report
    summary = {
        "output": str(output),
        "entries": r.entries,
        "dropped_uncovered": built.tips.uncovered,
        "grid": {"origin_mm": list(m.grid.origin_mm), "voxel_mm": m.grid.voxel_mm, "shape": list(m.grid.shape)},
        "voxels_known": int(m.histories().known().sum()),
        "runs": m.histories().n_runs,
        "naive_fallbacks": r.naive_fallbacks,
        "clipped_events": r.clipped_events,
        "state_mb": round(built.state_mb, 1),
        "deflection_mm_max": float(np.linalg.norm(built.tips.deflection_mm, axis=1).max()),
    }
    if json:
        emit_json(summary)
    else:
        typer.echo(
            f"{output}: {r.entries} entries ({built.tips.uncovered} dropped), grid {m.grid.shape} at "
            f"{m.grid.voxel_mm} mm, {summary['voxels_known']} voxels known, {r.naive_fallbacks} naive-shape "
            f"fallbacks, {r.clipped_events} voxel events clipped"
        )
