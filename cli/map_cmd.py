"""`lmaps map ...`: inspect, query and view map files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from lmaps.cli._common import emit_json, parse_vector, sub_app

app = sub_app("Inspect, query and view map files.")

MapArg = Annotated[Path, typer.Argument(help="An lmaps map file (HDF5).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]


def map_summary(mf: Any) -> dict[str, Any]:
    """The numbers `map info` reports (also used by reports)."""
    import numpy as np

    from lmaps.mapping.histories import BYTES_PER_RUN
    from lmaps.mapping.views import project

    m = mf.map
    h = m.histories()
    known = h.known()
    per_voxel = np.bincount(h.voxel, minlength=m.grid.n_voxels)[known]
    views = {}
    for view in ("first", "ptm", "tfm"):
        counts = np.bincount(project(h, view), minlength=len(m.labels))
        views[view] = {name: int(c) for name, c in zip(m.labels.names, counts, strict=True)}
    return {
        "grid": {
            "origin_mm": list(m.grid.origin_mm),
            "voxel_mm": m.grid.voxel_mm,
            "shape": list(m.grid.shape),
            "voxels": m.grid.n_voxels,
        },
        "labels": [
            {"code": i, "name": n, "rank": r}
            for i, (n, r) in enumerate(zip(m.labels.names, m.labels.ranks, strict=True))
        ],
        "settings": {
            "level": m.settings.level,
            "directional": m.settings.directional,
            "no_refill": m.settings.no_refill,
            "tool_diameter_mm": m.settings.shapes.tool_diameter_mm,
            "active_diameter_mm": m.settings.shapes.active_diameter_mm,
            "subvoxel": m.settings.shapes.subvoxel,
        },
        "voxels_known": int(known.sum()),
        "runs": h.n_runs,
        "runs_per_known_voxel": {
            "mean": float(per_voxel.mean()) if per_voxel.size else 0.0,
            "max": int(per_voxel.max()) if per_voxel.size else 0,
        },
        "history_bytes": h.n_runs * BYTES_PER_RUN,
        "time_s": {
            "first": float(h.t_first.min()) if h.n_runs else None,
            "last": float(h.t_last.max()) if h.n_runs else None,
        },
        "views": views,
        "insert_report": {k: getattr(m.report, k) for k in m.report.__dataclass_fields__},
        "volumes": sorted(mf.volumes),
        "provenance": {
            "lmaps_version": mf.provenance.lmaps_version,
            "command_line": mf.provenance.command_line,
        },
    }


@app.command("info")
def info(path: MapArg, json: JsonOpt = False) -> None:
    """Grid, label counts per view, history statistics."""
    from lmaps.formats.map_file import read_map

    s = map_summary(read_map(path))
    if json:
        emit_json(s)
        return
    g = s["grid"]
    typer.echo(f"map {path}")
    typer.echo(
        f"  grid      origin {g['origin_mm']} mm, voxel {g['voxel_mm']} mm, "
        f"shape {g['shape']} ({g['voxels']} voxels)"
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
        float | None, typer.Option("--time", help="Time t (s) for mode 'at'; default: the map's last entry.")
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
    import numpy as np

    from lmaps.errors import InputError
    from lmaps.formats.map_file import read_map
    from lmaps.mapping.query import FUSIONS, query_many, stamp_for_query

    if fusion not in FUSIONS:
        raise InputError(f"unknown fusion {fusion!r}; use one of {', '.join(FUSIONS)}")
    m = read_map(path).map
    p = np.array([parse_vector(at, 3, "--at")])
    d = None if direction is None else np.array([parse_vector(direction, 3, "--direction")])
    if not np.all(np.isfinite(p)) or (d is not None and not np.all(np.isfinite(d))):
        raise InputError("--at and --direction must be finite numbers")
    if d is not None and not np.linalg.norm(d) > 0:
        raise InputError("--direction must not be zero; leave it out to query the whole tool shape")
    if time is not None and not np.isfinite(time):
        raise InputError(f"--time must be a finite number of seconds, got {time}")
    t = (m.t_last if np.isfinite(m.t_last) else 0.0) if time is None else time
    code = int(query_many(m, [t], p, d, mode=mode, fusion=fusion)[0])
    st = stamp_for_query(m, p, d)
    if st.voxel.size == 0:
        raise InputError(f"--at {at}: the tool there lies wholly outside the map's grid (origin "
                         f"{list(m.grid.origin_mm)} mm, extent {m.grid.extent_mm.tolist()} mm)")
    out = {
        "label": m.labels.names[code],
        "code": code,
        "time_s": t,
        "mode": mode,
        "fusion": fusion,
        "shape": "active" if d is not None else "tool",
        "voxels": int(st.voxel.size),
        "clipped": int(st.clipped.sum()),
    }
    if json:
        emit_json(out)
    else:
        typer.echo(
            f"{out['label']}  ({out['voxels']} voxels of the {out['shape']} shape, "
            f"{mode} t={t:g} s, {fusion})"
        )


@app.command("view")
def view_cmd(
    path: MapArg,
    view: Annotated[str, typer.Option("--view", help="ptm, tfm, first or at.")] = "tfm",
    time: Annotated[float | None, typer.Option("--time", help="Time (s) for --view at.")] = None,
    out: Annotated[Path, typer.Option("-o", "--output", help="Volume file to write (HDF5).")] = Path(
        "view.h5"
    ),
) -> None:
    """Write a dense label volume of one temporal projection."""
    from lmaps.formats.map_file import read_map, write_volume
    from lmaps.formats.provenance import Provenance
    from lmaps.mapping.views import project

    m = read_map(path).map
    vol = project(m.histories(), view, time).reshape(m.grid.shape)
    write_volume(
        out, m.grid, m.labels, {view: vol}, Provenance.capture({"view": view, "time_s": time}, [path])
    )
    typer.echo(str(out))
