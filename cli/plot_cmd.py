"""`lmaps map plot` and `lmaps session plot`: figures of a map and of a recording, as PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import emit_json, sub_app

session_app = sub_app("Look at session files.")

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]
OutOpt = Annotated[Path, typer.Option("-o", "--output", help="The PNG image to write.")]


def map_plot_cmd(
    path: Annotated[Path, typer.Argument(help="An lmaps map file (HDF5).")],
    out: OutOpt,
    view: Annotated[str, typer.Option("--view", help="ptm, tfm, first, at or as_of.")] = "tfm",
    time: Annotated[
        str | None,
        typer.Option("--time", metavar="T", help="Time for --view at / as_of: seconds from the map's time origin "
                     "(e.g. 12.5), or an absolute time on the recordings' clock: @EPOCH_SECONDS (e.g. "
                     "@1700000000.25) or ISO 8601 with a zone (e.g. 2023-11-14T22:13:20Z)."),
    ] = None,
    slices: Annotated[
        list[str] | None,
        typer.Option(
            "--slice",
            help="A slice plane AXIS=MM (x, y or z, base-frame mm as map query --at takes them); "
            "repeat for several. Default: x, y and z through the middle of the known voxels.",
        ),
    ] = None,
    three_d: Annotated[bool, typer.Option("--3d", help="Draw the label surfaces in 3-D instead of slices.")] = False,
    json: JsonOpt = False,
) -> None:
    """Draw one view of a map as slices or a 3-D view (base-frame mm, with a legend)."""
    from lmaps.workflow.map_time import MapTime
    from lmaps.workflow.plots import MapPlotOptions, SliceAt, map_plot

    options = MapPlotOptions(
        map=path,
        output=out,
        view=view,
        time=None if time is None else MapTime.parse(time),
        slices=tuple(SliceAt.parse(s) for s in slices or ()),
        three_d=three_d,
    )
    r = map_plot(options)
    if json:
        emit_json(r.to_json())
    else:
        typer.echo(str(r.output))


@session_app.command("plot")
def session_plot_cmd(
    path: Annotated[Path, typer.Argument(help="An lmaps session file (HDF5).")],
    out: OutOpt,
    classes: Annotated[
        list[Path] | None,
        typer.Option("--classes", help="A classifier timeline (classify apply / fuse output); repeat for several."),
    ] = None,
    truth: Annotated[
        Path | None, typer.Option("--truth", help="Ground truth (truth HDF5 or intervals CSV) to draw as a row.")
    ] = None,
    channel: Annotated[str, typer.Option("--channel", help="The truth file's label channel.")] = "contact",
    json: JsonOpt = False,
) -> None:
    """Draw |F|, |torque|, the audio level and the label timelines against time."""
    from lmaps.workflow.plots import SessionPlotOptions, session_plot

    options = SessionPlotOptions(session=path, output=out, classes=tuple(classes or ()), truth=truth,
                                 channel=channel)
    r = session_plot(options)
    if json:
        emit_json(r.to_json())
    else:
        typer.echo(str(r.output))


def register(app: typer.Typer, map_app: typer.Typer) -> None:
    """Add ``plot`` to the ``map`` group and the ``session`` group to ``app`` (once each)."""
    if not any(c.name == "plot" for c in map_app.registered_commands):
        map_app.command("plot")(map_plot_cmd)
    if not any(g.typer_instance is session_app for g in app.registered_groups):
        app.add_typer(session_app, name="session")
