"""Tip positions and motion directions at the classification times.

For each classified time t: the flange pose interpolated at t (linear in position,
spherical-linear in orientation; never across a pose gap longer than ``max_gap_s`` and
never beyond the pose log), the tip offset applied in the flange frame, and the deflection
``R (C F)`` added with the force interpolated at t (the compliance model of
lmaps.calibration: true tip = commanded tip + R C F). The motion direction is the tip
velocity over ``direction_window_s`` centred on t; below ``min_speed_mm_s`` it is zero, so
that the entry falls back to the naive shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.calibration.compliance import Compliance, force_at
from lmaps.calibration.tool import ToolModel, tip_positions
from lmaps.errors import InputError
from lmaps.transforms import interpolate
from lmaps.types import ForceLog, PoseLog


@dataclass(frozen=True)
class TipOptions:
    """max_gap_s : longest pose gap to interpolate across (s)
    direction_window_s : window of the velocity estimate (s)
    min_speed_mm_s : slower than this, no direction (naive shape)
    drop_uncovered : drop (and count) times outside the pose coverage instead of refusing
    """

    max_gap_s: float = 0.1
    direction_window_s: float = 0.04
    min_speed_mm_s: float = 0.5
    drop_uncovered: bool = False

    def __post_init__(self) -> None:
        if not (self.max_gap_s > 0 and self.direction_window_s > 0 and self.min_speed_mm_s >= 0):
            raise InputError("tip options: the gap and the window must be positive, the speed threshold >= 0")


@dataclass(frozen=True)
class Tips:
    """t_ns : (N,) int64 kept times; tips_mm : (N, 3) base frame; directions : (N, 3) unit
    vectors or zero; speed_mm_s : (N,); deflection_mm : (N, 3) the correction applied;
    kept : (M,) bool over the input times; uncovered : how many were dropped."""

    t_ns: NDArray[np.int64]
    tips_mm: NDArray[np.float64]
    directions: NDArray[np.float64]
    speed_mm_s: NDArray[np.float64]
    deflection_mm: NDArray[np.float64]
    kept: NDArray[np.bool_]
    uncovered: int


def _unique_poses(poses: PoseLog) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    t, first = np.unique(poses.t_ns, return_index=True)
    return t, poses.position[first], poses.orientation[first]


def covered(poses: PoseLog, t_ns: NDArray[np.int64], max_gap_s: float) -> NDArray[np.bool_]:
    """Times inside the pose log and not inside a gap longer than ``max_gap_s``."""
    t, _, _ = _unique_poses(poses)
    if t.size == 0:
        return np.zeros(t_ns.shape, dtype=bool)
    inside = (t_ns >= t[0]) & (t_ns <= t[-1])
    hi = np.clip(np.searchsorted(t, t_ns, side="left"), 1, max(1, t.size - 1))
    gap = (t[hi] - t[hi - 1]) if t.size > 1 else np.zeros(t_ns.shape, dtype=np.int64)
    # a time that is a pose sample needs no interpolation, whatever the gaps beside it
    exact = (t_ns == t[np.minimum(hi, t.size - 1)]) | (t_ns == t[hi - 1])
    ok: NDArray[np.bool_] = inside & ((gap <= max_gap_s * 1e9) | exact)
    return ok


def _tips_at(
    poses: PoseLog, t_ns: NDArray[np.int64], tool: ToolModel, force: ForceLog | None, compliance: Compliance | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t, p, q = _unique_poses(poses)
    pos, quat = interpolate(t, p, q, t_ns)
    at = PoseLog(np.asarray(t_ns, dtype=np.int64), pos, quat, poses.frame_id, poses.child_frame_id)
    tips = tip_positions(at, tool)
    deflection = np.zeros_like(tips)
    if force is not None and compliance is not None and t_ns.size:
        deflection = compliance.deflection_mm(quat, force_at(force, t_ns))
    return tips + deflection, deflection


def tip_timeline(
    poses: PoseLog,
    t_ns: NDArray[np.int64],
    tool: ToolModel,
    *,
    force: ForceLog | None = None,
    compliance: Compliance | None = None,
    options: TipOptions | None = None,
) -> Tips:
    """Tips and directions at ``t_ns`` (see the module docstring)."""
    options = options or TipOptions()
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if t_ns.size == 0:
        raise InputError("the classification timeline is empty: nothing to enter into the map")
    if poses.t_ns.size == 0:
        raise InputError("the session has no poses")
    ok = covered(poses, t_ns, options.max_gap_s)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        t0 = poses.t_ns.min()
        msg = (
            f"{bad.size} of {t_ns.size} classification times lie outside the pose coverage or in a pose "
            f"gap longer than {options.max_gap_s} s (first at {(t_ns[bad[0]] - t0) * 1e-9:+.3f} s from the "
            "first pose)"
        )
        if not options.drop_uncovered:
            raise InputError(msg + "; pass --trim to drop them")
        if not ok.any():
            raise InputError(msg + "; none is left")
    tk = t_ns[ok]
    tips, deflection = _tips_at(poses, tk, tool, force, compliance)
    # Velocity over a centred window, clamped to the pose coverage.
    half = int(options.direction_window_s * 5e8)
    lo_t, hi_t = poses.t_ns.min(), poses.t_ns.max()
    ta = np.clip(tk - half, lo_t, hi_t)
    tb = np.clip(tk + half, lo_t, hi_t)
    a, _ = _tips_at(poses, ta, tool, force, compliance)
    b, _ = _tips_at(poses, tb, tool, force, compliance)
    dt = (tb - ta).astype(np.float64) * 1e-9
    vel = np.zeros_like(tips)
    moving = dt > 0
    vel[moving] = (b[moving] - a[moving]) / dt[moving, None]
    speed = np.linalg.norm(vel, axis=1)
    fast = speed >= max(options.min_speed_mm_s, 1e-12)
    directions = np.zeros_like(tips)
    directions[fast] = vel[fast] / speed[fast, None]
    return Tips(tk, tips, directions, speed, deflection, ok, int((~ok).sum()))
