"""`lmaps navigate`: power control from the map, replayed on recordings."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import AllowUnpinnedOpt, cli_reporter, emit_json, parse_vector

app = typer.Typer(help="Navigation from the map: tool power control replayed on recordings.", no_args_is_help=True)


def _names(text: str) -> tuple[str, ...]:
    return tuple(n for n in (p.strip() for p in text.split(",")) if n)


@app.command("replay")
def replay(
    session: Annotated[Path, typer.Argument(help="Session (HDF5 from lmaps ingest): poses, forces.")],
    classes: Annotated[Path, typer.Option("--classes", help="Classification timeline (classify ... apply / fuse).")],
    plan: Annotated[
        str,
        typer.Option(help="The plan: a map, volume or truth file (its label volume), or box:X0,Y0,Z0,X1,Y1,Z1 (mm)."),
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Decisions file to write (HDF5).")],
    tool: Annotated[Path | None, typer.Option(help="Tool file (lmaps calibrate pivot).")] = None,
    tip_offset: Annotated[
        str | None, typer.Option(help="Tip offset X,Y,Z (mm, flange frame) instead of --tool.")
    ] = None,
    compliance: Annotated[Path | None, typer.Option(help="Compliance file: subtract the deflection.")] = None,
    risk: Annotated[str, typer.Option(help="Risk labels, comma-separated.")] = "dura",
    working: Annotated[str, typer.Option(help="Labels of a plan volume that form the working volume.")] = "bone",
    plan_volume: Annotated[str | None, typer.Option(help="Volume of the plan file (default: initial).")] = None,
    plan_in_base_frame: Annotated[
        bool, typer.Option(help="An NRRD plan's coordinates are the recording's base frame (mm), unregistered.")
    ] = False,
    registration: Annotated[
        Path | None,
        typer.Option(help="A registration file (lmaps register MAP --to PLAN) taking the base frame to the plan's: "
                          "the plan is carried into the base frame through it."),
    ] = None,
    allow_unpinned: AllowUnpinnedOpt = False,
    voxel: Annotated[float, typer.Option(help="Voxel size (mm) of a box plan's grid.")] = 0.25,
    grid_margin: Annotated[float, typer.Option(help="Grid margin around a box plan (mm).")] = 10.0,
    safety: Annotated[float, typer.Option(help="Safety margin (mm): OFF within it.")] = 2.0,
    warning: Annotated[float, typer.Option(help="Warning margin (mm): REDUCED within it.")] = 3.0,
    latency_ms: Annotated[float, typer.Option(help="Latency (ms): the sweep looks this far ahead.")] = 20.0,
    dwell: Annotated[float, typer.Option(help="Minimum time in a state before relaxing it (s).")] = 0.1,
    opt: Annotated[str, typer.Option("--opt", help="Map optimisations: none, 1, 2 or 1+2.")] = "1+2",
    tool_diameter: Annotated[float, typer.Option(help="Tool sphere diameter (mm).")] = 4.5,
    active_diameter: Annotated[float, typer.Option(help="Active shape diameter (mm).")] = 5.5,
    trim: Annotated[bool, typer.Option(help="Drop classification times outside the pose coverage.")] = False,
    outside_off: Annotated[
        bool, typer.Option(help="Decide poses beyond the plan's grid OFF (outside) instead of refusing them.")
    ] = False,
    json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Replay power control on a recording: the map built as it goes, a decision per pose sample."""
    from lmaps.workflow.navigate import ReplayOptions, navigate_replay

    options = ReplayOptions(
        session=session,
        classes=classes,
        plan=plan,
        output=output,
        tool=tool,
        tip_offset=None if tip_offset is None else parse_vector(tip_offset, 3, "--tip-offset"),  # type: ignore[arg-type]
        compliance=compliance,
        risk=_names(risk),
        working=_names(working),
        plan_volume=plan_volume,
        plan_in_base_frame=plan_in_base_frame,
        plan_registration=registration,
        allow_unpinned=allow_unpinned,
        voxel=voxel,
        grid_margin=grid_margin,
        safety=safety,
        warning=warning,
        latency_ms=latency_ms,
        dwell=dwell,
        opt=opt,
        tool_diameter=tool_diameter,
        active_diameter=active_diameter,
        trim=trim,
        outside_off=outside_off,
    )
    r = navigate_replay(options, cli_reporter(quiet))
    if json:
        emit_json(r.to_json())
    else:
        st = r.states_s
        typer.echo(
            f"{r.output}: {r.poses} decisions: FULL {st['FULL']:.1f} s, REDUCED {st['REDUCED']:.1f} s, "
            f"OFF {st['OFF']:.1f} s; {r.cutoffs} cut-offs; {r.risk_entries} risk entries, "
            f"{r.risk_entries_prevented} prevented; decision p99 {r.decision_ms['p99']:.3f} ms; "
            f"{r.real_time_multiple}x real time"
        )


__import__("lmaps.cli.navigate_serve_cmd", fromlist=["register"]).register(app)
__import__("lmaps.cli.navigate_skip_cmd", fromlist=["register"]).register(app)
