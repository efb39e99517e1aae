"""Synthetic truth for the calibration tests: poses, forces and sessions built from a known
tip offset, pivot and compliance (the model documented in docs/calibration.md)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from lmaps.types import PoseLog

TIP = np.array([1.5, -2.0, 180.0])
PIVOT = np.array([400.0, 50.0, -20.0])


def pivot_poses(
    n: int = 120,
    *,
    tip: np.ndarray = TIP,
    pivot: np.ndarray = PIVOT,
    tilt_deg: float = 25.0,
    spin_deg: float = 180.0,
    noise_mm: float = 0.0,
    seed: int = 0,
) -> tuple[PoseLog, np.ndarray]:
    """Flange poses whose tip stays at ``pivot``: tool pointing down, tilted and spun.

    Returns the pose log and the (n, 3, 3) rotations.
    """
    rng = np.random.default_rng(seed)
    base = Rotation.from_euler("x", 180, degrees=True)
    tilt = rng.uniform(-1, 1, (n, 2)) * np.radians(tilt_deg)
    spin = rng.uniform(-1, 1, n) * np.radians(spin_deg)
    rot = base * Rotation.from_rotvec(np.c_[tilt, spin])
    pos = pivot - rot.apply(tip) + rng.normal(0.0, noise_mm, (n, 3))
    log = PoseLog(np.arange(n, dtype=np.int64) * 10_000_000, pos, rot.as_quat())
    return log, rot.as_matrix()


def with_positions(log: PoseLog, position: np.ndarray) -> PoseLog:
    return PoseLog(log.t_ns, position, log.orientation, log.frame_id, log.child_frame_id)
