"""`lmaps calibrate ...`: pivot calibration of the tool tip, repeatability, tool files."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from lmaps.cli._common import emit_json, parse_vector, sub_app

if TYPE_CHECKING:
    from lmaps.calibration.pivot import PivotCalibration

app = sub_app("Calibrate the tool: pivot calibration of the tip offset, repeatability.")

SessionArg = Annotated[
    Path, typer.Argument(exists=True, dir_okay=False, help="Session HDF5 (from ingest).")
]


def _vec(v: Any) -> list[float]:
    return [float(x) for x in v]


def pivot_report(cal: PivotCalibration) -> dict[str, Any]:
    """The JSON document of a pivot calibration (the interface scripts rely on)."""
    out: dict[str, Any] = {
        "tip_offset_mm": _vec(cal.tip_offset_mm),
        "pivot_mm": _vec(cal.pivot_mm),
        "rms_mm": cal.rms_mm,
        "max_residual_mm": cal.max_residual_mm,
        "poses_used": cal.poses_used,
        "poses_total": int(cal.used.size),
        "rejected": [int(i) for i in cal.rejected],
        "rejection_threshold_mm": cal.threshold_mm if cal.threshold_mm != float("inf") else None,
        "sigma_mm": cal.sigma_mm,
        "tip_offset_std_mm": _vec(cal.tip_offset_std_mm),
        "pivot_std_mm": _vec(cal.pivot_std_mm),
        "uncertainty": "bootstrap" if cal.bootstrap_std_mm is not None else "covariance",
        "rotation_span_deg": cal.spread.span_deg,
        "second_axis_span_deg": cal.spread.second_axis_deg,
        "flange_frame": cal.flange_frame,
        "base_frame": cal.base_frame,
    }
    if cal.blueprint is not None:
        out.update(
            blueprint_offset_mm=_vec(cal.blueprint.blueprint_mm),
            blueprint_correction_mm=_vec(cal.blueprint.correction_mm),
            improvement_mm=cal.blueprint.improvement_mm,
            blueprint_rms_mm=cal.blueprint.blueprint_rms_mm,
        )
    return out


def check_output_folders(**paths: Path | None) -> None:
    """Refuse, before any work, an output (option name -> path) whose folder does not exist,
    so that a late failure never leaves one output written and another missing."""
    from lmaps.errors import FormatError

    for option, path in paths.items():
        if path is None:
            continue
        folder = path.parent
        if not folder.is_dir():
            what = "is not a folder" if folder.exists() else "does not exist"
            raise FormatError(f"--{option.replace('_', '-')} {path}: the folder {folder} {what}")
        if path.is_dir():
            raise FormatError(f"--{option.replace('_', '-')} {path}: is a folder, expected a file")


def _fmt(v: Any) -> str:
    return "[" + ", ".join(f"{float(x):.4f}" for x in v) + "]"


@app.command("pivot")
def pivot(
    session: SessionArg,
    blueprint: Annotated[
        str | None, typer.Option("--blueprint", help="Blueprint tip offset X,Y,Z in mm "
                                 "(flange frame), to compare with.")
    ] = None,
    output: Annotated[
        Path | None, typer.Option("-o", "--output", dir_okay=False, help="Write the tool file.")
    ] = None,
    name: Annotated[str, typer.Option(help="Tool name stored in the tool file.")] = "tool",
    robust: Annotated[
        bool, typer.Option("--robust/--no-robust", help="Reject outlier poses.")
    ] = True,
    reject_sigma: Annotated[
        float, typer.Option(min=0.1, help="Rejection threshold, robust standard deviations.")
    ] = 4.5,
    min_poses: Annotated[int, typer.Option(min=3, help="Fewest poses accepted.")] = 6,
    min_rotation_deg: Annotated[
        float, typer.Option(min=0.0, help="Least rotation from the mean orientation, deg.")
    ] = 10.0,
    min_second_axis_deg: Annotated[
        float, typer.Option(min=0.0, help="Least rotation about a second axis, deg.")
    ] = 5.0,
    bootstrap: Annotated[
        int, typer.Option(min=0, help="Bootstrap resamples for the uncertainty (0: covariance).")
    ] = 0,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the robust start and bootstrap.")] = 0,
    label: Annotated[
        str | None, typer.Option("--label", help="Use only the poses recorded while the "
                                 "session's label topic holds this label.")
    ] = None,
    plot: Annotated[
        Path | None, typer.Option("--plot", dir_okay=False, help="PNG of residuals per pose.")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Pivot calibration: tip offset (flange frame) and pivot point (base frame).

    Pose indices in the report (rejected poses) count the poses used as input, i.e. after
    the --label selection.
    """
    from lmaps.calibration.pivot import PivotCalibration
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.tool_file import write_tool

    bp = parse_vector(blueprint, 3, "--blueprint") if blueprint is not None else None
    check_output_folders(output=output, plot=plot)
    sess = read_session(session)
    poses = sess.require("pose", session)
    if label is not None:
        poses = _select_label(poses, sess.require("labels", session), label)
    cal = PivotCalibration.from_poses(
        poses, robust=robust, reject_sigma=reject_sigma, min_poses=min_poses,
        min_rotation_deg=min_rotation_deg, min_second_axis_deg=min_second_axis_deg,
        blueprint_mm=bp, bootstrap=bootstrap, seed=seed,
    )
    if plot is not None:  # before the result file: a failing plot leaves no result
        from lmaps.formats.calibration_plots import pivot_residuals_png

        pivot_residuals_png(cal, plot)
    if output is not None:
        params = {"blueprint_mm": bp, "robust": robust, "reject_sigma": reject_sigma,
                  "min_poses": min_poses, "min_rotation_deg": min_rotation_deg,
                  "min_second_axis_deg": min_second_axis_deg, "bootstrap": bootstrap,
                  "seed": seed, "label": label}
        write_tool(output, cal.tool(name=name), Provenance.capture(params, [session]), cal)
    report = pivot_report(cal)
    if output is not None:
        report["tool_file"] = str(output)
    if json_out:
        emit_json(report)
        return
    typer.echo(f"tip offset  {_fmt(cal.tip_offset_mm)} mm ({cal.flange_frame} frame), "
               f"std {_fmt(cal.tip_offset_std_mm)}")
    typer.echo(f"pivot       {_fmt(cal.pivot_mm)} mm ({cal.base_frame} frame)")
    typer.echo(f"rms         {cal.rms_mm:.4f} mm over {cal.poses_used} of {cal.used.size} poses "
               f"(max {cal.max_residual_mm:.4f} mm)")
    if cal.rejected.size:
        shown = ", ".join(str(i) for i in cal.rejected[:20])
        more = " ..." if cal.rejected.size > 20 else ""
        typer.echo(f"rejected    {cal.rejected.size} poses: {shown}{more}")
    if cal.blueprint is not None:
        typer.echo(f"blueprint   {_fmt(cal.blueprint.blueprint_mm)} mm: improvement "
                   f"{cal.blueprint.improvement_mm:.4f} mm (blueprint rms "
                   f"{cal.blueprint.blueprint_rms_mm:.4f} mm)")
    if output is not None:
        typer.echo(f"wrote       {output}")


def _select_label(poses: Any, labels: Any, label: str) -> Any:
    """The poses recorded while ``labels`` holds ``label``."""
    from lmaps.calibration.contact import label_segments, segment_index
    from lmaps.types import PoseLog

    end = int(poses.t_ns[-1]) + 1 if poses.t_ns.size else 0
    segs = label_segments(labels.t_ns, labels.codes, labels.names, label, end)
    keep = segment_index(poses.t_ns, segs) >= 0
    return PoseLog(poses.t_ns[keep], poses.position[keep], poses.orientation[keep],
                   frame_id=poses.frame_id, child_frame_id=poses.child_frame_id)


@app.command("repeatability")
def repeatability(
    inputs: Annotated[
        list[Path], typer.Argument(exists=True, dir_okay=False,
                                   help="Sessions (calibrated with the defaults) or tool files, "
                                   "in calibration order.")
    ],
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Repeatability of the tip offset over repeated calibrations."""
    from lmaps.calibration.pivot import (
        PivotCalibration,
        PivotRepeatability,
        check_same_flange_frame,
    )
    from lmaps.formats._hdf5 import FORMAT_ATTR, open_h5
    from lmaps.formats.session import read_session
    from lmaps.formats.tool_file import read_tool

    offsets, frames = [], []
    for path in inputs:
        with open_h5(path) as f:
            kind = f.attrs.get(FORMAT_ATTR)
        kind = kind.decode() if isinstance(kind, bytes) else kind
        if kind == "tool":
            tool = read_tool(path)
            offsets.append(tool.tip_offset_mm)
            frames.append((str(path), tool.flange_frame))
        else:
            poses = read_session(path).require("pose", path)
            frames.append((str(path), poses.child_frame_id))
            check_same_flange_frame(frames)  # before calibrating the next session
            offsets.append(PivotCalibration.from_poses(poses).tip_offset_mm)
    rep = PivotRepeatability.from_offsets(offsets, frames)
    report = {
        "inputs": [str(p) for p in inputs],
        "tip_offsets_mm": rep.offsets_mm.tolist(),
        "mean_mm": _vec(rep.mean_mm),
        "std_mm": _vec(rep.std_mm),
        "max_deviation_mm": rep.max_deviation_mm,
        "changes_mm": _vec(rep.changes_mm),
        "max_change_mm": rep.max_change_mm,
    }
    if json_out:
        emit_json(report)
        return
    for path, off in zip(inputs, rep.offsets_mm, strict=True):
        typer.echo(f"{_fmt(off)} mm  {path}")
    typer.echo(f"mean {_fmt(rep.mean_mm)} mm, std {_fmt(rep.std_mm)} mm")
    typer.echo(f"max deviation from mean {rep.max_deviation_mm:.4f} mm, "
               f"largest change between runs {rep.max_change_mm:.4f} mm")


@app.command("show")
def show(
    tool_file: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Tool file.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print as JSON.")] = False,
) -> None:
    """Show a tool file."""
    from lmaps.formats.tool_file import read_tool_file

    tf = read_tool_file(tool_file)
    report: dict[str, Any] = {
        "name": tf.tool.name,
        "tip_offset_mm": _vec(tf.tool.tip_offset_mm),
        "flange_frame": tf.tool.flange_frame,
        "base_frame": tf.tool.base_frame,
        "command_line": tf.provenance.command_line,
        "lmaps_version": tf.provenance.lmaps_version,
    }
    if tf.calibration is not None:
        report["pivot"] = pivot_report(tf.calibration)
    if json_out:
        emit_json(report)
        return
    typer.echo(f"tool {tf.tool.name}: tip offset {_fmt(tf.tool.tip_offset_mm)} mm in "
               f"{tf.tool.flange_frame!r}")
    if tf.calibration is not None:
        typer.echo(f"pivot calibration: rms {tf.calibration.rms_mm:.4f} mm over "
                   f"{tf.calibration.poses_used} poses")
    typer.echo(f"made by: {tf.provenance.command_line} (lmaps {tf.provenance.lmaps_version})")
