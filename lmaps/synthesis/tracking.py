"""A tracked setup for synthetic recordings: the patient (the block) moves in the tracker's
frame, and a reference marker fixed to it moves with it.

Physical model (docs/tracking.md): the tracker's frame is the block's frame at t = 0. The
patient then drifts slowly (a random walk smoothed to ``drift_mm_per_min`` and
``drift_deg_per_min``: a head settling on its rest) and is jolted a few times (``jumps``
displacements of ``jump_mm`` over ``jump_s``: the table bumped, the head re-positioned).
The reference marker is fixed to the block at its origin, so the reference's frame is the
block's frame (the base frame of the robot's poses) and a map built in it can be scored
against the truth unchanged. Occlusions: each tool is missing in bursts (``missing_share``
of the frames, bursts of ``missing_burst_s``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

__all__ = ["PatientMotion", "TrackedSetup", "occlusions", "patient_motion"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class TrackedSetup:
    drift_mm_per_min: float = 1.0
    drift_deg_per_min: float = 0.5
    jumps: int = 3
    jump_mm: float = 2.0
    jump_s: float = 0.3
    missing_share: float = 0.01
    missing_burst_s: float = 0.1


@dataclass(frozen=True)
class PatientMotion:
    """The block's pose in the tracker's frame at the times asked: ``position`` (N, 3) mm,
    ``rotation`` (N, 4) x, y, z, w; ``jump_t_s`` when the jolts began (s from the start)."""

    position: F64
    rotation: F64
    jump_t_s: tuple[float, ...]

    def apply(self, p: F64, q: F64) -> tuple[F64, F64]:
        """Poses in the block's frame -> the same poses in the tracker's frame."""
        r = Rotation.from_quat(self.rotation)
        return r.apply(p) + self.position, (r * Rotation.from_quat(q)).as_quat()


def _smooth_walk(t_s: F64, rate_per_min: float, dims: int, rng: np.random.Generator) -> F64:
    """A random walk whose speed averages ``rate_per_min`` per minute, smooth (knots every 10 s,
    interpolated linearly between them); zero at t = 0."""
    if t_s.size == 0:
        return np.zeros((0, dims))
    knots = np.arange(0.0, float(t_s[-1]) + 10.0, 10.0)
    steps = rng.normal(size=(knots.size, dims))
    steps /= np.maximum(np.linalg.norm(steps, axis=1, keepdims=True), 1e-12)
    steps *= rate_per_min * 10.0 / 60.0
    steps[0] = 0.0
    walk = np.cumsum(steps, axis=0)
    return np.column_stack([np.interp(t_s, knots, walk[:, k]) for k in range(dims)])


def patient_motion(t_s: F64, setup: TrackedSetup, seed: int) -> PatientMotion:
    """The block's pose in the tracker's frame at ``t_s`` (s from the recording's start)."""
    rng = np.random.default_rng([seed, 0x7AC])
    t_s = np.asarray(t_s, dtype=np.float64)
    pos = _smooth_walk(t_s, setup.drift_mm_per_min, 3, rng)
    angles = np.deg2rad(_smooth_walk(t_s, setup.drift_deg_per_min, 3, rng))
    end = float(t_s[-1]) if t_s.size else 0.0
    starts = np.sort(rng.uniform(0.1 * end, 0.9 * end, setup.jumps)) if end > 0 else np.zeros(0)
    for t0 in starts:
        d = rng.normal(size=3)
        d *= setup.jump_mm / max(float(np.linalg.norm(d)), 1e-12)
        ramp = np.clip((t_s - t0) / setup.jump_s, 0.0, 1.0)
        pos += ramp[:, None] * d
    return PatientMotion(pos, Rotation.from_rotvec(angles).as_quat(), tuple(float(x) for x in starts))


def occlusions(n: int, rate_hz: float, setup: TrackedSetup, rng: np.random.Generator) -> NDArray[np.bool_]:
    """(n,) True where a tool is seen: bursts of missing frames, ``missing_share`` of them."""
    seen = np.ones(n, dtype=bool)
    burst = max(round(setup.missing_burst_s * rate_hz), 1)
    bursts = round(setup.missing_share * n / burst)
    if bursts == 0 or n <= burst:
        return seen
    for s in rng.integers(0, n - burst, bursts):
        seen[s:s + burst] = False
    return seen
