"""The room microphone: spindle tone and harmonics, motor whine, robot motion noise,
broadband bone-contact noise, tool resonance episodes, room noise and mains hum.

Envelopes come from the 1 kHz physics clock and are interpolated to the audio rate; every
component is generated for the whole track at once. The result is clipped to [-1, 1] and
quantised to 16 bit (returned as float32 = int16 / 32768, the readers' convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.synthesis.config import AudioParams, SpindleParams
from lmaps.synthesis.signals import NS, lowpass, smooth_noise

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class AudioScene:
    """Envelopes on the physics clock (``t_ns`` from the session start, (M,) each).

    miller : 0/1; speed_mm_s : tool speed; moving : 0/1; bone_mrr : bone removal, mm^3/s;
    dura : 0/1 in dura; force_n : cutting-force magnitude;
    episodes : resonance (start s, end s, frequency Hz)
    """

    t_ns: NDArray[np.int64]
    miller: F64
    speed_mm_s: F64
    moving: F64
    bone_mrr: F64
    dura: F64
    force_n: F64
    episodes: tuple[tuple[float, float, float], ...]


def _band_noise(n: int, fs: int, lo: float, hi: float, rng: np.random.Generator) -> F64:
    from scipy.signal import butter, sosfilt

    sos = butter(4, [lo, min(hi, 0.45 * fs)], btype="bandpass", fs=fs, output="sos")
    w = rng.normal(0.0, 1.0, n)
    y = sosfilt(sos, w)
    out: F64 = np.asarray(y / max(float(np.std(y)), 1e-12), dtype=np.float64)
    return out


def _pink(n: int, rng: np.random.Generator) -> F64:
    """Approximately 1/f noise (Kellet's three-pole filter), unit variance."""
    from scipy.signal import lfilter

    b = [0.049922035, -0.095993537, 0.050612699, -0.004408786]
    a = [1.0, -2.494956002, 2.017265875, -0.522189400]
    y = lfilter(b, a, rng.normal(0.0, 1.0, n))
    out: F64 = np.asarray(y / max(float(np.std(y)), 1e-12), dtype=np.float64)
    return out


def spindle_rpm(scene: AudioScene, sp: SpindleParams, rng: np.random.Generator) -> F64:
    """Spindle speed on the physics clock: first-order spin-up/run-down, load drop, wander."""
    dt = float(scene.t_ns[1] - scene.t_ns[0]) / NS if scene.t_ns.size > 1 else 1e-3
    target = sp.rpm * scene.miller * (1.0 - sp.load_drop_per_n * scene.force_n)
    rpm = lowpass(target, dt, sp.spinup_s)
    rpm = rpm * (1.0 + sp.rpm_wander * smooth_noise(rpm.size, dt, 0.5, rng))
    out: F64 = np.maximum(rpm, 0.0)
    return out


def synthesize_audio(scene: AudioScene, ap: AudioParams, sp: SpindleParams,
                     rng: np.random.Generator) -> tuple[NDArray[np.float32], F64]:
    """(samples float32 16-bit quantised, rpm on the physics clock)."""
    fs = int(ap.sample_rate)
    rpm = spindle_rpm(scene, sp, rng)
    dur = float(scene.t_ns[-1] + (scene.t_ns[1] - scene.t_ns[0])) / NS
    n = round(dur * fs)
    t = np.arange(n) / fs
    tp = scene.t_ns.astype(np.float64) / NS

    def env(x: F64) -> F64:
        return np.interp(t, tp, x)

    f0 = env(rpm) / 60.0
    phase = 2 * np.pi * np.cumsum(f0) / fs
    level = (env(rpm) / max(sp.rpm, 1.0)) ** 2
    tone_gain = ap.spindle_amp * level * (1.0 - ap.dura_damping * env(scene.dura))
    spindle = np.sin(phase)
    for h, a in enumerate(ap.harmonics, start=2):
        spindle += a * np.sin(h * phase + rng.uniform(0, 2 * np.pi))
    x = tone_gain * spindle
    x += ap.motor_whine_amp * level * np.sin(14 * phase + rng.uniform(0, 2 * np.pi))

    motion_gain = env(scene.moving) * ap.motion_floor + ap.motion_amp * env(scene.speed_mm_s) / 100.0
    x += motion_gain * _band_noise(n, fs, 80.0, 1500.0, rng)

    crackle = np.exp(0.6 * smooth_noise(n, 1.0 / fs, 0.01, rng))
    bone_gain = np.minimum(ap.bone_amp * np.sqrt(env(scene.bone_mrr)), ap.bone_max) * env(scene.miller)
    x += bone_gain * crackle * _band_noise(n, fs, 1000.0, 16000.0, rng)

    for a, b, fr in scene.episodes:
        i0, i1 = int(a * fs), min(int(b * fs), n)
        if i1 <= i0:
            continue
        tt = t[i0:i1] - t[i0]
        ramp = np.minimum(1.0, np.minimum(tt, tt[-1] - tt) / 0.05)
        wob = 1.0 + 0.004 * np.sin(2 * np.pi * 3.0 * tt)
        ph = 2 * np.pi * np.cumsum(fr * wob) / fs
        am = 1.0 + 0.5 * np.sin(phase[i0:i1])  # sidebands at the spindle frequency
        x[i0:i1] += ap.resonance_amp * ramp * am * (np.sin(ph) + 0.3 * np.sin(2 * ph))

    x += ap.room_amp * _pink(n, rng)
    x += ap.hum_amp * (np.sin(2 * np.pi * 50 * t) + 0.5 * np.sin(2 * np.pi * 100 * t)
                       + 0.25 * np.sin(2 * np.pi * 150 * t))
    x *= ap.gain
    q = np.round(np.clip(x, -1.0, 1.0) * 32767.0) / 32768.0  # int16 / 32768, as readers do
    return q.astype(np.float32), rpm
