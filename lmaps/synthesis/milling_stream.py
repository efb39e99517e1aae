"""The milling session of :func:`lmaps.synthesis.milling.milling_session`, block by block.

Same configuration and seed, same streams and truth, to the last bit, for any block size;
memory bounded by the block size instead of the duration. What is held whole is what grows
with the number of path steps (the path, its schedule, the per-step removal), not with time:
about 200 bytes a step.

How the one-shot arithmetic is kept across block edges:

- the 1 kHz physics clock is cut into blocks of ``block_s``; the tip (interpolated from the
  schedule) is evaluated one sample beyond each side for the gradient and the motion flag;
  the low-pass filters carry their state, the smoothed noises draw from forks of their
  random stream (:class:`lmaps.synthesis.streaming.SmoothNoise`);
- every random stream that the one-shot code consumes in sections (e.g. the pose stream:
  stamp jitter, then position noise, then orientation noise, then latencies) is forked at
  each section's start, found by drawing (and discarding) the sections before it;
- the sensors (poses, forces, audio) of a block are sampled from the physics samples of the
  block plus the last one of the previous block, up to (excluding) the block's last physics
  sample: each sample sees the same two physics samples as in the one-shot interpolation;
- the audio's band noises are normalised by their whole-track standard deviation, computed
  beforehand over regenerated noise with numpy's own summation order
  (:class:`lmaps.synthesis.streaming.NormalisedNoise`); phases and cumulative sums carry.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.mapping.labels import EMPTY
from lmaps.mapping.shapes import ShapeSpec
from lmaps.sensing.timeline import Intervals
from lmaps.simulation.miller import true_readings_and_removal
from lmaps.synthesis.config import MillingConfig
from lmaps.synthesis.milling import (
    PHYS_DT_NS,
    RNG_AUDIO,
    RNG_FLUCT,
    RNG_FORCE,
    RNG_FSTAMP,
    RNG_POSE,
    RNG_RES,
    block_environment,
    build_schedule,
    deflection_tool,
    milling_path,
    rng_for,
    tool_orientation,
)
from lmaps.synthesis.records import VOCABULARY, EnvironmentTruth, Truth
from lmaps.synthesis.signals import NS, VaryingRateStamps, interp_rows, poisson_episodes
from lmaps.synthesis.streaming import (
    T_MAX,
    Lowpass,
    NormalisedNoise,
    SmoothNoise,
    SynthBlock,
    SynthStream,
    fork,
    skip_normals,
)
from lmaps.types import ForceLog, LabelLog, PoseLog

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
I16 = NDArray[np.int16]

#: default block: seconds of simulated time made and written at a time
BLOCK_S = 4.0

__all__ = ["BLOCK_S", "milling_stream"]


class _Runs:
    """Intervals.from_runs of a sampled state fed block by block."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.last: int | None = None
        self.t: list[I64] = []
        self.c: list[I16] = []

    def feed(self, t_ns: I64, codes: I16) -> tuple[I64, I16]:
        """Append a block; returns the runs that start in it."""
        c = np.asarray(codes, dtype=np.int16)
        if c.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int16)
        change = np.r_[c[0] != self.last if self.last is not None else True, c[1:] != c[:-1]]
        idx = np.flatnonzero(change)
        ts, cs = np.asarray(t_ns, np.int64)[idx], c[idx]
        self.t.append(ts)
        self.c.append(cs)
        self.last = int(c[-1])
        return ts, cs

    def intervals(self, t_end_ns: int) -> Intervals:
        t = np.concatenate(self.t) if self.t else np.zeros(0, np.int64)
        c = np.concatenate(self.c) if self.c else np.zeros(0, np.int16)
        if c.size == 0:
            e = np.zeros(0, np.int64)
            return Intervals(e, e.copy(), np.zeros(0, np.int16), self.names)
        t_end = np.r_[t[1:], np.int64(t_end_ns)].astype(np.int64)
        return Intervals(t, t_end, c, self.names)


class _Queue:
    """Sorted stamps made chunk by chunk; taken in order up to a limit."""

    def __init__(self, chunks: Iterator[I64]) -> None:
        self._chunks = chunks
        self._buf = np.zeros(0, np.int64)
        self._done = False

    def take_before(self, limit: int) -> I64:
        while not self._done and (self._buf.size == 0 or self._buf[-1] < limit):
            nxt = next(self._chunks, None)
            if nxt is None:
                self._done = True
            else:
                self._buf = np.concatenate([self._buf, nxt])
        k = int(np.searchsorted(self._buf, limit, side="left"))
        out, self._buf = self._buf[:k], self._buf[k:]
        return out


def _sections(rng: np.random.Generator, sizes: list[int]) -> list[np.random.Generator]:
    """Forks of ``rng`` at the start of consecutive sections of ``sizes`` normal draws each;
    the last fork is at the end of the last section."""
    out = [fork(rng)]
    for k in sizes:
        skip_normals(rng, k)
        out.append(fork(rng))
    return out


def _band(fs: int, lo: float, hi: float) -> Callable[[], Callable[[F64], F64]]:
    from scipy.signal import butter, sosfilt

    sos = butter(4, [lo, min(hi, 0.45 * fs)], btype="bandpass", fs=fs, output="sos")

    def make() -> Callable[[F64], F64]:
        zi = np.zeros((sos.shape[0], 2))

        def filt(x: F64) -> F64:
            nonlocal zi
            y, zi = sosfilt(sos, x, zi=zi)
            return np.asarray(y, dtype=np.float64)
        return filt
    return make


def _pink() -> Callable[[F64], F64]:
    from scipy.signal import lfilter

    b = [0.049922035, -0.095993537, 0.050612699, -0.004408786]
    a = [1.0, -2.494956002, 2.017265875, -0.522189400]
    zi = np.zeros(3)

    def filt(x: F64) -> F64:
        nonlocal zi
        y, zi = lfilter(b, a, x, zi=zi)
        return np.asarray(y, dtype=np.float64)
    return filt


def _first_at_or_after(t_s: float, fs: int) -> int:
    """The first audio sample index i with i / fs >= t_s (as the float comparison says)."""
    i = max(int(np.floor(t_s * fs)) - 1, 0)
    while np.float64(i) / fs < t_s:
        i += 1
    while i > 0 and np.float64(i - 1) / fs >= t_s:
        i -= 1
    return i


def milling_stream(cfg: MillingConfig, seed: int, *, block_s: float = BLOCK_S) -> SynthStream:
    """The session of ``milling_session(cfg, seed)`` as blocks of ``block_s`` simulated
    seconds (the ``trajectory``, ``force_true`` and ``spindle`` truth arrays in the blocks)."""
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
    del removal, cut, final
    bone, dura = env.labels.code("bone"), env.labels.code("dura")

    sched = build_schedule(cfg, path, seed)
    t0 = int(cfg.schedule.start_time_ns)
    end_ns = int(sched.end_ns)
    m = -(-end_ns // PHYS_DT_NS)  # len(np.arange(0, end_ns, PHYS_DT_NS))
    dt_s = PHYS_DT_NS / NS
    t_steps = sched.t_ns[sched.path_slice]
    start_i = np.r_[t_steps[0] - 200_000_000, t_steps[:-1]]
    start_i[0] = max(start_i[0], int(sched.t_ns[3]))
    dur_s = np.maximum(t_steps - start_i, PHYS_DT_NS) / NS
    mrr = removed * cfg.block.voxel_mm ** 3 / dur_s[:, None]  # (n, L) mm^3/s

    f = cfg.force
    robot = cfg.robot
    ap, sp = cfg.audio, cfg.spindle
    fs = int(ap.sample_rate)
    zhat = np.array([0.0, 0.0, 1.0])
    rot0 = tool_orientation(robot)
    q0 = rot0.as_quat()
    t_true = np.asarray(cfg.tool.tip_offset_mm)
    res_dir = rot0.inv().apply(zhat)

    # -- random streams, each at the start of its sections ----------------------------------
    fluct_noise = SmoothNoise(m, dt_s, 0.015, rng_for(seed, RNG_FLUCT))
    r_rng = rng_for(seed, RNG_RES)
    on_span = [(sched.miller_on_ns / NS + sp.spinup_s * 2, sched.miller_off_ns / NS)]
    episodes = poisson_episodes(on_span, cfg.resonance.rate_per_s, cfg.resonance.duration_s, r_rng,
                                cfg.resonance.min_episodes)
    freqs = r_rng.uniform(*cfg.resonance.frequency_hz, len(episodes)) if episodes else np.zeros(0)
    ep_a = np.array([round(a * NS) for a, _ in episodes], np.int64)
    ep_b = np.array([round(b * NS) for _, b in episodes], np.int64)
    # the audio samples of each episode (the one-shot code skips those with i1 <= i0)
    ep_i0 = np.array([int(a * fs) for a, _ in episodes], np.int64)
    ep_i1 = np.array([int(b * fs) for _, b in episodes], np.int64)

    if robot.pose_rate_hz <= 0:
        raise InputError(f"a stream rate must be positive, got {robot.pose_rate_hz} Hz")
    period = NS / robot.pose_rate_hz
    n_pose = int(np.floor(end_ns / period))
    p_jit, p_pos, p_wob, p_lat = _sections(rng_for(seed, RNG_POSE), [n_pose, 3 * n_pose, 3 * n_pose])

    def pose_chunks(size: int = 1 << 16) -> Iterator[I64]:
        for i0 in range(0, n_pose, size):
            i1 = min(i0 + size, n_pose)
            base = 0 + np.round(np.arange(i0, i1) * period).astype(np.int64)
            jit = np.clip(p_jit.normal(0.0, robot.stamp_jitter_ns, i1 - i0), -0.4 * period, 0.4 * period)
            t = (base + np.round(jit).astype(np.int64)).astype(np.int64)
            yield np.clip(t, 0, end_ns - 1)

    stamps = VaryingRateStamps(0, end_ns, f.rate_min_hz, f.rate_max_hz, f.rate_change_s, f.jitter,
                               rng_for(seed, RNG_FSTAMP))
    nf = stamps.count
    f_vib, f_res, f_drift, f_noise, f_torque, f_lat = _sections(rng_for(seed, RNG_FORCE), [3 * nf] * 5)

    a_rng = rng_for(seed, RNG_AUDIO)
    rpm_noise = SmoothNoise(m, dt_s, 0.5, a_rng)
    harm_phase = [float(a_rng.uniform(0, 2 * np.pi)) for _ in ap.harmonics]
    whine_phase = float(a_rng.uniform(0, 2 * np.pi))
    n_audio = round(float((m - 1) * PHYS_DT_NS + PHYS_DT_NS) / NS * fs)
    ablock = max(int(block_s * fs), 1 << 14)
    band_lo = NormalisedNoise(n_audio, _band(fs, 80.0, 1500.0), a_rng, ablock)
    crackle_noise = SmoothNoise(n_audio, 1.0 / fs, 0.01, a_rng)
    band_hi = NormalisedNoise(n_audio, _band(fs, 1000.0, 16000.0), a_rng, ablock)
    pink = NormalisedNoise(n_audio, _pink, a_rng, ablock)

    channels = ("contact", "miller", "resonance", "motion", "force_state", "audio_state")
    runs = {k: _Runs(VOCABULARY[k]) for k in channels}
    end_abs = end_ns + t0

    step = max(round(block_s * NS / PHYS_DT_NS), 1)  # physics samples per block

    def blocks() -> Iterator[SynthBlock]:
        lp_mag = Lowpass(dt_s, f.lowpass_s)
        lp_dir = Lowpass(dt_s, f.lowpass_s)
        lp_rpm = Lowpass(dt_s, sp.spinup_s)
        poses, forces = _Queue(pose_chunks()), _Queue(stamps.chunks())
        pose_lt_max = np.iinfo(np.int64).min
        force_lt_max = np.iinfo(np.int64).min
        drift_last = np.zeros(3)
        force_t_last: I64 | None = None
        phase_sum: float | None = None
        ep_sum: dict[int, float] = {}
        a0 = 0  # next audio sample
        prev: dict[str, Any] | None = None  # the previous block's last physics sample
        lo_lat = robot.latency_ns[0]
        for j0 in range(0, m, step):
            j1 = min(j0 + step, m)
            last = j1 == m
            k = j1 - j0
            tj = np.arange(j0, j1, dtype=np.int64) * PHYS_DT_NS
            e0, e1 = max(j0 - 1, 0), min(j1 + 1, m)
            tip_e = interp_rows(np.arange(e0, e1, dtype=np.int64) * PHYS_DT_NS, sched.t_ns, sched.tip_mm)
            vel = np.gradient(tip_e, dt_s, axis=0)[j0 - e0:j0 - e0 + k]
            tip = tip_e[j0 - e0:j0 - e0 + k]
            speed = np.linalg.norm(vel, axis=1)
            nxt = np.any(np.diff(tip_e[j0 - e0:], axis=0) != 0, axis=1)
            moving = np.r_[nxt, False] if last else nxt[:k]

            step_of = np.searchsorted(t_steps, tj, side="left")
            in_path = (step_of < n) & (tj >= start_i[np.minimum(step_of, n - 1)])
            ks = np.minimum(step_of, n - 1)
            mrr_bone = np.where(in_path, mrr[ks, bone], 0.0)
            mrr_dura = np.where(in_path, mrr[ks, dura], 0.0)
            contact = np.zeros(k, np.int16)
            contact[mrr_dura > 0] = 2
            contact[mrr_bone > 0] = 1
            miller = ((tj >= sched.miller_on_ns) & (tj < sched.miller_off_ns)).astype(np.int16)

            rel = np.where(contact == 1, f.fluctuation_bone,
                           np.where(contact == 2, f.fluctuation_dura, 0.0))
            fluct = np.maximum(1.0 + rel * fluct_noise(k), 0.05)
            mag = (f.k_bone * mrr_bone ** f.exponent + f.k_dura * mrr_dura ** f.exponent
                   + f.dura_contact_n * (contact == 2)) * fluct
            mag = np.maximum(lp_mag(mag), 0.0)
            feed_dir = vel / np.maximum(speed, 1e-9)[:, None]
            feed_dir[speed < 1e-6] = 0.0
            direction = (-feed_dir + f.axial_fraction * zhat
                         + f.tangential_fraction * np.cross(zhat, feed_dir))
            direction = lp_dir(direction)
            direction /= np.maximum(np.linalg.norm(direction, axis=1), 1e-9)[:, None]
            force_base = mag[:, None] * direction
            rot = Rotation.from_quat(np.broadcast_to(q0, (k, 4)))
            force_tool = rot.inv().apply(force_base)
            defl_base = rot.apply(deflection_tool(force_tool, cfg.tool))
            commanded_tip = tip - defl_base
            flange = commanded_tip - rot.apply(t_true)

            resonance = np.zeros(k, np.int16)
            lo_ep = int(np.searchsorted(ep_b, tj[0], side="right"))
            hi_ep = int(np.searchsorted(ep_a, tj[-1], side="right"))
            for e in range(lo_ep, hi_ep):
                resonance[(tj >= ep_a[e]) & (tj < ep_b[e])] = 1

            target = sp.rpm * miller * (1.0 - sp.load_drop_per_n * mag)
            rpm = lp_rpm(target)
            rpm = rpm * (1.0 + sp.rpm_wander * rpm_noise(k))
            rpm = np.maximum(rpm, 0.0)

            # -- states -------------------------------------------------------------------
            force_state = np.where(miller == 1, contact + 1, 0).astype(np.int16)
            audio_state = np.where(miller == 1, np.where(contact == 1, 2, 1), 0).astype(np.int16)
            audio_state[resonance == 1] = 3
            t_abs = tj + t0
            states = {"contact": contact, "miller": miller, "resonance": resonance,
                      "motion": moving.astype(np.int16), "force_state": force_state,
                      "audio_state": audio_state}
            new_runs = {c: runs[c].feed(t_abs, v) for c, v in states.items()}
            lab_t, lab_c = new_runs["force_state"]
            labels = LabelLog(lab_t, lab_c, VOCABULARY["force_state"])

            # -- the window the sensors interpolate in: the previous last sample + this block -
            cur = {"t": tj, "tip": tip, "flange": flange, "commanded": commanded_tip,
                   "defl": defl_base, "force_tool": force_tool,
                   "miller": miller[:, None].astype(np.float64),
                   "resonance": resonance[:, None].astype(np.float64),
                   "rpm": rpm, "miller_f": miller.astype(np.float64), "speed": speed,
                   "moving_f": moving.astype(np.float64), "bone_mrr": mrr_bone,
                   "dura_f": (contact == 2).astype(np.float64), "mag": mag}
            if prev is None:
                win = cur
            else:
                win = {key: np.concatenate([prev[key], cur[key]]) for key in cur}
            prev = {key: v[-1:] for key, v in cur.items()}
            limit = T_MAX if last else int(tj[-1])  # sensors up to (excluding) this sample
            tw = win["t"]

            # -- poses ----------------------------------------------------------------------
            t_pose = poses.take_before(limit)
            npz = t_pose.size
            pos_pose = interp_rows(t_pose, tw, win["flange"])
            pos_log = pos_pose + p_pos.normal(0.0, robot.position_noise_mm, (npz, 3))
            wob = p_wob.normal(0.0, np.radians(robot.orientation_noise_deg), (npz, 3))
            if npz:
                rot_pose = Rotation.from_quat(np.broadcast_to(q0, (npz, 4)))
                q = (rot_pose * Rotation.from_rotvec(wob)).as_quat()
                q = q * np.where(q[:, 3:4] < 0, -1.0, 1.0)
                quat_log = np.asarray(q, dtype=np.float64)
            else:
                quat_log = np.zeros((0, 4))
            pose = PoseLog(t_pose + t0, pos_log, quat_log, cfg.topics.base_frame,
                           cfg.topics.flange_frame)
            lat = p_lat.integers(robot.latency_ns[0], robot.latency_ns[1] + 1, npz)
            pose_lt = np.maximum(np.maximum.accumulate(pose.t_ns + lat), pose_lt_max).astype(np.int64)
            if npz:
                pose_lt_max = int(pose_lt[-1])

            # -- force/torque -----------------------------------------------------------------
            t_force = forces.take_before(limit)
            if np.any((t_force < 0) | (t_force >= end_ns)):
                raise RuntimeError("internal: a force stamp outside the session")  # pragma: no cover
            nfz = t_force.size
            true_f = interp_rows(t_force, tw, win["force_tool"])
            on_f = interp_rows(t_force, tw, win["miller"])[:, 0] > 0.5
            res_f = interp_rows(t_force, tw, win["resonance"])[:, 0] > 0.5
            vib = f_vib.normal(0.0, 1.0, (nfz, 3)) * (f.spindle_vibration_n * on_f)[:, None]
            res = (f_res.normal(0.0, f.resonance_force_n, (nfz, 3))
                   + f.resonance_mean_n * res_dir) * res_f[:, None]
            prev_t = t_force[:1] if force_t_last is None else force_t_last
            dt_f = np.diff(t_force, prepend=prev_t).astype(np.float64) / NS
            steps = (f_drift.normal(0.0, 1.0, (nfz, 3))
                     * (f.drift_n_per_sqrt_s * np.sqrt(dt_f))[:, None])
            if force_t_last is None:
                drift = np.cumsum(steps, axis=0)
            else:
                drift = np.cumsum(np.vstack([drift_last[None, :], steps]), axis=0)[1:]
            if nfz:
                drift_last, force_t_last = drift[-1], t_force[-1:]
            noise = f_noise.normal(0.0, f.noise_n, (nfz, 3))
            measured = true_f + vib + res + drift + noise + np.asarray(f.offset_n)
            torque = (np.cross(t_true, true_f + res) / 1000.0
                      + f_torque.normal(0.0, f.torque_noise_nm, (nfz, 3)))
            force = ForceLog(t_force + t0, measured, torque, cfg.topics.force_frame)
            lat = f_lat.integers(robot.latency_ns[0], robot.latency_ns[1] + 1, nfz)
            force_lt = np.maximum(np.maximum.accumulate(force.t_ns + lat), force_lt_max).astype(np.int64)
            if nfz:
                force_lt_max = int(force_lt[-1])

            # -- audio ------------------------------------------------------------------------
            tp = tw.astype(np.float64) / NS
            a1 = n_audio if last else min(_first_at_or_after(float(tp[-1]), fs), n_audio)
            t = np.arange(a0, a1) / fs
            na = t.size

            def env(x: F64) -> F64:
                return np.interp(t, tp, x)  # noqa: B023 - used within this block only

            rpm_a = env(win["rpm"])
            f0 = rpm_a / 60.0
            csum = np.cumsum(f0) if phase_sum is None else np.cumsum(np.r_[phase_sum, f0])[1:]
            if na:
                phase_sum = float(csum[-1])
            phase = 2 * np.pi * csum / fs
            level = (rpm_a / max(sp.rpm, 1.0)) ** 2
            tone_gain = ap.spindle_amp * level * (1.0 - ap.dura_damping * env(win["dura_f"]))
            spindle = np.sin(phase)
            for h, (amp, ph0) in enumerate(zip(ap.harmonics, harm_phase, strict=True), start=2):
                spindle += amp * np.sin(h * phase + ph0)
            x = tone_gain * spindle
            x += ap.motor_whine_amp * level * np.sin(14 * phase + whine_phase)
            motion_gain = (env(win["moving_f"]) * ap.motion_floor
                           + ap.motion_amp * env(win["speed"]) / 100.0)
            x += motion_gain * band_lo(na)
            crackle = np.exp(0.6 * crackle_noise(na))
            bone_gain = (np.minimum(ap.bone_amp * np.sqrt(env(win["bone_mrr"])), ap.bone_max)
                         * env(win["miller_f"]))
            x += bone_gain * crackle * band_hi(na)
            first_ep = int(np.searchsorted(ep_i1, a0, side="right"))
            for e in range(first_ep, int(np.searchsorted(ep_i0, a1, side="left"))):
                i0, i1 = int(ep_i0[e]), min(int(ep_i1[e]), n_audio)
                lo_i, hi_i = max(i0, a0), min(i1, a1)
                if i1 <= i0 or hi_i <= lo_i:
                    continue
                ti0 = np.float64(i0) / fs
                tt = t[lo_i - a0:hi_i - a0] - ti0
                tt_last = np.float64(i1 - 1) / fs - ti0
                ramp = np.minimum(1.0, np.minimum(tt, tt_last - tt) / 0.05)
                wob_r = 1.0 + 0.004 * np.sin(2 * np.pi * 3.0 * tt)
                fw = float(freqs[e]) * wob_r
                c = np.cumsum(fw) if e not in ep_sum else np.cumsum(np.r_[ep_sum[e], fw])[1:]
                ep_sum[e] = float(c[-1])
                ph = 2 * np.pi * c / fs
                am = 1.0 + 0.5 * np.sin(phase[lo_i - a0:hi_i - a0])
                x[lo_i - a0:hi_i - a0] += ap.resonance_amp * ramp * am * (np.sin(ph) + 0.3 * np.sin(2 * ph))
            x += ap.room_amp * pink(na)
            x += ap.hum_amp * (np.sin(2 * np.pi * 50 * t) + 0.5 * np.sin(2 * np.pi * 100 * t)
                               + 0.25 * np.sin(2 * np.pi * 150 * t))
            x *= ap.gain
            q16 = np.round(np.clip(x, -1.0, 1.0) * 32767.0) / 32768.0
            a0 = a1

            # -- truth rows ---------------------------------------------------------------------
            sel = (np.arange(j0, j1) % 10) == 0
            truth_rows = {
                "trajectory": {"t_ns": pose.t_ns, "true_tip_mm": interp_rows(t_pose, tw, win["tip"]),
                               "commanded_tip_mm": interp_rows(t_pose, tw, win["commanded"]),
                               "deflection_mm": interp_rows(t_pose, tw, win["defl"])},
                "force_true": {"t_ns": force.t_ns, "force_n": true_f, "drift_n": drift},
                "spindle": {"t_ns": t_abs[sel], "rpm": rpm[sel]},
            }
            t_end = T_MAX if last else int(limit + t0 + min(lo_lat, 0))
            yield SynthBlock(t_end, pose, pose_lt, force, force_lt, q16.astype(np.float32),
                             labels, truth_rows)

    def finish() -> Truth:
        g = env.grid
        envt = EnvironmentTruth(g.origin_mm, g.voxel_mm, env.labels.names, env.labels.ranks,
                                env.volume.copy(), final_vol)
        return Truth(
            kind="milling",
            tip_offset_mm=t_true.copy(),
            blueprint_offset_mm=np.asarray(cfg.tool.blueprint_offset_mm, dtype=np.float64),
            compliance_mm_per_n=np.diag(np.asarray(cfg.tool.compliance_mm_per_n, dtype=np.float64)),
            nonlinearity_per_n=cfg.tool.nonlinearity_at_30n / 30.0,
            intervals={c: runs[c].intervals(end_abs) for c in channels},
            arrays={
                "path": {"t_ns": t_steps + t0, "tip_mm": path,
                         "removed_voxels": removed.astype(np.int32),
                         "reading": readings.astype(np.uint8)},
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

    return SynthStream("milling", blocks(), finish, fs, t0, -(-m // step))
