"""Calibration sessions with known truth, in the conventions of docs/calibration.md.

* Pivot: the tip rests in a divot at ``pivot_mm`` (wandering by ``slip_mm``) while the robot
  tilts the tool through a cone and spins it; holds alternate with slerped moves. The tool is
  pressed into the divot with ``press_n`` along its axis, so the flange sees the true offset
  plus the (constant, tool-frame) deflection ``C F`` — recorded as
  ``expected_calibration_mm`` in the truth.
* Compliance: approaches to a rigid obstacle in several orientations; the commanded tip moves
  through the contact point ``c`` along a tool-frame direction until ``|F| > f_stop_n`` and
  back. While past contact the tip is locked at ``c``: the force solves
  ``(1 + b|F|) C F = R^T (c - commanded_tip)`` (the linear model when ``b = 0``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from lmaps.sensing.timeline import Intervals
from lmaps.synthesis.config import ComplianceConfig, ForceParams, PivotConfig, RobotParams, Topics
from lmaps.synthesis.milling import deflection_tool, encoder_noise, log_times, rng_for
from lmaps.synthesis.records import OBSTACLE_CONTACT, VOCABULARY, SynthSession, Truth
from lmaps.synthesis.signals import (
    NS,
    interp_rows,
    random_walk,
    regular_stamps,
    smooth_noise,
    varying_rate_stamps,
)
from lmaps.types import ForceLog, LabelLog, PoseLog

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
PHYS_DT_NS = 1_000_000
RNG_KNOTS, RNG_SLIP, RNG_POSE, RNG_FSTAMP, RNG_FORCE = 20, 21, 22, 23, 24
DOWN = Rotation.from_euler("x", 180.0, degrees=True)


def _streams(t_phys: I64, end_ns: int, flange: F64, slerp: Slerp, force_tool: F64, t0: int,
             tip_offset: F64, robot: RobotParams, fp: ForceParams, topics: Topics, seed: int
             ) -> tuple[PoseLog, I64, ForceLog, I64, F64]:
    """Pose and F/T streams sampled from the physics clock (no spindle: miller off)."""
    p_rng = rng_for(seed, RNG_POSE)
    t_pose = np.clip(regular_stamps(0, end_ns, robot.pose_rate_hz, robot.stamp_jitter_ns, p_rng),
                     0, end_ns - 1)
    pos = interp_rows(t_pose, t_phys, flange)
    rot = slerp(t_pose.astype(np.float64) / NS)
    pos_log, quat = encoder_noise(pos, rot, robot, p_rng)
    pose = PoseLog(t_pose + t0, pos_log, quat, topics.base_frame, topics.flange_frame)
    pose_lt = log_times(pose.t_ns, robot, p_rng)
    fs_rng = rng_for(seed, RNG_FSTAMP)
    t_force = varying_rate_stamps(0, end_ns, fp.rate_min_hz, fp.rate_max_hz, fp.rate_change_s,
                                  fp.jitter, fs_rng)
    t_force = t_force[(t_force >= 0) & (t_force < end_ns)]
    f_rng = rng_for(seed, RNG_FORCE)
    true_f = interp_rows(t_force, t_phys, force_tool)
    drift = random_walk(t_force, fp.drift_n_per_sqrt_s, f_rng)
    meas = true_f + drift + f_rng.normal(0.0, fp.noise_n, true_f.shape) + np.asarray(fp.offset_n)
    torque = (np.cross(tip_offset, true_f) / 1000.0
              + f_rng.normal(0.0, fp.torque_noise_nm, true_f.shape))
    force = ForceLog(t_force + t0, meas, torque, topics.force_frame)
    return pose, pose_lt, force, log_times(force.t_ns, robot, f_rng), true_f


def _tool_truth(cfg: PivotConfig | ComplianceConfig) -> tuple[F64, F64, F64, float]:
    t = cfg.tool
    return (np.asarray(t.tip_offset_mm, np.float64), np.asarray(t.blueprint_offset_mm, np.float64),
            np.diag(np.asarray(t.compliance_mm_per_n, np.float64)), t.nonlinearity_at_30n / 30.0)


def pivot_session(cfg: PivotConfig, seed: int) -> SynthSession:
    pv, t0 = cfg.pivot, int(cfg.schedule.start_time_ns)
    rng = rng_for(seed, RNG_KNOTS)
    k = max(pv.poses, 2)
    theta = np.radians(pv.cone_deg) * rng.uniform(0.4, 1.0, k)
    phi = 2 * np.pi * (np.arange(k) / k + rng.uniform(-0.1, 0.1, k))
    psi = np.radians(pv.spin_deg) * rng.uniform(-1.0, 1.0, k)
    rots = DOWN * Rotation.from_rotvec(np.c_[theta * np.cos(phi), theta * np.sin(phi),
                                             np.zeros(k)]) * Rotation.from_rotvec(np.c_[
                                                 np.zeros((k, 2)), psi])
    # knots: hold 0 (with the initial still time), then move + hold for each next pose
    hold_start = cfg.schedule.still_s + np.arange(k) * (pv.hold_s + pv.move_s)
    hold_end = hold_start + pv.hold_s
    times = np.r_[0.0, np.ravel(np.c_[hold_start, hold_end])[1:]]
    idx = np.r_[0, np.repeat(np.arange(k), 2)[1:]]
    end_s = float(hold_end[-1]) + cfg.schedule.still_s
    times = np.r_[times, end_s]
    idx = np.r_[idx, k - 1]
    slerp = Slerp(times, rots[idx])
    end_ns = round(end_s * NS)
    t_phys = np.arange(0, end_ns, PHYS_DT_NS, dtype=np.int64)
    rot = slerp(t_phys.astype(np.float64) / NS)
    tip_off, blue, C, b = _tool_truth(cfg)
    s_rng = rng_for(seed, RNG_SLIP)
    tip = np.asarray(pv.pivot_mm) + pv.slip_mm * smooth_noise(t_phys.size, 1e-3, 0.3, s_rng, 3)
    f_tool = np.zeros((t_phys.size, 3))
    f_tool[:, 2] = -pv.press_n
    defl = deflection_tool(f_tool, cfg.tool)
    commanded = tip - rot.apply(defl)
    flange = commanded - rot.apply(tip_off)
    pose, pose_lt, force, force_lt, _ = _streams(t_phys, end_ns, flange, slerp, f_tool, t0, tip_off,
                                                 cfg.robot, cfg.force, cfg.topics, seed)
    moving = np.ones(t_phys.size, np.int16)
    for a, e in zip(hold_start, hold_end, strict=True):
        moving[(t_phys >= round(a * NS)) & (t_phys < round(e * NS))] = 0
    moving[t_phys < round(hold_start[0] * NS)] = 0
    moving[t_phys >= round(hold_end[-1] * NS)] = 0
    intervals = {"motion": Intervals.from_runs(t_phys + t0, moving, end_ns + t0, VOCABULARY["motion"])}
    tp = pose.t_ns - t0
    truth = Truth(
        kind="pivot", tip_offset_mm=tip_off, blueprint_offset_mm=blue, compliance_mm_per_n=C,
        nonlinearity_per_n=b, intervals=intervals,
        arrays={"pivot": {"hold_t_start_ns": np.round(hold_start * NS).astype(np.int64) + t0,
                          "hold_t_end_ns": np.round(hold_end * NS).astype(np.int64) + t0,
                          "hold_orientation_xyzw": rots.as_quat()},
                "trajectory": {"t_ns": pose.t_ns.copy(), "true_tip_mm": interp_rows(tp, t_phys, tip),
                               "commanded_tip_mm": interp_rows(tp, t_phys, commanded)}},
        attrs={"seed": int(seed), "pivot_mm": list(pv.pivot_mm), "press_n": pv.press_n,
               "expected_calibration_mm": (tip_off + defl[0]).tolist(),
               "start_ns": t0, "end_ns": end_ns + t0})
    return SynthSession("pivot", pose, force, None, None, truth, force_lt, pose_lt)


def compliance_session(cfg: ComplianceConfig, seed: int) -> SynthSession:
    ap, t0 = cfg.approach, int(cfg.schedule.start_time_ns)
    rng = rng_for(seed, RNG_KNOTS)
    tip_off, blue, C, b = _tool_truth(cfg)
    n_app = max(ap.approaches, 1)
    r = np.radians(ap.tilt_max_deg) * np.sqrt(rng.uniform(0, 1, n_app))
    az = rng.uniform(0, 2 * np.pi, n_app)
    spin = rng.uniform(-np.pi, np.pi, n_app)
    rots = DOWN * Rotation.from_rotvec(np.c_[r * np.cos(az), r * np.sin(az), np.zeros(n_app)]) \
        * Rotation.from_rotvec(np.c_[np.zeros((n_app, 2)), spin])
    d = rng.normal(size=(n_app, 3))
    ax = np.arange(n_app) % 3
    d[np.arange(n_app), ax] += 3.0 * np.sign(d[np.arange(n_app), ax])
    d /= np.linalg.norm(d, axis=1)[:, None]
    contacts = np.asarray(ap.obstacle_mm) + rng.uniform(-ap.spread_mm, ap.spread_mm, (n_app, 3))
    u = rots.apply(d)  # base-frame push direction of the commanded tip
    Cinv_d = np.linalg.norm(np.linalg.solve(C, d.T).T, axis=1)
    s_max = ap.f_stop_n * (1 + b * ap.f_stop_n) / Cinv_d + 0.05  # penetration reaching f_stop
    t_in = (ap.free_mm + s_max) / ap.speed_mm_s
    # knots per approach: start (free), deepest, back out; pause moves between approaches
    times, tips, ridx = [], [], []
    t = cfg.schedule.still_s
    for a in range(n_app):
        start = contacts[a] - ap.free_mm * u[a]
        deep = contacts[a] + s_max[a] * u[a]
        if a == 0:
            times.append(0.0)
            tips.append(start)
            ridx.append(a)
        else:
            t += ap.pause_s
        times += [t, t + t_in[a], t + 2 * t_in[a]]
        tips += [start, deep, start]
        ridx += [a, a, a]
        t += 2 * t_in[a]
    end_s = t + cfg.schedule.still_s
    times.append(end_s)
    tips.append(tips[-1])
    ridx.append(n_app - 1)
    kt = np.asarray(times)
    slerp = Slerp(kt, rots[np.asarray(ridx)])
    end_ns = round(end_s * NS)
    t_phys = np.arange(0, end_ns, PHYS_DT_NS, dtype=np.int64)
    knots_ns = np.round(kt * NS).astype(np.int64)
    commanded = interp_rows(t_phys, knots_ns, np.asarray(tips))
    rot = slerp(t_phys.astype(np.float64) / NS)
    f_tool = np.zeros((t_phys.size, 3))
    true_tip = commanded.copy()
    in_contact = np.zeros(t_phys.size, np.int16)
    first, last = np.zeros(n_app, np.int64), np.zeros(n_app, np.int64)
    for a in range(n_app):
        w0, w1 = knots_ns[1 + 3 * a], knots_ns[3 + 3 * a]
        sel = np.flatnonzero((t_phys >= w0) & (t_phys <= w1))
        pen = (commanded[sel] - contacts[a]) @ u[a]
        sel = sel[pen > 0]
        if sel.size == 0:
            continue
        gap = rot[sel].inv().apply(contacts[a] - commanded[sel])
        f0 = np.linalg.solve(C, gap.T).T
        n0 = np.linalg.norm(f0, axis=1)
        nf = (-1 + np.sqrt(1 + 4 * b * n0)) / (2 * b) if b > 0 else n0
        f_tool[sel] = f0 * (nf / np.maximum(n0, 1e-12))[:, None]
        true_tip[sel] = contacts[a]
        in_contact[sel] = 1
        first[a], last[a] = t_phys[sel[0]] + t0, t_phys[sel[-1]] + PHYS_DT_NS + t0
    flange = commanded - rot.apply(tip_off)
    pose, pose_lt, force, force_lt, _ = _streams(t_phys, end_ns, flange, slerp, f_tool, t0, tip_off,
                                                 cfg.robot, cfg.force, cfg.topics, seed)
    contact_iv = Intervals.from_runs(t_phys + t0, in_contact, end_ns + t0, OBSTACLE_CONTACT)
    tp = pose.t_ns - t0
    truth = Truth(
        kind="compliance", tip_offset_mm=tip_off, blueprint_offset_mm=blue, compliance_mm_per_n=C,
        nonlinearity_per_n=b, intervals={"contact": contact_iv},
        arrays={"approaches": {"t_start_ns": first, "t_end_ns": last, "contact_mm": contacts,
                               "direction_tool": d, "orientation_xyzw": rots.as_quat()},
                "trajectory": {"t_ns": pose.t_ns.copy(),
                               "true_tip_mm": interp_rows(tp, t_phys, true_tip),
                               "commanded_tip_mm": interp_rows(tp, t_phys, commanded)}},
        attrs={"seed": int(seed), "f_stop_n": ap.f_stop_n, "approaches": n_app,
               "start_ns": t0, "end_ns": end_ns + t0})
    labels = LabelLog(contact_iv.t_start_ns.copy(), contact_iv.codes.copy(), OBSTACLE_CONTACT)
    return SynthSession("compliance", pose, force, None, labels, truth, force_lt, pose_lt)
