"""`lmaps compliance ...`: estimate the tool's compliance and correct tip positions.

Each command parses its arguments, calls one step of :mod:`lmaps.workflow.compliance` and
prints the result (text, or ``--json``).
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import emit_json, sub_app

app = sub_app("Estimate tool compliance (deflection under load) and correct poses.")


class ModelChoice(str, Enum):
    diagonal = "diagonal"
    full = "full"


def _fmt(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(x):.5f}" for x in v) + "]"


@app.command("estimate")
def estimate(
    session: Annotated[
        Path, typer.Argument(exists=True, dir_okay=False,
                             help="Session HDF5 with force and (commanded) pose streams.")
    ],
    output: Annotated[
        Path | None, typer.Option("-o", "--output", dir_okay=False,
                                  help="Write the compliance file.")
    ] = None,
    tool: Annotated[
        Path | None, typer.Option("--tool", exists=True, dir_okay=False,
                                  help="Tool file (tip offset); default: flange origin.")
    ] = None,
    model: Annotated[
        ModelChoice, typer.Option(help="Per-axis (diagonal) or full 3x3 compliance.")
    ] = ModelChoice.diagonal,
    f_max: Annotated[
        float, typer.Option("--f-max", min=0.0, help="Use samples until |F| exceeds this (N).")
    ] = 30.0,
    contact_threshold: Annotated[
        float | None, typer.Option("--contact-threshold", min=0.0,
                                   help="|F| that starts a contact (N); default from the "
                                   "noise floor.")
    ] = None,
    release_threshold: Annotated[
        float | None, typer.Option("--release-threshold", min=0.0,
                                   help="|F| that ends a contact (N); default half the "
                                   "contact threshold.")
    ] = None,
    label: Annotated[
        str | None, typer.Option("--label", help="Only detect contacts while the session's "
                                 "label topic holds this label (one approach per run).")
    ] = None,
    min_samples: Annotated[
        int, typer.Option(min=2, help="Fewest samples below f_max per approach.")
    ] = 5,
    min_r2: Annotated[
        float, typer.Option("--min-r2", max=1.0,
                            help="Refuse the fit (exit 4) when the R² of the deflection on a "
                            "loaded tool axis is below this (0: accept any fit).")
    ] = 0.9,
    plot: Annotated[
        Path | None, typer.Option("--plot", dir_okay=False,
                                  help="PNG of deflection against force per axis.")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Fit the compliance (mm/N) from approaches to a rigid obstacle."""
    from lmaps.workflow.compliance import ComplianceOptions, estimate_compliance

    options = ComplianceOptions(
        session=session,
        output=output,
        tool=tool,
        model=model.value,
        f_max=f_max,
        contact_threshold=contact_threshold,
        release_threshold=release_threshold,
        label=label,
        min_samples=min_samples,
        min_r2=min_r2,
        plot=plot,
    )
    r = estimate_compliance(options)
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"compliance  {_fmt(r.compliance_mm_per_n)} mm/N (tool x, y, z; {r.model})")
    typer.echo(f"r2          {_fmt([float('nan') if v is None else v for v in r.r2])}")
    if r.offdiag_ratio_max is not None:
        typer.echo(f"independence: largest off-diagonal term {r.offdiag_ratio_max:.3f} of the diagonal")
    typer.echo(f"error       before {r.error_before_mm:.3f} mm, after "
               f"{r.error_after_mm:.3f} mm (max over {r.samples_used} samples)")
    typer.echo(f"approaches  {r.approaches_used} used of {r.approaches_found} "
               f"(contact at |F| > {r.contact_threshold_n:.3g} N)")
    if r.compliance_file is not None:
        typer.echo(f"wrote       {r.compliance_file}")


@app.command("apply")
def apply(
    session: Annotated[
        Path, typer.Argument(exists=True, dir_okay=False,
                             help="Session with force and pose streams.")
    ],
    compliance: Annotated[
        Path, typer.Option("--compliance", "-c", exists=True, dir_okay=False,
                           help="Compliance file.")
    ],
    output: Annotated[
        Path, typer.Option("-o", "--output", dir_okay=False,
                           help="Session with deflection-corrected poses.")
    ],
    json_out: Annotated[bool, typer.Option("--json", help="Print a summary as JSON.")] = False,
) -> None:
    """Correct a session's poses for the deflection under the recorded forces."""
    from lmaps.workflow.compliance import ApplyComplianceOptions, apply_compliance

    r = apply_compliance(ApplyComplianceOptions(session=session, compliance=compliance, output=output))
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"corrected {r.poses} poses: max {r.max_correction_mm:.3f} mm, "
               f"mean {r.mean_correction_mm:.3f} mm; wrote {r.output}")
    if r.poses_outside_force_range:
        typer.echo(f"note: {r.poses_outside_force_range} poses lie outside the force log's time "
                   "range; their force is held at the nearest end", err=True)


@app.command("show")
def show(
    compliance_file: Annotated[
        Path, typer.Argument(exists=True, dir_okay=False, help="Compliance file.")
    ],
    json_out: Annotated[bool, typer.Option("--json", help="Print as JSON.")] = False,
) -> None:
    """Show a compliance file."""
    from lmaps.workflow.compliance import ShowComplianceOptions, show_compliance

    r = show_compliance(ShowComplianceOptions(compliance_file=compliance_file))
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"compliance {_fmt(r.compliance_mm_per_n)} mm/N ({r.model})")
    typer.echo(f"made by: {r.command_line}")
