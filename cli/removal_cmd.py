"""`lmaps removal ...`: the force's removal law and the map view it gives (issue 17).

Each command parses its arguments, calls one step of :mod:`lmaps.workflow.removal` and
prints the result (text, or ``--json``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import cli_reporter, emit_json, sub_app

app = sub_app("Fit the force's removal law and view a map's PTM with it (beyond the paper).")

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]


@app.command("fit")
def fit_cmd(
    maps: Annotated[list[Path] | None, typer.Option("--map", help="A map built by lmaps build (repeat per "
                                                    "recording).")] = None,
    sessions: Annotated[list[Path] | None, typer.Option("--session", help="The session each map was built from.")
                        ] = None,
    truths: Annotated[list[Path] | None, typer.Option("--truth", help="The initial environment on each map's grid "
                                                      "(a truth.h5 or a volume file with an 'initial' volume).")
                      ] = None,
    window: Annotated[float, typer.Option(help="Half width (s) of the window the force's count is shared over.")] = 0.1,
    floor: Annotated[float, typer.Option(help="Forces at or below this (N) remove nothing.")] = 1.0,
    tare: Annotated[float, typer.Option(help="Subtract the mean force of the first TARE s (0: none).")] = 0.5,
    reading: Annotated[str, typer.Option(help="The label whose readings the view empties where the force "
                                         "does not account for them (the law counts every material).")] = "bone",
    output: Annotated[Path, typer.Option("-o", "--output", help="The law file to write (HDF5).")] = Path(
        "removal-law.h5"),
    plot: Annotated[Path | None, typer.Option("--plot", dir_okay=False,
                                              help="PNG of the force against the removal rate, with the law.")
                    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
    json: JsonOpt = False,
) -> None:
    """Fit |F| = c rate^p (rate in mm³/s) on recordings whose initial environment is known."""
    from lmaps.workflow.removal import RemovalFitOptions, removal_fit

    options = RemovalFitOptions(maps=tuple(maps or ()), sessions=tuple(sessions or ()), truths=tuple(truths or ()),
                                window=window, floor=floor, tare=tare, reading=reading, output=output, plot=plot)
    r = removal_fit(options, cli_reporter(quiet))
    if json:
        emit_json(r.to_json())
        return
    typer.echo(f"{r.output}: |F| = {r.c_n:.3g} N * (rate / mm³/s)^{r.p:.3g}, "
               f"{r.points} windows, log |F| rms {r.log_rms:.2f}")


@app.command("view")
def view_cmd(
    path: Annotated[Path, typer.Argument(metavar="MAP", help="An lmaps map file (HDF5) with its /timeline.")],
    session: Annotated[Path, typer.Argument(metavar="SESSION", help="The session the map was built from (forces, "
                                            "poses).")],
    law: Annotated[Path, typer.Option("--law", help="A removal law (lmaps removal fit).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Volume file to write (HDF5).")] = Path("removal.h5"),
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
    json: JsonOpt = False,
) -> None:
    """The map's PTM with the cut material the force does not account for emptied."""
    from lmaps.workflow.removal import RemovalViewOptions, removal_view

    r = removal_view(RemovalViewOptions(map=path, session=session, law=law, output=output), cli_reporter(quiet))
    if json:
        emit_json(r.to_json())
        return
    typer.echo(f"{r.output}: {r.emptied} voxels read as the law's reading emptied")
