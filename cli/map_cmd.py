"""`lmaps map ...`: inspect, query and view map files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import AllowUnpinnedOpt, emit_json, parse_vector, sub_app

app = sub_app("Inspect, query, view and export map files.")

MapArg = Annotated[Path, typer.Argument(help="An lmaps map file (HDF5).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]
# as lmaps.workflow.map_time.TIME_HELP (not imported: the CLI starts without numpy)
TIME_HELP = (
    "seconds from the map's time origin (e.g. 12.5), or an absolute time on the recordings' "
    "clock: @EPOCH_SECONDS (e.g. @1700000000.25) or ISO 8601 with a zone (e.g. 2023-11-14T22:13:20Z)"
)


@app.command("info")
def info(path: MapArg, json: JsonOpt = False) -> None:
    """Grid, label counts per view, history statistics."""
    from lmaps.workflow.maps import MapInfoOptions, map_info

    s = map_info(MapInfoOptions(map=path)).to_json()
    if json:
        emit_json(s)
        return
    g = s["grid"]
    typer.echo(f"map {path}")
    typer.echo(
        f"  grid      origin {g['origin_mm']} mm, voxel {g['voxel_mm']} mm, shape {g['shape']} ({g['voxels']} voxels)"
    )
    st = s["settings"]
    typer.echo(
        f"  settings  {st['level']} (tool {st['tool_diameter_mm']} mm, "
        f"active {st['active_diameter_mm']} mm, subvoxel {st['subvoxel']})"
    )
    rp = s["runs_per_known_voxel"]
    typer.echo(
        f"  known     {s['voxels_known']} voxels, {s['runs']} runs "
        f"({rp['mean']:.2f} per known voxel, max {rp['max']}), {s['history_bytes']} bytes"
    )
    names = [lab["name"] for lab in s["labels"]]
    typer.echo("  view      " + "".join(f"{n:>10}" for n in names))
    for view, counts in s["views"].items():
        typer.echo(f"  {view:<9} " + "".join(f"{counts[n]:>10}" for n in names))
    r = s["insert_report"]
    typer.echo(
        f"  entries   {r['entries']} ({r['voxel_events']} voxel events, "
        f"{r['clipped_events']} clipped outside the grid in {r['entries_clipped']} entries, "
        f"{r['naive_fallbacks']} naive-shape fallbacks, {r['refill_dropped']} refills blocked)"
    )


@app.command("query")
def query_cmd(
    path: MapArg,
    at: Annotated[str, typer.Option("--at", help="Tool centre X,Y,Z in mm.")],
    time: Annotated[
        str | None,
        typer.Option(
            "--time",
            help=f"Time t for mode 'at': {TIME_HELP}; default: the map's last entry.",
            metavar="T",
        ),
    ] = None,
    direction: Annotated[
        str | None,
        typer.Option("--direction", help="Motion DX,DY,DZ: query the active shape S_v(v) instead of S."),
    ] = None,
    mode: Annotated[str, typer.Option(help="Projection: at, first, last (tfm), last_occupied (ptm).")] = "at",
    fusion: Annotated[str, typer.Option(help="hierarchy or majority.")] = "hierarchy",
    json: JsonOpt = False,
) -> None:
    """q_M(t, P[, v]): the fused label the map gives for a tool at P."""
    from lmaps.workflow.map_time import MapTime
    from lmaps.workflow.maps import MapQueryOptions, map_query

    options = MapQueryOptions(
        map=path,
        at=parse_vector(at, 3, "--at"),  # type: ignore[arg-type]
        time=None if time is None else MapTime.parse(time),
        direction=None if direction is None else parse_vector(direction, 3, "--direction"),  # type: ignore[arg-type]
        mode=mode,
        fusion=fusion,
    )
    r = map_query(options)
    if json:
        emit_json(r.to_json())
    else:
        typer.echo(f"{r.label}  ({r.voxels} voxels of the {r.shape} shape, {r.mode} t={r.time_s:g} s, {r.fusion})")


@app.command("view")
def view_cmd(
    path: MapArg,
    view: Annotated[str, typer.Option("--view", help="ptm, tfm, first, at or as_of, or votes (the reading "
                                      "votes, from the entries that built the map).")] = "tfm",
    time: Annotated[
        str | None, typer.Option("--time", help=f"Time for --view at / as_of: {TIME_HELP}.", metavar="T")
    ] = None,
    out: Annotated[Path, typer.Option("-o", "--output", help="Volume file to write (HDF5).")] = Path("view.h5"),
) -> None:
    """Write a dense label volume of one temporal projection."""
    from lmaps.workflow.map_time import MapTime
    from lmaps.workflow.maps import MapViewOptions, map_view

    t = None if time is None else MapTime.parse(time)
    r = map_view(MapViewOptions(map=path, view=view, time=t, output=out))
    typer.echo(str(r.output))


def _size(n: int) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 1e6 else f"{n / 1e3:.1f} kB"


def _transform_arg(text: str | None) -> tuple[float, ...] | Path | None:
    """16 numbers (comma or space separated) or the path of a text file of them."""
    if text is None:
        return None
    words = [w for w in text.replace(",", " ").split() if w]
    try:
        return tuple(float(w) for w in words) if words else Path(text)
    except ValueError:
        return Path(text)


@app.command("export")
def export_cmd(
    path: MapArg,
    out: Annotated[
        Path,
        typer.Option("-o", "--output", help="File to write: .seg.nrrd, .seq.nrrd, .nrrd, .vti, .pvd, .ply or .mcap."),
    ],
    fmt: Annotated[
        str | None, typer.Option("--format", help="Format, when not given by the suffix (e.g. seg.nrrd).")
    ] = None,
    view: Annotated[str, typer.Option("--view", help="ptm, tfm, first, at or as_of (single-volume formats).")] = "tfm",
    time: Annotated[
        str | None, typer.Option("--time", help=f"Time for --view at / as_of: {TIME_HELP}.", metavar="T")
    ] = None,
    labels: Annotated[
        str | None, typer.Option("--labels", help="Labels to export, e.g. bone,dura (default: all but unknown).")
    ] = None,
    transform: Annotated[
        str | None,
        typer.Option(
            "--transform",
            help="Rigid 4x4 from the map's frame to the output frame (mm, e.g. a CT registration): "
            "16 numbers row by row, a .txt/.csv file of them, or a REG.h5 of lmaps register. "
            "Default: the map's own frame.",
        ),
    ] = None,
    every: Annotated[
        float | None,
        typer.Option(
            "--every",
            help="Seconds between history frames (.seq.nrrd, .pvd, .mcap); "
            "default: the times of label changes (at most 1000 frames).",
        ),
    ] = None,
    allow_unpinned: AllowUnpinnedOpt = False,
    json: JsonOpt = False,
) -> None:
    """Write a map for 3D Slicer, ParaView, Foxglove or mesh viewers (format from the suffix)."""
    from lmaps.cli._common import cli_reporter
    from lmaps.workflow.export import ExportOptions, export_map
    from lmaps.workflow.map_time import MapTime

    options = ExportOptions(
        map=path,
        output=out,
        format=fmt,
        view=view,
        time=None if time is None else MapTime.parse(time),
        labels=() if labels is None else tuple(n.strip() for n in labels.split(",") if n.strip()),
        transform=_transform_arg(transform),
        every=every,
        allow_unpinned=allow_unpinned,
    )
    r = export_map(options, cli_reporter(json))
    if json:
        emit_json(r.to_json())
        return
    when = "" if r.time_s is None else f" at {r.time_s:g} s"
    typer.echo(
        f"{r.output}  ({r.format}, {r.view}{when}, {r.frames} frame{'s' if r.frames != 1 else ''}, "
        f"{_size(r.bytes)} in {len(r.files)} file{'s' if len(r.files) != 1 else ''})"
    )
    for note in r.notes:
        typer.echo(f"  note: {note}")
