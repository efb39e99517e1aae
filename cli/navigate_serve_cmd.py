"""`lmaps navigate serve`: the CLI side of :func:`lmaps.workflow.navigate_serve.navigate_serve`.

Prints ``listening on HOST:PORT`` on stderr once the server listens (useful with ``--port 0``)
and a line per connection event; on SIGINT (Ctrl-C) the server stops, and the totals are
printed (``--json``: as JSON on stdout).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import AllowUnpinnedOpt


def register(app: typer.Typer) -> None:
    """Add ``serve`` to the ``navigate`` app."""
    app.command("serve")(serve)


def serve(
    plan: Annotated[
        str,
        typer.Option(help="The plan: a map, volume or truth file (its label volume), or box:X0,Y0,Z0,X1,Y1,Z1 (mm)."),
    ],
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
    host: Annotated[str, typer.Option(help="Address to listen on (default: this machine only).")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port (0: any free port, printed).")] = 5006,
    max_clients: Annotated[int, typer.Option(help="Connections served at once (one thread each).")] = 4,
    max_line_bytes: Annotated[int, typer.Option(help="Longest request line (bytes).")] = 65536,
    json: Annotated[bool, typer.Option("--json", help="Print the totals as JSON when the server stops.")] = False,
) -> None:
    """Serve power control over TCP: JSON lines in (classifier readings, poses), one JSON line out per request.

    Each connection has its own map, built from the readings it sends: a new connection starts a new map.

    Stop with Ctrl-C (SIGINT). The protocol: docs/navigation-serve.md.
    """
    import signal
    import threading

    from lmaps.cli._common import emit_json
    from lmaps.cli.navigate_cmd import _names
    from lmaps.workflow.navigate_serve import ServeOptions, navigate_serve

    options = ServeOptions(
        plan=plan,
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
        host=host,
        port=port,
        max_clients=max_clients,
        max_line_bytes=max_line_bytes,
    )
    stop = threading.Event()

    def say(text: str) -> None:
        typer.echo(text, err=True)
        sys.stderr.flush()

    def announce(h: str, p: int) -> None:
        say(f"listening on {h}:{p}")

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        r = navigate_serve(options, announce, stop=stop, on_event=say)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    say("stopped")
    if json:
        emit_json(r.to_json())
    else:
        typer.echo(
            f"served {r.clients} clients ({r.refused} refused): {r.requests} requests, {r.readings} readings, "
            f"{r.poses} poses, {r.errors} errors; handling p50 {r.handle_ms['p50']:.3f} ms, "
            f"p99 {r.handle_ms['p99']:.3f} ms"
        )
