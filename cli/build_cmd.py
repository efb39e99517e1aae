"""`lmaps build`: a map from a session and a classification timeline."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import cli_reporter, emit_json, parse_vector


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
    votes: Annotated[
        bool,
        typer.Option(
            "--votes",
            help="Count the entries' reading votes while building and store them (map view --view votes is then "
            "immediate; 4 bytes per voxel and label more memory).",
        ),
    ] = False,
    json: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Build a map from recorded logs: tips at every classification time, the chosen optimisations."""
    from lmaps.workflow.build import BuildOptions
    from lmaps.workflow.build import build as run_build

    options = BuildOptions(
        session=session,
        classes=classes,
        output=output,
        tool=tool,
        tip_offset=None if tip_offset is None else parse_vector(tip_offset, 3, "--tip-offset"),  # type: ignore[arg-type]
        compliance=compliance,
        opt=opt,
        voxel=voxel,
        box=None if box == "auto" else parse_vector(box, 6, "--box"),  # type: ignore[arg-type]
        grid_from=grid_from,
        margin=margin,
        tool_diameter=tool_diameter,
        active_diameter=active_diameter,
        max_gap=max_gap,
        direction_window=direction_window,
        min_speed=min_speed,
        trim=trim,
        max_memory=max_memory,
        votes=votes,
    )
    r = run_build(options, cli_reporter(quiet))
    if json:
        emit_json(r.to_json())
    else:
        typer.echo(
            f"{r.output}: {r.entries} entries ({r.dropped_uncovered} dropped), grid {r.grid.shape} at "
            f"{r.grid.voxel_mm} mm, {r.voxels_known} voxels known, {r.naive_fallbacks} naive-shape "
            f"fallbacks, {r.clipped_events} voxel events clipped"
        )
