"""Synthetic truth for the calibration tests: poses, forces and sessions built from a known
tip offset, pivot and compliance (the model documented in docs/calibration.md)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from lmaps.types import ForceLog, PoseLog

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


C_TRUE = np.diag([0.06, 0.05, 0.02])  # mm/N
TOOL_OFFSET = np.array([0.0, 0.0, 150.0])


def approach_logs(
    C: np.ndarray = C_TRUE,
    *,
    approaches: int = 10,
    rate_hz: float = 200.0,
    speed_mm_s: float = 2.0,
    f_stop_n: float = 35.0,
    tool_offset: np.ndarray = TOOL_OFFSET,
    spin_deg_s: float = 0.0,
    force_noise_n: float = 0.0,
    position_noise_mm: float = 0.0,
    force_bias_n: np.ndarray | None = None,
    seed: int = 0,
) -> tuple[ForceLog, PoseLog, list[tuple[int, int]]]:
    """Approaches of a rigid obstacle: the tip is locked at the contact point c.

    Each approach: a random orientation R (tool tilted up to 50 deg from pointing down), a
    tool-frame direction d (all axes get loaded over the approaches), the commanded tip moves
    along u = R d through c at ``speed_mm_s`` from 1 mm before contact until
    F = C^-1 R^T (c - commanded_tip) exceeds ``f_stop_n``, then back out. ``spin_deg_s``
    rotates the tool about its z axis during the approach. Returns the force log, the pose
    log of the commanded flange (same time stamps) and each approach's [start, end) in ns.
    """
    from lmaps.calibration.compliance import Compliance

    rng = np.random.default_rng(seed)
    comp = Compliance(C, "full")
    dt = 1.0 / rate_hz
    t_all, f_all, p_all, q_all, segs = [], [], [], [], []
    t0 = 0.0
    for a in range(approaches):
        R0 = Rotation.from_euler("x", 180, degrees=True) * Rotation.from_rotvec(
            np.r_[rng.uniform(-1, 1, 2) * np.radians(50), rng.uniform(-np.pi, np.pi)])
        d = rng.normal(size=3)
        d[a % 3] += 3.0 * np.sign(d[a % 3])  # each approach favours one axis in turn
        d /= np.linalg.norm(d)
        c = np.array([300.0, 0.0, 0.0]) + rng.uniform(-20, 20, 3)
        # penetration s past contact that reaches f_stop along d (force linear in s)
        f_unit = np.linalg.norm(np.linalg.solve(C, -d))
        s_max = f_stop_n / f_unit
        s_in = np.arange(-1.0, s_max + speed_mm_s * dt, speed_mm_s * dt)
        s = np.r_[s_in, s_in[::-1]]
        t = t0 + np.arange(s.size) * dt
        rot = R0 * Rotation.from_rotvec(np.outer(t - t0, [0.0, 0.0, np.radians(spin_deg_s)]))
        u = rot.apply(d)
        commanded = c + s[:, None] * u
        F = comp.contact_force_n(rot.as_quat(), commanded, c)
        F[s <= 0] = 0.0
        flange = commanded - rot.apply(tool_offset)
        t_all.append(t)
        f_all.append(F)
        p_all.append(flange)
        q_all.append(rot.as_quat())
        segs.append((round(t[0] * 1e9), round((t[-1] + dt) * 1e9)))
        t0 = t[-1] + 0.5
    t_ns = np.round(np.concatenate(t_all) * 1e9).astype(np.int64)
    force = np.concatenate(f_all)
    if force_bias_n is not None:
        force = force + force_bias_n
    force = force + rng.normal(0.0, force_noise_n, force.shape)
    pos = np.concatenate(p_all) + rng.normal(0.0, position_noise_mm, (t_ns.size, 3))
    flog = ForceLog(t_ns, force, np.zeros_like(force))
    plog = PoseLog(t_ns, pos, np.concatenate(q_all))
    return flog, plog, segs
