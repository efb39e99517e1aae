"""`lmaps navigate skip`: the CLI side of :func:`lmaps.workflow.navigate_skip.navigate_skip`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add ``skip`` to the ``navigate`` app."""
    app.command("skip")(skip)


def skip(
    path: Annotated[
        Path,
        typer.Argument(
            help="The milling plan: a CSV of tool centres x,y,z (mm; or t,x,y,z; header optional, # comments), "
            "or a session (HDF5 from lmaps ingest) with --tool or --tip-offset."
        ),
    ],
    map_file: Annotated[Path, typer.Option("--map", help="Map file (HDF5 from lmaps build).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Skip file to write (HDF5).")],
    tool: Annotated[Path | None, typer.Option(help="Tool file (lmaps calibrate pivot), for a session plan.")] = None,
    tip_offset: Annotated[
        str | None, typer.Option(help="Tip offset X,Y,Z (mm, flange frame) instead of --tool, for a session plan.")
    ] = None,
    view: Annotated[
        str, typer.Option(help="Map view: ptm (once occupied, never skipped) or tfm (the last label).")
    ] = "ptm",
    active_diameter: Annotated[
        float | None, typer.Option(help="Active shape diameter (mm); default: the map's own (lmaps build's 5.5).")
    ] = None,
    feed: Annotated[float, typer.Option(help="Milling feed speed (mm/s).")] = 10.0,
    rapid: Annotated[float, typer.Option(help="Rapid move speed over skipped segments (mm/s).")] = 50.0,
    json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Mark the segments of a milling plan that the map already knows as empty: a rapid move instead of milling.

    Skippable: the active sphere swept along the segment lies in known-empty voxels. See docs/region-skipping.md.
    """
    from lmaps.cli._common import emit_json, parse_vector
    from lmaps.workflow.navigate_skip import SkipOptions, navigate_skip

    options = SkipOptions(
        path=path,
        map=map_file,
        output=output,
        tool=tool,
        tip_offset=None if tip_offset is None else parse_vector(tip_offset, 3, "--tip-offset"),  # type: ignore[arg-type]
        view=view,
        active_diameter=active_diameter,
        feed=feed,
        rapid=rapid,
    )
    r = navigate_skip(options)
    if json:
        emit_json(r.to_json())
        return
    total = r.length_mm["milled"] + r.length_mm["skipped"]
    t = r.time_s

    def pct(part: float, whole: float) -> str:
        return f"{100 * part / whole:.1f} %" if whole > 0 else "0 %"

    off = (
        f"; {r.points_off_grid} of {r.points} points lie beyond the map's grid (never skipped)"
        if r.points_off_grid
        else ""
    )
    typer.echo(
        f"{r.output}: {r.skippable} of {r.segments} segments skippable in {r.runs} run{'' if r.runs == 1 else 's'}, "
        f"{r.length_mm['skipped']:.1f} of {total:.1f} mm ({pct(r.length_mm['skipped'], total)}), on the map's "
        f"{r.view.upper()} with a {r.active_diameter_mm:g} mm active diameter; milling {t['milling']:.1f} s at "
        f"{r.feed_mm_s:g} mm/s, with skipping at {r.rapid_mm_s:g} mm/s {t['with_skipping']:.1f} s: "
        f"{t['saved']:.1f} s saved ({pct(t['saved'], t['milling'])}){off}"
    )
