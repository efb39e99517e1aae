"""Parameters of the synthetic sessions: nested frozen dataclasses, overridable from TOML.

Every number the generators use lives here, with its unit in the name or the docstring, so
that ``lmaps synth --config FILE.toml`` and ``--set section.key=value`` reach all of them.
Defaults are documented (with their sources, or "invented") in docs/synthetic-data.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from lmaps.errors import InputError

Vec3 = tuple[float, float, float]
T = TypeVar("T")
VARIABLE_LENGTH = {"harmonics"}


@dataclass(frozen=True)
class ToolParams:
    """The tool: true and blueprint tip offsets (flange frame, mm), compliance, shape."""

    tip_offset_mm: Vec3 = (0.9, -1.1, 178.6)
    blueprint_offset_mm: Vec3 = (0.0, 0.0, 180.0)
    compliance_mm_per_n: Vec3 = (0.065, 0.06, 0.02)  # per tool axis; ~2 mm at 30 N laterally
    nonlinearity_at_30n: float = 0.03  # relative growth of the secant compliance at 30 N
    diameter_mm: float = 4.5
    active_diameter_mm: float = 5.5


@dataclass(frozen=True)
class RobotParams:
    """Flange pose stream."""

    pose_rate_hz: float = 250.0
    position_noise_mm: float = 0.01  # encoder noise, per axis (1 sigma)
    orientation_noise_deg: float = 0.005
    stamp_jitter_ns: int = 20_000  # header stamps around the nominal period
    latency_ns: tuple[int, int] = (500_000, 2_000_000)  # log time - stamp, uniform range
    tilt_deg: Vec3 = (8.0, -5.0, 30.0)  # tool pointing down, then these xyz rotations
    tf: bool = True  # also publish /tf base -> flange


@dataclass(frozen=True)
class BlockParams:
    """The simulated block (lmaps.simulation.environment.layered_block)."""

    size_mm: Vec3 = (20.0, 20.0, 12.0)
    voxel_mm: float = 0.5
    air_mm: float = 2.0
    bone_mm: float = 2.5  # dura fills the rest below
    origin_mm: Vec3 = (450.0, -10.0, 80.0)  # the block's minimum corner in the base frame


@dataclass(frozen=True)
class PathParams:
    """The milling path (tool-centre positions, block-local mm)."""

    kind: str = "raster"  # raster | brownian
    lower_mm: Vec3 = (7.0, 7.0, 6.5)
    upper_mm: Vec3 = (13.0, 12.0, 11.0)
    step_mm: float = 1.0
    line_offset_mm: float = 0.0  # raster; 0 = 75 % of the tool radius (the paper)
    layer_step_mm: float = 1.5
    brownian_steps: int = 200
    max_steps: int = 0  # 0 = the whole path
    feed_min_mm_s: float = 3.0
    feed_max_mm_s: float = 15.0
    feed_segment_steps: int = 15  # the feed changes every so many steps (log-uniform)


@dataclass(frozen=True)
class ScheduleParams:
    """The session around the path: idle, approach with the miller off, spin-up, retract."""

    start_time_ns: int = 1_700_000_000_000_000_000
    still_s: float = 0.4
    approach_mm: Vec3 = (-10.0, 0.0, 8.0)  # hover point relative to the first path point
    move_speed_mm_s: float = 12.0
    spinup_wait_s: float = 0.6
    spindown_wait_s: float = 0.6


@dataclass(frozen=True)
class ForceParams:
    """The 6-D force/torque sensor and the cutting-force model."""

    rate_min_hz: float = 25.0
    rate_max_hz: float = 200.0
    rate_change_s: float = 0.4  # the rate wanders between knots this far apart
    jitter: float = 0.3  # stamp jitter, fraction of the local sample interval
    k_bone: float = 1.6  # N per (mm^3/s)^exponent of bone removed
    k_dura: float = 0.9
    exponent: float = 0.6
    dura_contact_n: float = 1.5  # elastic push of soft tissue while in contact
    fluctuation_bone: float = 0.35  # relative std of the cutting force (chip formation)
    fluctuation_dura: float = 0.2
    axial_fraction: float = 0.6  # share of the force along the surface normal (+z base)
    tangential_fraction: float = 0.35  # share across the feed (spindle rotation)
    lowpass_s: float = 0.04  # mechanical response time of the cutting force
    spindle_vibration_n: float = 0.25  # std of the aliased spindle vibration while on
    noise_n: float = 0.08  # sensor noise std per axis
    torque_noise_nm: float = 0.004
    drift_n_per_sqrt_s: float = 0.03  # random-walk bias per axis
    offset_n: Vec3 = (0.0, 0.0, 0.0)  # residual tare error
    resonance_force_n: float = 2.5  # std of the resonance vibration seen by the sensor
    resonance_mean_n: float = 2.0  # mean push during resonance


@dataclass(frozen=True)
class SpindleParams:
    rpm: float = 30000.0
    spinup_s: float = 0.35  # time constant of spin-up and run-down
    load_drop_per_n: float = 0.004  # relative speed drop per newton of cutting force
    rpm_wander: float = 0.003  # slow relative speed fluctuation


@dataclass(frozen=True)
class ResonanceParams:
    rate_per_s: float = 0.12  # episodes per second of miller operation
    min_episodes: int = 1  # at least this many per session
    duration_s: tuple[float, float] = (0.3, 0.9)
    frequency_hz: tuple[float, float] = (2600.0, 4200.0)


@dataclass(frozen=True)
class AudioParams:
    """The room microphone (44.1 kHz, 16 bit mono, ~1 m from the site)."""

    sample_rate: int = 44100
    gain: float = 0.5  # microphone gain applied to the sum of the components below
    spindle_amp: float = 0.06
    harmonics: tuple[float, ...] = (0.45, 0.25, 0.12, 0.06)  # relative to the fundamental
    motor_whine_amp: float = 0.01  # at the motor's electrical frequency (2 x fundamental x 7)
    motion_amp: float = 0.02  # servo noise per (100 mm/s) of tool speed, 80-1500 Hz
    motion_floor: float = 0.004  # while moving at any speed
    bone_amp: float = 0.05  # broadband (1-16 kHz) noise per (mm^3/s)^0.5 of bone removal
    bone_max: float = 0.25
    dura_damping: float = 0.25  # spindle tone lowered while in dura
    resonance_amp: float = 0.12
    room_amp: float = 0.006  # pink-ish room noise
    hum_amp: float = 0.002  # 50 Hz mains hum and harmonics
    file_format: str = "flac"  # flac | wav
    in_mcap: bool = True  # also publish /audio in the MCAP
    block: int = 1024  # frames per audio message


@dataclass(frozen=True)
class Topics:
    force: str = "/ft_sensor/wrench"
    pose: str = "/robot/flange_pose"
    audio: str = "/audio/audio"
    labels: str = "/contact_state"
    force_frame: str = "sensor"
    base_frame: str = "base"
    flange_frame: str = "flange"


@dataclass(frozen=True)
class MillingConfig:
    tool: ToolParams = field(default_factory=ToolParams)
    robot: RobotParams = field(default_factory=RobotParams)
    block: BlockParams = field(default_factory=BlockParams)
    path: PathParams = field(default_factory=PathParams)
    schedule: ScheduleParams = field(default_factory=ScheduleParams)
    force: ForceParams = field(default_factory=ForceParams)
    spindle: SpindleParams = field(default_factory=SpindleParams)
    resonance: ResonanceParams = field(default_factory=ResonanceParams)
    audio: AudioParams = field(default_factory=AudioParams)
    topics: Topics = field(default_factory=Topics)


@dataclass(frozen=True)
class PivotParams:
    """Tip held in a divot while the tool tilts through a cone and spins."""

    pivot_mm: Vec3 = (420.0, 30.0, 60.0)
    poses: int = 12  # hold positions
    cone_deg: float = 25.0
    spin_deg: float = 90.0
    hold_s: float = 0.6
    move_s: float = 0.6
    slip_mm: float = 0.02  # the tip wanders in the divot (1 sigma)
    press_n: float = 2.0  # the tool pressed into the divot along its axis


@dataclass(frozen=True)
class PivotConfig:
    tool: ToolParams = field(default_factory=ToolParams)
    robot: RobotParams = field(default_factory=RobotParams)
    pivot: PivotParams = field(default_factory=PivotParams)
    schedule: ScheduleParams = field(default_factory=ScheduleParams)
    force: ForceParams = field(default_factory=ForceParams)
    topics: Topics = field(default_factory=Topics)


@dataclass(frozen=True)
class ApproachParams:
    """Approaches to a rigid obstacle from first contact until |F| > f_stop_n."""

    approaches: int = 6
    obstacle_mm: Vec3 = (430.0, 0.0, 70.0)
    spread_mm: float = 5.0  # contact points spread around the obstacle point
    tilt_max_deg: float = 45.0
    speed_mm_s: float = 2.0
    f_stop_n: float = 33.0
    free_mm: float = 0.8  # free motion before contact
    pause_s: float = 0.5


@dataclass(frozen=True)
class ComplianceConfig:
    tool: ToolParams = field(default_factory=ToolParams)
    robot: RobotParams = field(default_factory=RobotParams)
    approach: ApproachParams = field(default_factory=ApproachParams)
    schedule: ScheduleParams = field(default_factory=ScheduleParams)
    force: ForceParams = field(default_factory=ForceParams)
    topics: Topics = field(default_factory=Topics)


CONFIGS: dict[str, type[Any]] = {
    "milling": MillingConfig,
    "pivot": PivotConfig,
    "compliance": ComplianceConfig,
}


def _coerce(value: Any, default: Any, where: str) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int | float) or int(value) != value:
            raise InputError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise InputError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            raise InputError(f"{where}: expected a list, got {value!r}")
        if len(value) != len(default) and where.split(".")[-1] not in VARIABLE_LENGTH:
            raise InputError(f"{where}: expected {len(default)} values, got {len(value)}")
        proto = default[0] if default else 0.0
        return tuple(_coerce(v, proto, f"{where}[{i}]") for i, v in enumerate(value))
    raise InputError(f"{where}: cannot set a value of type {type(default).__name__}")


# Rules for the numbers of a configuration, by field name (any section): every number must
# be finite; these must also be positive (> 0), non-negative (>= 0), or at least a minimum.
# Pairs (lo, hi) named in ORDERED must not decrease.
_POSITIVE = {
    "diameter_mm", "active_diameter_mm", "pose_rate_hz", "size_mm", "voxel_mm", "step_mm",
    "layer_step_mm", "brownian_steps", "feed_min_mm_s", "feed_max_mm_s", "feed_segment_steps",
    "move_speed_mm_s", "rate_min_hz", "rate_max_hz", "rate_change_s", "exponent", "rpm",
    "spinup_s", "duration_s", "frequency_hz", "sample_rate", "block", "hold_s", "move_s",
    "speed_mm_s", "f_stop_n",
}
_NON_NEGATIVE = {
    "compliance_mm_per_n", "nonlinearity_at_30n", "position_noise_mm", "orientation_noise_deg",
    "stamp_jitter_ns", "latency_ns", "air_mm", "bone_mm", "line_offset_mm", "max_steps",
    "start_time_ns", "still_s", "spinup_wait_s", "spindown_wait_s", "jitter", "k_bone",
    "k_dura", "dura_contact_n", "fluctuation_bone", "fluctuation_dura", "axial_fraction",
    "tangential_fraction", "lowpass_s", "spindle_vibration_n", "noise_n", "torque_noise_nm",
    "drift_n_per_sqrt_s", "resonance_force_n", "load_drop_per_n", "rpm_wander", "rate_per_s",
    "min_episodes", "gain", "spindle_amp", "harmonics", "motor_whine_amp", "motion_amp",
    "motion_floor", "bone_amp", "bone_max", "dura_damping", "resonance_amp", "room_amp",
    "hum_amp", "cone_deg", "slip_mm", "press_n", "spread_mm", "tilt_max_deg", "free_mm",
    "pause_s",
}
_AT_LEAST = {"pivot.poses": (6, "pivot calibration needs at least 6 poses"),
             "approach.approaches": (1, "a compliance session needs at least 1 approach")}
_BELOW = {"force.jitter": (0.5, "stamps keep their order only below 0.5")}
_ORDERED = {"latency_ns", "duration_s", "frequency_hz"}
_CHOICES = {"path.kind": ("raster", "brownian"), "audio.file_format": ("flac", "wav")}


def validate(cfg: Any, where: str = "") -> None:
    """Refuse numbers the generators cannot use, naming the key (``synth config: KEY ...``)."""
    import math

    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        key = f"{where}.{f.name}" if where else f.name
        if dataclasses.is_dataclass(value):
            validate(value, key)
            continue
        if key in _CHOICES and value not in _CHOICES[key]:
            raise InputError(f"synth config: {key} must be one of "
                             f"{', '.join(_CHOICES[key])}, got {value!r}")
        items = value if isinstance(value, tuple) else (value,)
        numbers = [v for v in items if isinstance(v, int | float) and not isinstance(v, bool)]
        if not numbers:
            continue
        shown = value if isinstance(value, tuple) else numbers[0]
        many = isinstance(value, tuple)
        if f.name in _POSITIVE and not all(math.isfinite(v) and v > 0 for v in numbers):
            what = "positive numbers" if many else "a positive number"
            raise InputError(f"synth config: {key} must be {what}, got {shown}")
        if f.name in _NON_NEGATIVE and not all(math.isfinite(v) and v >= 0 for v in numbers):
            what = "non-negative numbers" if many else "a non-negative number"
            raise InputError(f"synth config: {key} must be {what}, got {shown}")
        if not all(math.isfinite(v) for v in numbers):
            what = "finite numbers" if many else "a finite number"
            raise InputError(f"synth config: {key} must be {what}, got {shown}")
        if key in _AT_LEAST and numbers[0] < _AT_LEAST[key][0]:
            least, why = _AT_LEAST[key]
            raise InputError(f"synth config: {key} must be at least {least} ({why}), got {shown}")
        if key in _BELOW and not numbers[0] < _BELOW[key][0]:
            bound, why = _BELOW[key]
            raise InputError(f"synth config: {key} must be below {bound} ({why}), got {shown}")
        if f.name in _ORDERED and len(numbers) == 2 and numbers[0] > numbers[1]:
            raise InputError(f"synth config: {key} must be (low, high) with low <= high, "
                             f"got {shown}")
    if not where:
        _validate_pairs(cfg)


def _validate_pairs(cfg: Any) -> None:
    """Relations between fields: ranges that must not be empty."""
    pairs = (("path", "feed_min_mm_s", "feed_max_mm_s"), ("force", "rate_min_hz", "rate_max_hz"))
    for section, lo_name, hi_name in pairs:
        sec = getattr(cfg, section, None)
        if sec is not None and getattr(sec, lo_name) > getattr(sec, hi_name):
            raise InputError(f"synth config: {section}.{lo_name} ({getattr(sec, lo_name)}) must "
                             f"not exceed {section}.{hi_name} ({getattr(sec, hi_name)})")
    path = getattr(cfg, "path", None)
    if path is not None and any(lo > hi for lo, hi in zip(path.lower_mm, path.upper_mm,
                                                            strict=True)):
        raise InputError(f"synth config: path.lower_mm {path.lower_mm} must not exceed "
                         f"path.upper_mm {path.upper_mm} on any axis")


def with_overrides(cfg: T, overrides: Mapping[str, Any], where: str = "") -> T:
    """A copy of the (nested dataclass) ``cfg`` with the values of a nested mapping.

    At the top level (``where`` empty) the result is checked with :func:`validate`."""
    if not dataclasses.is_dataclass(cfg) or isinstance(cfg, type):
        raise InputError(f"{where or 'config'}: not a section")
    names = {f.name for f in dataclasses.fields(cfg)}
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        here = f"{where}.{key}" if where else key
        if key not in names:
            raise InputError(f"unknown parameter {here!r}; known: {', '.join(sorted(names))}")
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, Mapping):
                raise InputError(f"{here}: is a section, expected a table")
            changes[key] = with_overrides(current, value, here)
        else:
            changes[key] = _coerce(value, current, here)
    out = dataclasses.replace(cfg, **changes)
    if not where:
        validate(out)
    return out


def dotted_to_nested(pairs: Mapping[str, Any]) -> dict[str, Any]:
    """``{"force.noise_n": 0.1}`` -> ``{"force": {"noise_n": 0.1}}``."""
    out: dict[str, Any] = {}
    for key, value in pairs.items():
        parts = key.split(".")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise InputError(f"parameter {key!r}: {p!r} is set both as a value and a section")
        node[parts[-1]] = value
    return out


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain nested dict (tuples as lists), for provenance and the docs."""
    d: dict[str, Any] = dataclasses.asdict(cfg)

    def lists(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: lists(v) for k, v in x.items()}
        if isinstance(x, tuple | list):
            return [lists(v) for v in x]
        return x

    out: dict[str, Any] = lists(d)
    return out
