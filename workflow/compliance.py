"""The compliance steps: estimate the tool's compliance, correct a session, show the file.

``estimate_compliance`` (``lmaps compliance estimate``), ``apply_compliance``
(``lmaps compliance apply``) and ``show_compliance`` (``lmaps compliance show``).
Compliances in mm/N in the tool frame (axes parallel to the flange), forces in N, lengths
in mm. ``estimate`` reads the force and pose streams only (and labels with ``label``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, omit_none, step_scope
from lmaps.workflow.calibrate import check_input_files, check_output_folders

if TYPE_CHECKING:
    from lmaps.calibration.compliance import ComplianceEstimate
    from lmaps.types import ForceLog, PoseLog

__all__ = [
    "MODELS",
    "ApplyComplianceOptions",
    "ApplyComplianceResult",
    "ComplianceInfo",
    "ComplianceOptions",
    "ComplianceResult",
    "ShowComplianceOptions",
    "apply_compliance",
    "estimate_compliance",
    "show_compliance",
]

MODELS = ("diagonal", "full")
Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


def _vec3(v: Any) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _mat3(m: Any) -> Mat3:
    return (_vec3(m[0]), _vec3(m[1]), _vec3(m[2]))


def _finite_or_none(v: Any) -> float | None:
    return float(v) if math.isfinite(float(v)) else None


@dataclass(frozen=True)
class ComplianceOptions(StepOptions):
    """Options of :func:`estimate_compliance` (``lmaps compliance estimate``).

    tool : tool file (tip offset), default the flange origin; model : "diagonal" (per
    axis) or "full" (3x3); f_max : use samples until |F| exceeds it (N); thresholds in N
    (default from the noise floor); label : detect contacts only while the session's label
    topic holds it; min_r2 : refuse (CalibrationError) a fit whose R² on a loaded axis is
    below it.
    """

    command: ClassVar[tuple[str, ...]] = ("compliance", "estimate")

    session: Path = arg(positional=True)
    output: Path | None = arg(None, flag="-o")
    tool: Path | None = arg(None)
    model: str = arg("diagonal")
    f_max: float = arg(30.0)
    contact_threshold: float | None = arg(None)
    release_threshold: float | None = arg(None)
    label: str | None = arg(None)
    min_samples: int = arg(5)
    min_r2: float = arg(0.9)
    plot: Path | None = arg(None)

    def check(self) -> None:
        """Refuse options that cannot be used, before reading anything (the CLI's limits)."""
        if self.model not in MODELS:
            raise InputError(f"--model must be one of {', '.join(MODELS)}, got {self.model!r}")
        for flag, value in (
            ("--f-max", self.f_max),
            ("--contact-threshold", self.contact_threshold),
            ("--release-threshold", self.release_threshold),
        ):
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise InputError(f"{flag} must be a non-negative number of newtons, got {value}")
        if self.min_samples < 2:
            raise InputError(f"--min-samples must be at least 2, got {self.min_samples}")
        if not math.isfinite(self.min_r2):
            raise InputError(f"--min-r2 must be a finite number, got {self.min_r2}")
        if self.min_r2 > 1.0:
            raise InputError(f"--min-r2 must be at most 1, got {self.min_r2}")
        check_input_files("session", self.session)
        check_input_files("tool", self.tool)
        check_output_folders(output=self.output, plot=self.plot)


@dataclass(frozen=True)
class ComplianceResult(StepResult):
    """What ``lmaps compliance estimate --json`` prints (``compliance_file`` only when one
    was written). Compliances in mm/N (tool frame), errors in mm, forces in N, times in ns.
    ``estimate`` (the full fit) is for Python callers only."""

    model: str
    compliance_mm_per_n: Vec3
    matrix_mm_per_n: Mat3
    std_mm_per_n: Mat3
    r2: tuple[float | None, ...]
    residual_rms_mm: Vec3
    nonlinearity: tuple[float | None, ...]
    full_matrix_mm_per_n: Mat3 | None
    offdiag_ratio_max: float | None
    error_before_mm: float
    error_after_mm: float
    error_before_rms_mm: float
    error_after_rms_mm: float
    error_after_cv_mm: float | None
    approaches_found: int
    approaches_used: int
    samples_used: int
    contact_t_ns: tuple[int, ...]
    noise_floor_n: float
    contact_threshold_n: float
    release_threshold_n: float
    f_max_n: float
    force_frame: str = "tool (sensor axes taken as flange axes)"
    compliance_file: Path | None = omit_none()
    plot: Path | None = internal(None)
    estimate: ComplianceEstimate | None = internal(None)

    @classmethod
    def of(
        cls, est: ComplianceEstimate, compliance_file: Path | None = None, plot: Path | None = None
    ) -> ComplianceResult:
        """The result record of a compliance fit (also the ``fit`` part of a compliance file)."""
        import numpy as np

        m = est.compliance.matrix_mm_per_n
        ratio = est.offdiag_ratio
        cv = est.error_after_cv_mm
        ap = est.approaches
        return cls(
            model=est.compliance.model,
            compliance_mm_per_n=_vec3(np.diag(m)),
            matrix_mm_per_n=_mat3(m),
            std_mm_per_n=_mat3(est.std_mm_per_n),
            r2=tuple(_finite_or_none(v) for v in est.r2),
            residual_rms_mm=_vec3(est.residual_rms_mm),
            nonlinearity=tuple(_finite_or_none(v) for v in est.nonlinearity),
            full_matrix_mm_per_n=None if est.full_matrix_mm_per_n is None else _mat3(est.full_matrix_mm_per_n),
            offdiag_ratio_max=None if ratio is None else float(ratio.max()),
            error_before_mm=float(est.error_before_mm.max()),
            error_after_mm=float(est.error_after_mm.max()),
            error_before_rms_mm=float(np.sqrt(np.mean(est.error_before_mm**2))),
            error_after_rms_mm=float(np.sqrt(np.mean(est.error_after_mm**2))),
            error_after_cv_mm=None if cv is None else float(cv.max()),
            approaches_found=int(ap.count),
            approaches_used=int(est.used_approaches.sum()),
            samples_used=int(est.samples_used),
            contact_t_ns=tuple(int(t) for t in est.contact_t_ns),
            noise_floor_n=float(ap.noise_floor_n),
            contact_threshold_n=float(ap.contact_threshold_n),
            release_threshold_n=float(ap.release_threshold_n),
            f_max_n=float(ap.f_max_n),
            compliance_file=compliance_file,
            plot=plot,
            estimate=est,
        )


def estimate_compliance(options: ComplianceOptions, reporter: Reporter = NO_REPORT) -> ComplianceResult:
    """Fit the compliance (mm/N) from approaches to a rigid obstacle; writes the compliance
    file and the fit plot when asked. Refusals: InputError (options), FormatError (files),
    CalibrationError (no usable approach, a fit below ``min_r2``)."""
    from lmaps.calibration.compliance import ComplianceEstimate
    from lmaps.calibration.contact import label_segments
    from lmaps.formats.compliance_file import write_compliance
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.tool_file import read_tool

    o = options
    o.check()
    with step_scope():
        streams = ("force", "pose", "labels") if o.label is not None else ("force", "pose")
        sess = read_session(o.session, streams=streams)
        force: ForceLog = sess.require("force", o.session)
        poses: PoseLog = sess.require("pose", o.session)
        segments = None
        if o.label is not None:
            labels = sess.require("labels", o.session)
            end = int(max(force.t_ns[-1], poses.t_ns[-1])) + 1 if force.t_ns.size else 0
            segments = label_segments(labels.t_ns, labels.codes, labels.names, o.label, end)
        tool_model = read_tool(o.tool) if o.tool is not None else None
        with reporter.task("compliance fit", None):
            est = ComplianceEstimate.from_logs(
                force,
                poses,
                tool=tool_model,
                model="full" if o.model == "full" else "diagonal",
                f_max_n=o.f_max,
                contact_threshold_n=o.contact_threshold,
                release_threshold_n=o.release_threshold,
                segments_ns=segments,
                min_samples=o.min_samples,
                min_r2=o.min_r2,
            )
        if o.plot is not None:  # before the result file: a failing plot leaves no result
            from lmaps.formats.calibration_plots import compliance_fit_png

            compliance_fit_png(est, o.plot)
        if o.output is not None:
            params = {
                "model": o.model,
                "f_max_n": o.f_max,
                "contact_threshold_n": o.contact_threshold,
                "release_threshold_n": o.release_threshold,
                "label": o.label,
                "min_samples": o.min_samples,
                "min_r2": o.min_r2,
                "tool": str(o.tool) if o.tool else None,
            }
            inputs = [o.session, *([o.tool] if o.tool is not None else [])]
            provenance = Provenance.capture(params, inputs, o.command_line())
            write_compliance(o.output, est.compliance, provenance, est)
    return ComplianceResult.of(est, o.output, o.plot)


@dataclass(frozen=True)
class ApplyComplianceOptions(StepOptions):
    """Options of :func:`apply_compliance` (``lmaps compliance apply``)."""

    command: ClassVar[tuple[str, ...]] = ("compliance", "apply")

    session: Path = arg(positional=True)
    compliance: Path = arg()
    output: Path = arg(flag="-o")

    def check(self) -> None:
        check_input_files("session", self.session)
        check_input_files("compliance", self.compliance)


@dataclass(frozen=True)
class ApplyComplianceResult(StepResult):
    """What ``lmaps compliance apply --json`` prints: how far the poses moved (mm)."""

    poses: int
    max_correction_mm: float
    mean_correction_mm: float
    poses_outside_force_range: int
    output: Path


def apply_compliance(
    options: ApplyComplianceOptions, reporter: Reporter = NO_REPORT
) -> ApplyComplianceResult:
    """Write a copy of the session whose poses are corrected for the deflection under the
    recorded forces. Poses outside the force log's time range hold the nearest force."""
    import dataclasses

    import numpy as np

    from lmaps.calibration.compliance import correct_pose_log
    from lmaps.formats.compliance_file import read_compliance
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session, write_session

    o = options
    o.check()
    with step_scope():
        sess = read_session(o.session)  # every stream: the output is the whole session
        force: ForceLog = sess.require("force", o.session)
        poses: PoseLog = sess.require("pose", o.session)
        comp = read_compliance(o.compliance)
        corrected = correct_pose_log(poses, force, comp)
        shift = np.linalg.norm(corrected.position - poses.position, axis=1)
        if force.t_ns.size:
            outside = int(np.sum((poses.t_ns < force.t_ns[0]) | (poses.t_ns > force.t_ns[-1])))
        else:
            outside = int(poses.t_ns.size)
        sources = dict(sess.sources)
        sources["pose"] = f"{sources.get('pose', '')} (deflection-corrected with {o.compliance.name})".strip()
        out = dataclasses.replace(sess, pose=corrected, sources=tuple(sources.items()))
        provenance = Provenance.capture({"compliance": str(o.compliance)}, [o.session, o.compliance], o.command_line())
        write_session(o.output, out, provenance)
    return ApplyComplianceResult(
        poses=int(poses.t_ns.size),
        max_correction_mm=float(shift.max()) if shift.size else 0.0,
        mean_correction_mm=float(shift.mean()) if shift.size else 0.0,
        poses_outside_force_range=outside,
        output=o.output,
    )


@dataclass(frozen=True)
class ShowComplianceOptions(StepOptions):
    """Options of :func:`show_compliance` (``lmaps compliance show``)."""

    command: ClassVar[tuple[str, ...]] = ("compliance", "show")

    compliance_file: Path = arg(positional=True)


@dataclass(frozen=True)
class ComplianceInfo(StepResult):
    """What ``lmaps compliance show --json`` prints (mm/N, tool frame); ``fit`` when the
    file holds the estimate that produced it."""

    model: str
    compliance_mm_per_n: Vec3
    matrix_mm_per_n: Mat3
    command_line: str
    fit: ComplianceResult | None = omit_none()


def show_compliance(options: ShowComplianceOptions, reporter: Reporter = NO_REPORT) -> ComplianceInfo:
    """What a compliance file holds."""
    from lmaps.formats.compliance_file import read_compliance_file

    check_input_files("compliance", options.compliance_file)
    cf = read_compliance_file(options.compliance_file)
    return ComplianceInfo(
        model=cf.compliance.model,
        compliance_mm_per_n=_vec3(cf.compliance.per_axis_mm_per_n),
        matrix_mm_per_n=_mat3(cf.compliance.matrix_mm_per_n),
        command_line=cf.provenance.command_line,
        fit=None if cf.estimate is None else ComplianceResult.of(cf.estimate),
    )
