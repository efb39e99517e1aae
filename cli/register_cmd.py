"""`lmaps register MAP --to VOLUME -o REG.h5`: the CLI side of :func:`lmaps.workflow.register.register`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register_command(
    map_file: Annotated[Path, typer.Argument(help="Map file (HDF5 from lmaps build).")],
    to: Annotated[
        Path,
        typer.Option(
            help="Label volume: an lmaps volume, map or truth file, or a 3D Slicer .nrrd / .seg.nrrd (its LPS frame)."
        ),
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Registration file to write (HDF5).")],
    view: Annotated[
        str, typer.Option(help="Map view: ptm (before destruction), tfm, or votes (the reading votes).")
    ] = "ptm",
    labels: Annotated[str, typer.Option(help="Labels whose boundaries are aligned, comma-separated.")] = "bone,dura",
    init: Annotated[
        str | None,
        typer.Option(help="Initial transform: 16 numbers (4x4 row by row) or a .npy / text / registration file."),
    ] = None,
    volume: Annotated[str | None, typer.Option(help="Volume of an lmaps file (default: initial).")] = None,
    max_pair: Annotated[float, typer.Option(help="Pairs of boundary points farther apart are dropped (mm).")] = 3.0,
    cluster: Annotated[
        float,
        typer.Option(help="Residuals within cubes of this size count as one measurement in the uncertainty (mm)."),
    ] = 5.0,
    probe: Annotated[
        float,
        typer.Option(
            help="A direction the fit, moved this far along it and re-paired, is not pulled back from "
            "(3 spreads of the noise) is reported unconstrained (mm; 0: eigenvalues only)."
        ),
    ] = 1.0,
    bias_mm: Annotated[
        float | None,
        typer.Option(
            "--bias-mm",
            help="How far the map's surfaces may lie off the true ones, in the uncertainty (mm; default: the "
            "active shape's reach beyond the tool plus half a voxel, from the map; 0: the noise alone).",
        ),
    ] = None,
    method: Annotated[
        str,
        typer.Option(help="Registration method: icp (the only one; SimpleITK was compared and not kept, "
                          "docs/registration.md)."),
    ] = "icp",
    json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Register the map rigidly to a label volume (point-to-plane ICP on label boundaries). See docs/registration.md."""
    from lmaps.cli._common import emit_json
    from lmaps.workflow.register import RegisterOptions, register

    names = tuple(x.strip() for x in labels.split(",") if x.strip())
    r = register(
        RegisterOptions(
            map=map_file,
            to=to,
            output=output,
            view=view,
            labels=names,
            init=init,
            volume=volume,
            max_pair=max_pair,
            cluster=cluster,
            probe=probe,
            bias_mm=bias_mm,
            method=method,
        )
    )
    if json:
        emit_json(r.to_json())
        return
    t, rot = r.translation_mm, r.rotation_deg
    free = f"; not pinned down by the boundaries: {', '.join(r.unconstrained)}" if r.unconstrained else ""
    agree = "–" if r.agreement is None else f"{100 * r.agreement:.1f} %"
    typer.echo(
        f"{r.output}: translation [{t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}] mm, rotation [{rot[0]:.3f}, {rot[1]:.3f}, "
        f"{rot[2]:.3f}] deg; RMS {r.rms_mm:.3f} mm over {r.pairs} pairs; agreement {agree}{free}"
    )


def register(app: typer.Typer) -> None:
    app.command("register")(register_command)
