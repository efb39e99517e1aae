"""`lmaps calibrate ...`: pivot calibration of the tool tip, repeatability, tool files.

Each command parses its arguments, calls one step of :mod:`lmaps.workflow.calibrate` and
prints the result (text, or ``--json``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import emit_json, parse_vector, sub_app

app = sub_app("Calibrate the tool: pivot calibration of the tip offset, repeatability.")

SessionArg = Annotated[
    Path, typer.Argument(exists=True, dir_okay=False, help="Session HDF5 (from ingest).")
]


def _fmt(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(x):.4f}" for x in v) + "]"


@app.command("pivot")
def pivot(
    session: SessionArg,
    blueprint: Annotated[
        str | None, typer.Option("--blueprint", help="Blueprint tip offset X,Y,Z in mm "
                                 "(flange frame), to compare with.")
    ] = None,
    output: Annotated[
        Path | None, typer.Option("-o", "--output", dir_okay=False, help="Write the tool file.")
    ] = None,
    name: Annotated[str, typer.Option(help="Tool name stored in the tool file.")] = "tool",
    robust: Annotated[
        bool, typer.Option("--robust/--no-robust", help="Reject outlier poses.")
    ] = True,
    reject_sigma: Annotated[
        float, typer.Option(min=0.1, help="Rejection threshold, robust standard deviations.")
    ] = 4.5,
    min_poses: Annotated[int, typer.Option(min=3, help="Fewest poses accepted.")] = 6,
    min_rotation_deg: Annotated[
        float, typer.Option(min=0.0, help="Least rotation from the mean orientation, deg.")
    ] = 10.0,
    min_second_axis_deg: Annotated[
        float, typer.Option(min=0.0, help="Least rotation about a second axis, deg.")
    ] = 5.0,
    bootstrap: Annotated[
        int, typer.Option(min=0, help="Bootstrap resamples for the uncertainty (0: covariance).")
    ] = 0,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the robust start and bootstrap.")] = 0,
    label: Annotated[
        str | None, typer.Option("--label", help="Use only the poses recorded while the "
                                 "session's label topic holds this label.")
    ] = None,
    plot: Annotated[
        Path | None, typer.Option("--plot", dir_okay=False, help="PNG of residuals per pose.")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Pivot calibration: tip offset (flange frame) and pivot point (base frame).

    Pose indices in the report (rejected poses) count the poses used as input, i.e. after
    the --label selection.
    """
    from lmaps.workflow.calibrate import PivotOptions, calibrate_pivot

    bp = None
    if blueprint is not None:
        x, y, z = parse_vector(blueprint, 3, "--blueprint")
        bp = (x, y, z)
    options = PivotOptions(
        session=session,
        blueprint=bp,
        output=output,
        name=name,
        robust=robust,
        reject_sigma=reject_sigma,
        min_poses=min_poses,
        min_rotation_deg=min_rotation_deg,
        min_second_axis_deg=min_second_axis_deg,
        bootstrap=bootstrap,
        seed=seed,
        label=label,
        plot=plot,
    )
    r = calibrate_pivot(options)
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"tip offset  {_fmt(r.tip_offset_mm)} mm ({r.flange_frame} frame), "
               f"std {_fmt(r.tip_offset_std_mm)}")
    typer.echo(f"pivot       {_fmt(r.pivot_mm)} mm ({r.base_frame} frame)")
    typer.echo(f"rms         {r.rms_mm:.4f} mm over {r.poses_used} of {r.poses_total} poses "
               f"(max {r.max_residual_mm:.4f} mm)")
    if r.rejected:
        shown = ", ".join(str(i) for i in r.rejected[:20])
        more = " ..." if len(r.rejected) > 20 else ""
        typer.echo(f"rejected    {len(r.rejected)} poses: {shown}{more}")
    if r.blueprint_offset_mm is not None:
        typer.echo(f"blueprint   {_fmt(r.blueprint_offset_mm)} mm: improvement "
                   f"{r.improvement_mm:.4f} mm (blueprint rms "
                   f"{r.blueprint_rms_mm:.4f} mm)")
    if r.tool_file is not None:
        typer.echo(f"wrote       {r.tool_file}")


@app.command("repeatability")
def repeatability(
    inputs: Annotated[
        list[Path], typer.Argument(exists=True, dir_okay=False,
                                   help="Sessions (calibrated with the defaults) or tool files, "
                                   "in calibration order.")
    ],
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Repeatability of the tip offset over repeated calibrations."""
    from lmaps.workflow.calibrate import RepeatabilityOptions, calibrate_repeatability

    r = calibrate_repeatability(RepeatabilityOptions(inputs=tuple(inputs)))
    if json_out:
        emit_json(r.to_json())
        return
    for path, off in zip(r.inputs, r.tip_offsets_mm, strict=True):
        typer.echo(f"{_fmt(off)} mm  {path}")
    typer.echo(f"mean {_fmt(r.mean_mm)} mm, std {_fmt(r.std_mm)} mm")
    typer.echo(f"max deviation from mean {r.max_deviation_mm:.4f} mm, "
               f"largest change between runs {r.max_change_mm:.4f} mm")


@app.command("show")
def show(
    tool_file: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Tool file.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print as JSON.")] = False,
) -> None:
    """Show a tool file."""
    from lmaps.workflow.calibrate import ShowToolOptions, show_tool

    r = show_tool(ShowToolOptions(tool_file=tool_file))
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"tool {r.name}: tip offset {_fmt(r.tip_offset_mm)} mm in {r.flange_frame!r}")
    if r.pivot is not None:
        typer.echo(f"pivot calibration: rms {r.pivot.rms_mm:.4f} mm over "
                   f"{r.pivot.poses_used} poses")
    typer.echo(f"made by: {r.command_line} (lmaps {r.lmaps_version})")
