"""The calibration steps: pivot calibration of the tool tip, its repeatability, tool files.

``calibrate_pivot`` (``lmaps calibrate pivot``), ``calibrate_repeatability``
(``lmaps calibrate repeatability``) and ``show_tool`` (``lmaps calibrate show``). Lengths in
mm, angles in degrees. Sessions are read for their poses only (and labels with
``label``), so a session whose audio is damaged or absent still calibrates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from lmaps.errors import FormatError, InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, omit_none, step_scope

if TYPE_CHECKING:
    from lmaps.calibration.pivot import PivotCalibration
    from lmaps.types import LabelLog, PoseLog

__all__ = [
    "PivotOptions",
    "PivotResult",
    "RepeatabilityOptions",
    "RepeatabilityResult",
    "ShowToolOptions",
    "ToolInfo",
    "calibrate_pivot",
    "calibrate_repeatability",
    "check_output_folders",
    "show_tool",
]

Vec3 = tuple[float, float, float]


def _vec3(v: Any) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def check_output_folders(**paths: Path | None) -> None:
    """Refuse, before any work, an output (option name -> path) whose folder does not exist,
    so that a late failure never leaves one output written and another missing."""
    for option, path in paths.items():
        if path is None:
            continue
        folder = path.parent
        if not folder.is_dir():
            what = "is not a folder" if folder.exists() else "does not exist"
            raise FormatError(f"--{option.replace('_', '-')} {path}: the folder {folder} {what}")
        if path.is_dir():
            raise FormatError(f"--{option.replace('_', '-')} {path}: is a folder, expected a file")


def check_input_files(what: str, *paths: Path | None) -> None:
    """Refuse a missing input file (what the CLI's ``exists=True`` refuses) for callers
    that build the options themselves."""
    for path in paths:
        if path is None:
            continue
        if not path.exists():
            raise InputError(f"{path}: no such {what} file")
        if path.is_dir():
            raise InputError(f"{path}: is a folder, expected a {what} file")


@dataclass(frozen=True)
class PivotOptions(StepOptions):
    """Options of :func:`calibrate_pivot` (``lmaps calibrate pivot``).

    blueprint : the tip offset (mm, flange frame) from the drawing, to compare with;
    label : use only the poses recorded while the session's label topic holds it.
    """

    command: ClassVar[tuple[str, ...]] = ("calibrate", "pivot")

    session: Path = arg(positional=True)
    blueprint: Vec3 | None = arg(None)
    output: Path | None = arg(None, flag="-o")
    name: str = arg("tool")
    robust: bool = arg(True)
    reject_sigma: float = arg(4.5)
    min_poses: int = arg(6)
    min_rotation_deg: float = arg(10.0)
    min_second_axis_deg: float = arg(5.0)
    bootstrap: int = arg(0)
    seed: int = arg(0)
    label: str | None = arg(None)
    plot: Path | None = arg(None)

    def check(self) -> None:
        """Refuse options that cannot be used, before reading anything (the CLI's limits)."""
        if self.blueprint is not None and (
            len(self.blueprint) != 3 or not all(math.isfinite(x) for x in self.blueprint)
        ):
            raise InputError(f"--blueprint must be 3 finite numbers (mm), got {list(self.blueprint)}")
        if not (math.isfinite(self.reject_sigma) and self.reject_sigma >= 0.1):
            raise InputError(f"--reject-sigma must be a number >= 0.1, got {self.reject_sigma}")
        if self.min_poses < 3:
            raise InputError(f"--min-poses must be at least 3, got {self.min_poses}")
        for flag, deg in (
            ("--min-rotation-deg", self.min_rotation_deg),
            ("--min-second-axis-deg", self.min_second_axis_deg),
        ):
            if not (math.isfinite(deg) and deg >= 0):
                raise InputError(f"{flag} must be a non-negative number of degrees, got {deg}")
        for flag, n in (("--bootstrap", self.bootstrap), ("--seed", self.seed)):
            if n < 0:
                raise InputError(f"{flag} must be a non-negative integer, got {n}")
        check_input_files("session", self.session)
        check_output_folders(output=self.output, plot=self.plot)


@dataclass(frozen=True)
class PivotResult(StepResult):
    """What ``lmaps calibrate pivot --json`` prints. Lengths in mm, angles in degrees.

    The ``blueprint_*`` and ``improvement_mm`` keys appear only with a blueprint, and
    ``tool_file`` only when one was written. ``calibration`` (the full fit) is for Python
    callers only.
    """

    tip_offset_mm: Vec3
    pivot_mm: Vec3
    rms_mm: float
    max_residual_mm: float
    poses_used: int
    poses_total: int
    rejected: tuple[int, ...]
    rejection_threshold_mm: float | None
    sigma_mm: float
    tip_offset_std_mm: Vec3
    pivot_std_mm: Vec3
    uncertainty: str
    rotation_span_deg: float
    second_axis_span_deg: float
    flange_frame: str
    base_frame: str
    blueprint_offset_mm: Vec3 | None = omit_none()
    blueprint_correction_mm: Vec3 | None = omit_none()
    improvement_mm: float | None = omit_none()
    blueprint_rms_mm: float | None = omit_none()
    tool_file: Path | None = omit_none()
    plot: Path | None = internal(None)
    calibration: PivotCalibration | None = internal(None)

    @classmethod
    def of(
        cls, cal: PivotCalibration, tool_file: Path | None = None, plot: Path | None = None
    ) -> PivotResult:
        """The result record of a pivot calibration (also the ``pivot`` part of a tool file)."""
        bp = cal.blueprint
        return cls(
            tip_offset_mm=_vec3(cal.tip_offset_mm),
            pivot_mm=_vec3(cal.pivot_mm),
            rms_mm=float(cal.rms_mm),
            max_residual_mm=float(cal.max_residual_mm),
            poses_used=int(cal.poses_used),
            poses_total=int(cal.used.size),
            rejected=tuple(int(i) for i in cal.rejected),
            rejection_threshold_mm=float(cal.threshold_mm) if cal.threshold_mm != float("inf") else None,
            sigma_mm=float(cal.sigma_mm),
            tip_offset_std_mm=_vec3(cal.tip_offset_std_mm),
            pivot_std_mm=_vec3(cal.pivot_std_mm),
            uncertainty="bootstrap" if cal.bootstrap_std_mm is not None else "covariance",
            rotation_span_deg=float(cal.spread.span_deg),
            second_axis_span_deg=float(cal.spread.second_axis_deg),
            flange_frame=cal.flange_frame,
            base_frame=cal.base_frame,
            blueprint_offset_mm=None if bp is None else _vec3(bp.blueprint_mm),
            blueprint_correction_mm=None if bp is None else _vec3(bp.correction_mm),
            improvement_mm=None if bp is None else float(bp.improvement_mm),
            blueprint_rms_mm=None if bp is None else float(bp.blueprint_rms_mm),
            tool_file=tool_file,
            plot=plot,
            calibration=cal,
        )


def calibrate_pivot(options: PivotOptions, reporter: Reporter = NO_REPORT) -> PivotResult:
    """Pivot calibration: the tip offset (mm, flange frame) and the pivot point (mm, base
    frame) from poses holding the tip still; writes the tool file and the residual plot
    when asked. Refusals: InputError (options), FormatError (files), CalibrationError
    (too few poses, too little rotation)."""
    from lmaps.calibration.pivot import PivotCalibration
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.tool_file import write_tool

    o = options
    o.check()
    with step_scope():
        streams = ("pose", "labels") if o.label is not None else ("pose",)
        sess = read_session(o.session, streams=streams)
        poses: PoseLog = sess.require("pose", o.session)
        if o.label is not None:
            poses = _select_label(poses, sess.require("labels", o.session), o.label)
        with reporter.task("pivot calibration", None):
            cal = PivotCalibration.from_poses(
                poses,
                robust=o.robust,
                reject_sigma=o.reject_sigma,
                min_poses=o.min_poses,
                min_rotation_deg=o.min_rotation_deg,
                min_second_axis_deg=o.min_second_axis_deg,
                blueprint_mm=o.blueprint,
                bootstrap=o.bootstrap,
                seed=o.seed,
            )
        if o.plot is not None:  # before the result file: a failing plot leaves no result
            from lmaps.formats.calibration_plots import pivot_residuals_png

            pivot_residuals_png(cal, o.plot)
        if o.output is not None:
            params = {
                "blueprint_mm": o.blueprint,
                "robust": o.robust,
                "reject_sigma": o.reject_sigma,
                "min_poses": o.min_poses,
                "min_rotation_deg": o.min_rotation_deg,
                "min_second_axis_deg": o.min_second_axis_deg,
                "bootstrap": o.bootstrap,
                "seed": o.seed,
                "label": o.label,
            }
            provenance = Provenance.capture(params, [o.session], o.command_line())
            write_tool(o.output, cal.tool(name=o.name), provenance, cal)
    return PivotResult.of(cal, o.output, o.plot)


def _select_label(poses: PoseLog, labels: LabelLog, label: str) -> PoseLog:
    """The poses recorded while ``labels`` holds ``label``."""
    from lmaps.calibration.contact import label_segments, segment_index
    from lmaps.types import PoseLog

    end = int(poses.t_ns[-1]) + 1 if poses.t_ns.size else 0
    segs = label_segments(labels.t_ns, labels.codes, labels.names, label, end)
    keep = segment_index(poses.t_ns, segs) >= 0
    return PoseLog(
        poses.t_ns[keep],
        poses.position[keep],
        poses.orientation[keep],
        frame_id=poses.frame_id,
        child_frame_id=poses.child_frame_id,
    )


@dataclass(frozen=True)
class RepeatabilityOptions(StepOptions):
    """Options of :func:`calibrate_repeatability` (``lmaps calibrate repeatability``):
    sessions (calibrated with the default options) or tool files, in calibration order."""

    command: ClassVar[tuple[str, ...]] = ("calibrate", "repeatability")

    inputs: tuple[Path, ...] = arg(positional=True, many=True)

    def check(self) -> None:
        if not self.inputs:
            raise InputError("give the sessions or tool files of at least 2 calibrations")
        check_input_files("session or tool", *self.inputs)


@dataclass(frozen=True)
class RepeatabilityResult(StepResult):
    """What ``lmaps calibrate repeatability --json`` prints; lengths in mm."""

    inputs: tuple[Path, ...]
    tip_offsets_mm: tuple[Vec3, ...]
    mean_mm: Vec3
    std_mm: Vec3
    max_deviation_mm: float
    changes_mm: tuple[float, ...]
    max_change_mm: float


def calibrate_repeatability(
    options: RepeatabilityOptions, reporter: Reporter = NO_REPORT
) -> RepeatabilityResult:
    """Spread of the tip offset over repeated calibrations (tool files are read, sessions
    are calibrated with the defaults). Offsets of different flange frames are refused."""
    from lmaps.calibration.pivot import PivotCalibration, PivotRepeatability, check_same_flange_frame
    from lmaps.formats._hdf5 import file_kind
    from lmaps.formats.session import read_session
    from lmaps.formats.tool_file import read_tool

    options.check()
    offsets, frames = [], []
    with step_scope(), reporter.task("calibrations", len(options.inputs)) as advance:
        for path in options.inputs:
            if file_kind(path) == "tool":
                tool = read_tool(path)
                offsets.append(tool.tip_offset_mm)
                frames.append((str(path), tool.flange_frame))
            else:
                poses: PoseLog = read_session(path, streams=("pose",)).require("pose", path)
                frames.append((str(path), poses.child_frame_id))
                check_same_flange_frame(frames)  # before calibrating the next session
                offsets.append(PivotCalibration.from_poses(poses).tip_offset_mm)
            advance(1)
    rep = PivotRepeatability.from_offsets(offsets, frames)
    return RepeatabilityResult(
        inputs=options.inputs,
        tip_offsets_mm=tuple(_vec3(v) for v in rep.offsets_mm),
        mean_mm=_vec3(rep.mean_mm),
        std_mm=_vec3(rep.std_mm),
        max_deviation_mm=float(rep.max_deviation_mm),
        changes_mm=tuple(float(x) for x in rep.changes_mm),
        max_change_mm=float(rep.max_change_mm),
    )


@dataclass(frozen=True)
class ShowToolOptions(StepOptions):
    """Options of :func:`show_tool` (``lmaps calibrate show``)."""

    command: ClassVar[tuple[str, ...]] = ("calibrate", "show")

    tool_file: Path = arg(positional=True)


@dataclass(frozen=True)
class ToolInfo(StepResult):
    """What ``lmaps calibrate show --json`` prints: the tool (mm, flange frame), how it was
    made, and the pivot calibration when the file holds one."""

    name: str
    tip_offset_mm: Vec3
    flange_frame: str
    base_frame: str
    command_line: str
    lmaps_version: str
    pivot: PivotResult | None = omit_none()


def show_tool(options: ShowToolOptions, reporter: Reporter = NO_REPORT) -> ToolInfo:
    """What a tool file holds."""
    from lmaps.formats.tool_file import read_tool_file

    check_input_files("tool", options.tool_file)
    tf = read_tool_file(options.tool_file)
    return ToolInfo(
        name=tf.tool.name,
        tip_offset_mm=_vec3(tf.tool.tip_offset_mm),
        flange_frame=tf.tool.flange_frame,
        base_frame=tf.tool.base_frame,
        command_line=tf.provenance.command_line,
        lmaps_version=tf.provenance.lmaps_version,
        pivot=None if tf.calibration is None else PivotResult.of(tf.calibration),
    )
