"""A simulated milling session turned into the streams a robot would record.

1. The simulation (lmaps.simulation) mills the layered block along a raster or Brownian
   path of *true tip* positions: per step the voxels removed and their labels.
2. A schedule wraps the path: still with the miller off, a move in air (miller off), spin-up
   at a hover point, descent, the path, retract, run-down, a move off, still.
3. On a 1 kHz "physics" clock: the tip trajectory, the material removal rate per label, the
   cutting force (magnitude from the removal rate and the material, direction from the
   feed), resonance episodes, the spindle state.
4. The commanded flange pose removes the deflection ``(1 + b|F|) C F`` and the true tip
   offset from the true tip; the sensors sample all of it with their own clocks and noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY
from lmaps.mapping.shapes import ShapeSpec
from lmaps.sensing.timeline import Intervals
from lmaps.simulation.environment import Environment, layered_block
from lmaps.simulation.miller import true_readings_and_removal
from lmaps.simulation.paths import brownian_path, raster_path
from lmaps.synthesis.audio import AudioScene, synthesize_audio
from lmaps.synthesis.config import MillingConfig, RobotParams, ToolParams
from lmaps.synthesis.records import VOCABULARY, EnvironmentTruth, SynthSession, Truth
from lmaps.synthesis.signals import (
    NS,
    interp_rows,
    lowpass,
    poisson_episodes,
    random_walk,
    regular_stamps,
    smooth_noise,
    varying_rate_stamps,
)
from lmaps.types import AudioLog, ForceLog, LabelLog, PoseLog

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
PHYS_DT_NS = 1_000_000  # the physics clock: 1 kHz

# independent random streams per component (changing one leaves the others as they were)
RNG_PATH, RNG_FEED, RNG_FORCE, RNG_FSTAMP, RNG_POSE, RNG_RES, RNG_AUDIO, RNG_FLUCT = range(8)


def rng_for(seed: int, component: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), component])


def tool_orientation(robot: RobotParams) -> Rotation:
    """Tool pointing down (flange z to base -z), then the configured xyz tilts (deg)."""
    down = Rotation.from_euler("x", 180.0, degrees=True)
    return down * Rotation.from_euler("xyz", robot.tilt_deg, degrees=True)


def block_environment(cfg: MillingConfig) -> Environment:
    b = cfg.block
    dura = b.size_mm[2] - b.air_mm - b.bone_mm
    if dura <= 0:
        raise InputError(f"block: air {b.air_mm} + bone {b.bone_mm} mm leave no dura in "
                         f"{b.size_mm[2]} mm")
    env = layered_block(b.size_mm, b.voxel_mm, (("empty", b.air_mm), ("bone", b.bone_mm),
                                                ("dura", dura)))
    grid = Grid(b.origin_mm, env.grid.voxel_mm, env.grid.shape)
    return Environment(grid, env.labels, env.volume)


def milling_path(cfg: MillingConfig, seed: int) -> F64:
    """(N, 3) true tip positions in the base frame."""
    p, origin = cfg.path, np.asarray(cfg.block.origin_mm)
    if p.kind == "raster":
        offset = p.line_offset_mm or 0.75 * cfg.tool.diameter_mm / 2
        local = raster_path(p.lower_mm, p.upper_mm, line_offset_mm=offset, step_mm=p.step_mm,
                            layer_step_mm=p.layer_step_mm)
    elif p.kind == "brownian":
        seed_walk = int(rng_for(seed, RNG_PATH).integers(0, 2**31))
        local = brownian_path(p.lower_mm, p.upper_mm, p.brownian_steps, step_mm=p.step_mm,
                              seed=seed_walk)
    else:
        raise InputError(f"path kind must be raster or brownian, got {p.kind!r}")
    if p.max_steps > 0:
        local = local[:p.max_steps]
    out: F64 = local + origin
    return out


@dataclass(frozen=True)
class Schedule:
    """Knot times (ns, from the session start) and true tip positions, plus events."""

    t_ns: I64
    tip_mm: F64
    path_slice: slice  # knots that are simulation steps
    miller_on_ns: int
    miller_off_ns: int
    end_ns: int


def build_schedule(cfg: MillingConfig, path: F64, seed: int) -> Schedule:
    s, p = cfg.schedule, cfg.path
    rng = rng_for(seed, RNG_FEED)
    n = path.shape[0]
    seg = np.arange(n) // max(p.feed_segment_steps, 1)
    feeds = np.exp(rng.uniform(np.log(p.feed_min_mm_s), np.log(p.feed_max_mm_s), int(seg[-1]) + 1))
    step_len = np.linalg.norm(np.diff(path, axis=0, prepend=path[:1]), axis=1)
    dt = np.maximum(step_len, 0.05 * p.step_mm) / feeds[seg]
    dt[0] = 0.0
    first, last = path[0], path[-1]
    hover = first + np.array([0.0, 0.0, s.approach_mm[2]])
    far = first + np.asarray(s.approach_mm)
    up = last + np.array([0.0, 0.0, s.approach_mm[2]])
    away = up + np.array([s.approach_mm[0], s.approach_mm[1], 0.0])
    v = s.move_speed_mm_s

    def move(a: F64, b: F64) -> float:
        return float(np.linalg.norm(b - a)) / v

    t_far0 = s.still_s
    t_hover = t_far0 + move(far, hover)
    t_desc = t_hover + s.spinup_wait_s
    t_path0 = t_desc + move(hover, first)
    t_steps = t_path0 + np.cumsum(dt)
    t_up = t_steps[-1] + move(last, up)
    t_away0 = t_up + s.spindown_wait_s
    t_away = t_away0 + move(up, away)
    t_end = t_away + s.still_s
    times = np.r_[0.0, t_far0, t_hover, t_desc, t_steps, t_up, t_away0, t_away, t_end]
    tips = np.vstack([far, far, hover, hover, path, up, up, away, away])
    t_ns = np.round(times * NS).astype(np.int64)
    return Schedule(t_ns, tips, slice(4, 4 + n), round(t_hover * NS), round(t_up * NS),
                    round(t_end * NS))


def deflection_tool(force_tool: F64, tool: ToolParams) -> F64:
    """True tool-frame deflection ``(1 + b|F|) C F`` (mm) for (N, 3) tool-frame forces (N)."""
    b = tool.nonlinearity_at_30n / 30.0
    scale = 1.0 + b * np.linalg.norm(force_tool, axis=1)
    out: F64 = (force_tool * np.asarray(tool.compliance_mm_per_n)) * scale[:, None]
    return out


def encoder_noise(position: F64, rot: Rotation, robot: RobotParams, rng: np.random.Generator
                  ) -> tuple[F64, F64]:
    n = position.shape[0]
    pos = position + rng.normal(0.0, robot.position_noise_mm, (n, 3))
    wobble = Rotation.from_rotvec(rng.normal(0.0, np.radians(robot.orientation_noise_deg), (n, 3)))
    q = (rot * wobble).as_quat()
    q = q * np.where(q[:, 3:4] < 0, -1.0, 1.0)  # one hemisphere: w >= 0
    return pos, np.asarray(q, dtype=np.float64)


def log_times(t_ns: I64, robot: RobotParams, rng: np.random.Generator) -> I64:
    lo, hi = robot.latency_ns
    lat = rng.integers(lo, hi + 1, t_ns.size)
    out: I64 = np.maximum.accumulate(t_ns + lat).astype(np.int64)
    return out


def milling_session(cfg: MillingConfig, seed: int) -> SynthSession:
    """The whole milling session (streams and truth) from the configuration and seed."""
    env = block_environment(cfg)
    path = milling_path(cfg, seed)
    shapes = ShapeSpec(cfg.tool.diameter_mm, cfg.tool.active_diameter_mm)
    readings, removal = true_readings_and_removal(env, path, shapes, "tool")
    n, L = path.shape[0], len(env.labels)
    flat = env.volume.ravel()
    cut = removal < n
    removed = np.bincount(removal[cut] * L + flat[cut], minlength=n * L).reshape(n, L)
    final = flat.copy()
    final[cut] = EMPTY
    final_vol = final.reshape(env.grid.shape)
    bone, dura = env.labels.code("bone"), env.labels.code("dura")

    sched = build_schedule(cfg, path, seed)
    t0 = int(cfg.schedule.start_time_ns)
    t_phys = np.arange(0, sched.end_ns, PHYS_DT_NS, dtype=np.int64)
    m = t_phys.size
    dt_s = PHYS_DT_NS / NS
    tip = interp_rows(t_phys, sched.t_ns, sched.tip_mm)
    vel = np.gradient(tip, dt_s, axis=0)
    speed = np.linalg.norm(vel, axis=1)
    moving = np.r_[np.any(np.diff(tip, axis=0) != 0, axis=1), False]

    # removal rate per label: step i's volume over the move that ends at step i
    t_steps = sched.t_ns[sched.path_slice]
    start_i = np.r_[t_steps[0] - 200_000_000, t_steps[:-1]]
    start_i[0] = max(start_i[0], int(sched.t_ns[3]))
    dur_s = np.maximum(t_steps - start_i, PHYS_DT_NS) / NS
    mrr = removed * cfg.block.voxel_mm ** 3 / dur_s[:, None]  # (n, L) mm^3/s
    step_of = np.searchsorted(t_steps, t_phys, side="left")
    in_path = (step_of < n) & (t_phys >= start_i[np.minimum(step_of, n - 1)])
    k = np.minimum(step_of, n - 1)
    mrr_bone = np.where(in_path, mrr[k, bone], 0.0)
    mrr_dura = np.where(in_path, mrr[k, dura], 0.0)
    contact = np.zeros(m, np.int16)
    contact[mrr_dura > 0] = 2
    contact[mrr_bone > 0] = 1
    miller = ((t_phys >= sched.miller_on_ns) & (t_phys < sched.miller_off_ns)).astype(np.int16)

    f = cfg.force
    fl_rng = rng_for(seed, RNG_FLUCT)
    rel = np.where(contact == 1, f.fluctuation_bone, np.where(contact == 2, f.fluctuation_dura, 0.0))
    fluct = np.maximum(1.0 + rel * smooth_noise(m, dt_s, 0.015, fl_rng), 0.05)
    mag = (f.k_bone * mrr_bone ** f.exponent + f.k_dura * mrr_dura ** f.exponent
           + f.dura_contact_n * (contact == 2)) * fluct
    mag = np.maximum(lowpass(mag, dt_s, f.lowpass_s), 0.0)
    feed_dir = vel / np.maximum(speed, 1e-9)[:, None]
    feed_dir[speed < 1e-6] = 0.0
    zhat = np.array([0.0, 0.0, 1.0])
    direction = -feed_dir + f.axial_fraction * zhat + f.tangential_fraction * np.cross(zhat, feed_dir)
    direction = lowpass(direction, dt_s, f.lowpass_s)
    direction /= np.maximum(np.linalg.norm(direction, axis=1), 1e-9)[:, None]
    force_base = mag[:, None] * direction  # on the tool, by the environment

    rot0 = tool_orientation(cfg.robot)
    rot = Rotation.from_quat(np.broadcast_to(rot0.as_quat(), (m, 4)))
    force_tool = rot.inv().apply(force_base)
    defl_tool = deflection_tool(force_tool, cfg.tool)
    defl_base = rot.apply(defl_tool)
    commanded_tip = tip - defl_base
    t_true = np.asarray(cfg.tool.tip_offset_mm)
    flange = commanded_tip - rot.apply(t_true)

    # resonance: episodes while the miller runs
    r_rng = rng_for(seed, RNG_RES)
    on_span = [(sched.miller_on_ns / NS + cfg.spindle.spinup_s * 2, sched.miller_off_ns / NS)]
    episodes = poisson_episodes(on_span, cfg.resonance.rate_per_s, cfg.resonance.duration_s, r_rng,
                                cfg.resonance.min_episodes)
    freqs = r_rng.uniform(*cfg.resonance.frequency_hz, len(episodes)) if episodes else np.zeros(0)
    resonance = np.zeros(m, np.int16)
    for a, b in episodes:
        resonance[(t_phys >= round(a * NS)) & (t_phys < round(b * NS))] = 1

    # -- poses -------------------------------------------------------------------------------
    robot = cfg.robot
    p_rng = rng_for(seed, RNG_POSE)
    t_pose = regular_stamps(0, sched.end_ns, robot.pose_rate_hz, robot.stamp_jitter_ns, p_rng)
    t_pose = np.clip(t_pose, 0, sched.end_ns - 1)
    pos_pose = interp_rows(t_pose, t_phys, flange)
    rot_pose = Rotation.from_quat(np.broadcast_to(rot0.as_quat(), (t_pose.size, 4)))
    pos_log, quat_log = encoder_noise(pos_pose, rot_pose, robot, p_rng)
    pose = PoseLog(t_pose + t0, pos_log, quat_log, cfg.topics.base_frame, cfg.topics.flange_frame)
    pose_lt = log_times(pose.t_ns, robot, p_rng)

    # -- force/torque -----------------------------------------------------------------------
    fs_rng = rng_for(seed, RNG_FSTAMP)
    t_force = varying_rate_stamps(0, sched.end_ns, f.rate_min_hz, f.rate_max_hz, f.rate_change_s,
                                  f.jitter, fs_rng)
    t_force = t_force[(t_force >= 0) & (t_force < sched.end_ns)]
    nf = t_force.size
    f_rng = rng_for(seed, RNG_FORCE)
    true_f = interp_rows(t_force, t_phys, force_tool)
    on_f = interp_rows(t_force, t_phys, miller[:, None].astype(np.float64))[:, 0] > 0.5
    res_f = interp_rows(t_force, t_phys, resonance[:, None].astype(np.float64))[:, 0] > 0.5
    vib = f_rng.normal(0.0, 1.0, (nf, 3)) * (f.spindle_vibration_n * on_f)[:, None]
    res_dir = rot0.inv().apply(zhat)
    res = (f_rng.normal(0.0, f.resonance_force_n, (nf, 3))
           + f.resonance_mean_n * res_dir) * res_f[:, None]
    drift = random_walk(t_force, f.drift_n_per_sqrt_s, f_rng)
    noise = f_rng.normal(0.0, f.noise_n, (nf, 3))
    measured = true_f + vib + res + drift + noise + np.asarray(f.offset_n)
    torque = np.cross(t_true, true_f + res) / 1000.0 + f_rng.normal(0.0, f.torque_noise_nm, (nf, 3))
    force = ForceLog(t_force + t0, measured, torque, cfg.topics.force_frame)
    force_lt = log_times(force.t_ns, robot, f_rng)

    # -- states ------------------------------------------------------------------------------
    force_state = np.where(miller == 1, contact + 1, 0).astype(np.int16)
    audio_state = np.where(miller == 1, np.where(contact == 1, 2, 1), 0).astype(np.int16)
    audio_state[resonance == 1] = 3
    t_abs = t_phys + t0
    end_abs = int(sched.end_ns) + t0
    states = {"contact": contact, "miller": miller, "resonance": resonance,
              "motion": moving.astype(np.int16), "force_state": force_state,
              "audio_state": audio_state}
    intervals = {k: Intervals.from_runs(t_abs, v, end_abs, VOCABULARY[k]) for k, v in states.items()}
    fs_iv = intervals["force_state"]
    labels = LabelLog(fs_iv.t_start_ns.copy(), fs_iv.codes.copy(), VOCABULARY["force_state"])

    # -- audio -------------------------------------------------------------------------------
    scene = AudioScene(t_ns=t_phys, miller=miller.astype(np.float64), speed_mm_s=speed,
                       moving=moving.astype(np.float64), bone_mrr=mrr_bone,
                       dura=(contact == 2).astype(np.float64), force_n=mag,
                       episodes=tuple((a, b, float(fr)) for (a, b), fr in
                                      zip(episodes, freqs, strict=True)))
    a_rng = rng_for(seed, RNG_AUDIO)
    samples, rpm = synthesize_audio(scene, cfg.audio, cfg.spindle, a_rng)
    audio = AudioLog(samples, cfg.audio.sample_rate, t0)

    rpm_phys = rpm
    g = env.grid
    envt = EnvironmentTruth(g.origin_mm, g.voxel_mm, env.labels.names, env.labels.ranks,
                            env.volume.copy(), final_vol)
    truth = Truth(
        kind="milling",
        tip_offset_mm=t_true.copy(),
        blueprint_offset_mm=np.asarray(cfg.tool.blueprint_offset_mm, dtype=np.float64),
        compliance_mm_per_n=np.diag(np.asarray(cfg.tool.compliance_mm_per_n, dtype=np.float64)),
        nonlinearity_per_n=cfg.tool.nonlinearity_at_30n / 30.0,
        intervals=intervals,
        arrays={
            "path": {"t_ns": t_steps + t0, "tip_mm": path, "removed_voxels": removed.astype(np.int32),
                     "reading": readings.astype(np.uint8)},
            "trajectory": {"t_ns": t_pose + t0, "true_tip_mm": interp_rows(t_pose, t_phys, tip),
                           "commanded_tip_mm": interp_rows(t_pose, t_phys, commanded_tip),
                           "deflection_mm": interp_rows(t_pose, t_phys, defl_base)},
            "force_true": {"t_ns": force.t_ns.copy(), "force_n": true_f,
                           "drift_n": drift},
            "spindle": {"t_ns": t_abs[::10], "rpm": rpm_phys[::10]},
            "resonance": {"t_start_ns": np.array([round(a * NS) + t0 for a, _ in episodes], np.int64),
                          "t_end_ns": np.array([round(b * NS) + t0 for _, b in episodes], np.int64),
                          "frequency_hz": np.asarray(freqs, dtype=np.float64)},
        },
        attrs={"seed": int(seed), "path_kind": cfg.path.kind, "steps": int(n),
               "contacts": int(np.count_nonzero(readings != EMPTY)),
               "start_ns": t0, "end_ns": end_abs, "orientation_xyzw": rot0.as_quat().tolist(),
               "miller_on_ns": sched.miller_on_ns + t0, "miller_off_ns": sched.miller_off_ns + t0},
        environment=envt,
    )
    return SynthSession("milling", pose, force, audio, labels, truth, force_lt, pose_lt)
