"""`lmaps compliance ...`: estimate the tool's compliance and correct tip positions."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from lmaps.cli._common import emit_json, sub_app

if TYPE_CHECKING:
    from lmaps.calibration.compliance import ComplianceEstimate

app = sub_app("Estimate tool compliance (deflection under load) and correct poses.")


class ModelChoice(str, Enum):
    diagonal = "diagonal"
    full = "full"


def _vec(v: Any) -> list[float]:
    return [float(x) for x in v]


def _fmt(v: Any) -> str:
    return "[" + ", ".join(f"{float(x):.5f}" for x in v) + "]"


def estimate_report(est: ComplianceEstimate) -> dict[str, Any]:
    """The JSON document of a compliance estimate (the interface scripts rely on)."""
    import numpy as np

    m = est.compliance.matrix_mm_per_n
    ratio = est.offdiag_ratio
    cv = est.error_after_cv_mm
    return {
        "model": est.compliance.model,
        "compliance_mm_per_n": _vec(np.diag(m)),
        "matrix_mm_per_n": m.tolist(),
        "std_mm_per_n": est.std_mm_per_n.tolist(),
        "r2": [None if not np.isfinite(v) else float(v) for v in est.r2],
        "residual_rms_mm": _vec(est.residual_rms_mm),
        "nonlinearity": [None if not np.isfinite(v) else float(v) for v in est.nonlinearity],
        "full_matrix_mm_per_n": (None if est.full_matrix_mm_per_n is None
                                 else est.full_matrix_mm_per_n.tolist()),
        "offdiag_ratio_max": None if ratio is None else float(ratio.max()),
        "error_before_mm": float(est.error_before_mm.max()),
        "error_after_mm": float(est.error_after_mm.max()),
        "error_before_rms_mm": float(np.sqrt(np.mean(est.error_before_mm**2))),
        "error_after_rms_mm": float(np.sqrt(np.mean(est.error_after_mm**2))),
        "error_after_cv_mm": None if cv is None else float(cv.max()),
        "approaches_found": est.approaches.count,
        "approaches_used": int(est.used_approaches.sum()),
        "samples_used": est.samples_used,
        "contact_t_ns": [int(t) for t in est.contact_t_ns],
        "noise_floor_n": est.approaches.noise_floor_n,
        "contact_threshold_n": est.approaches.contact_threshold_n,
        "release_threshold_n": est.approaches.release_threshold_n,
        "f_max_n": est.approaches.f_max_n,
        "force_frame": "tool (sensor axes taken as flange axes)",
    }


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
    import math

    from lmaps.calibration.compliance import ComplianceEstimate
    from lmaps.calibration.contact import label_segments
    from lmaps.cli.calibrate_cmd import check_output_folders
    from lmaps.errors import InputError
    from lmaps.formats.compliance_file import write_compliance
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.tool_file import read_tool

    if not math.isfinite(min_r2):
        raise InputError(f"--min-r2 must be a finite number, got {min_r2}")
    check_output_folders(output=output, plot=plot)
    sess = read_session(session)
    force = sess.require("force", session)
    poses = sess.require("pose", session)
    segments = None
    if label is not None:
        labels = sess.require("labels", session)
        end = int(max(force.t_ns[-1], poses.t_ns[-1])) + 1 if force.t_ns.size else 0
        segments = label_segments(labels.t_ns, labels.codes, labels.names, label, end)
    tool_model = read_tool(tool) if tool is not None else None
    est = ComplianceEstimate.from_logs(
        force, poses, tool=tool_model, model=model.value, f_max_n=f_max,
        contact_threshold_n=contact_threshold, release_threshold_n=release_threshold,
        segments_ns=segments, min_samples=min_samples, min_r2=min_r2,
    )
    if plot is not None:  # before the result file: a failing plot leaves no result
        from lmaps.formats.calibration_plots import compliance_fit_png

        compliance_fit_png(est, plot)
    if output is not None:
        params = {"model": model.value, "f_max_n": f_max, "contact_threshold_n": contact_threshold,
                  "release_threshold_n": release_threshold, "label": label,
                  "min_samples": min_samples, "min_r2": min_r2,
                  "tool": str(tool) if tool else None}
        inputs = [session, *([tool] if tool is not None else [])]
        write_compliance(output, est.compliance, Provenance.capture(params, inputs), est)
    report = estimate_report(est)
    if output is not None:
        report["compliance_file"] = str(output)
    if json_out:
        emit_json(report)
        return
    typer.echo(f"compliance  {_fmt(report['compliance_mm_per_n'])} mm/N (tool x, y, z; "
               f"{est.compliance.model})")
    typer.echo(f"r2          {_fmt(est.r2)}")
    ratio = report["offdiag_ratio_max"]
    if ratio is not None:
        typer.echo(f"independence: largest off-diagonal term {ratio:.3f} of the diagonal")
    typer.echo(f"error       before {report['error_before_mm']:.3f} mm, after "
               f"{report['error_after_mm']:.3f} mm (max over {est.samples_used} samples)")
    typer.echo(f"approaches  {report['approaches_used']} used of {est.approaches.count} "
               f"(contact at |F| > {est.approaches.contact_threshold_n:.3g} N)")
    if output is not None:
        typer.echo(f"wrote       {output}")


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
    import dataclasses

    import numpy as np

    from lmaps.calibration.compliance import correct_pose_log
    from lmaps.formats.compliance_file import read_compliance
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session, write_session

    sess = read_session(session)
    force = sess.require("force", session)
    poses = sess.require("pose", session)
    comp = read_compliance(compliance)
    corrected = correct_pose_log(poses, force, comp)
    shift = np.linalg.norm(corrected.position - poses.position, axis=1)
    outside = int(np.sum((poses.t_ns < force.t_ns[0]) | (poses.t_ns > force.t_ns[-1]))) \
        if force.t_ns.size else int(poses.t_ns.size)
    sources = dict(sess.sources)
    sources["pose"] = (f"{sources.get('pose', '')} (deflection-corrected with "
                       f"{compliance.name})").strip()
    out = dataclasses.replace(sess, pose=corrected, sources=tuple(sources.items()))
    write_session(output, out, Provenance.capture({"compliance": str(compliance)},
                                                  [session, compliance]))
    report = {
        "poses": int(poses.t_ns.size),
        "max_correction_mm": float(shift.max()) if shift.size else 0.0,
        "mean_correction_mm": float(shift.mean()) if shift.size else 0.0,
        "poses_outside_force_range": outside,
        "output": str(output),
    }
    if json_out:
        emit_json(report)
        return
    typer.echo(f"corrected {report['poses']} poses: max {report['max_correction_mm']:.3f} mm, "
               f"mean {report['mean_correction_mm']:.3f} mm; wrote {output}")
    if outside:
        typer.echo(f"note: {outside} poses lie outside the force log's time range; their "
                   "force is held at the nearest end", err=True)


@app.command("show")
def show(
    compliance_file: Annotated[
        Path, typer.Argument(exists=True, dir_okay=False, help="Compliance file.")
    ],
    json_out: Annotated[bool, typer.Option("--json", help="Print as JSON.")] = False,
) -> None:
    """Show a compliance file."""
    from lmaps.formats.compliance_file import read_compliance_file

    cf = read_compliance_file(compliance_file)
    report: dict[str, Any] = {
        "model": cf.compliance.model,
        "compliance_mm_per_n": _vec(cf.compliance.per_axis_mm_per_n),
        "matrix_mm_per_n": cf.compliance.matrix_mm_per_n.tolist(),
        "command_line": cf.provenance.command_line,
    }
    if cf.estimate is not None:
        report["fit"] = estimate_report(cf.estimate)
    if json_out:
        emit_json(report)
        return
    typer.echo(f"compliance {_fmt(report['compliance_mm_per_n'])} mm/N ({cf.compliance.model})")
    typer.echo(f"made by: {cf.provenance.command_line}")
