"""Small labelled signals with known classes, for the classifier tests.

Force: a sample rate that wanders between 25 and 200 Hz; per class a mean |F| and a noise
level that the features (mean, std over 0.1 s) separate. Audio: 44.1 kHz, per class a
distinct spectrum (tone frequencies and noise levels).
"""

from __future__ import annotations

import numpy as np

from lmaps.sensing.timeline import Intervals
from lmaps.types import AudioLog, ForceLog

FORCE_CLASSES = ("off", "air", "bone", "dura")
# per class: (mean |F| in N, noise std in N)
FORCE_LEVELS = {"off": (0.2, 0.02), "air": (0.6, 0.3), "bone": (8.0, 2.0), "dura": (2.5, 0.4)}
AUDIO_CLASSES = ("motion", "milling", "bone", "resonance")
# per class: (tone Hz, tone amplitude, noise level)
AUDIO_TONES = {"motion": (300.0, 0.02, 0.005), "milling": (2500.0, 0.2, 0.02),
               "bone": (6000.0, 0.3, 0.08), "resonance": (11000.0, 0.5, 0.02)}


def segments(classes: tuple[str, ...], seconds: float, seg_s: float, seed: int
             ) -> Intervals:
    """Back-to-back segments of ``seg_s`` seconds cycling through the classes (shuffled)."""
    rng = np.random.default_rng(seed)
    n = int(seconds / seg_s)
    order = np.concatenate([rng.permutation(len(classes)) for _ in range(n // len(classes) + 1)])[:n]
    starts = (np.arange(n) * seg_s * 1e9).astype(np.int64)
    return Intervals(starts, starts + np.int64(seg_s * 1e9), order.astype(np.int16), classes)


def force_signal(truth: Intervals, seed: int = 0) -> ForceLog:
    rng = np.random.default_rng(seed)
    end = int(truth.t_end_ns.max())
    # rate wandering 25..200 Hz
    dt = []
    t = 0.0
    while t < end / 1e9:
        rate = 112.5 + 87.5 * np.sin(2 * np.pi * t / 3.0)
        step = 1.0 / rate
        dt.append(step)
        t += step
    t_ns = (np.cumsum(dt) * 1e9).astype(np.int64)
    t_ns = t_ns[t_ns < end]
    codes = truth.codes_at(t_ns)
    mean = np.array([FORCE_LEVELS[n][0] for n in truth.names])[codes]
    sd = np.array([FORCE_LEVELS[n][1] for n in truth.names])[codes]
    mag = np.abs(mean + sd * rng.standard_normal(t_ns.size))
    d = rng.standard_normal((t_ns.size, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    force = d * mag[:, None]
    torque = 0.01 * force[:, ::-1]
    return ForceLog(t_ns, force, torque)


def audio_signal(truth: Intervals, seed: int = 0, rate: int = 44100) -> AudioLog:
    rng = np.random.default_rng(seed)
    end = int(truth.t_end_ns.max())
    n = int(end * rate // 1_000_000_000)
    t_ns = (np.arange(n, dtype=np.int64) * 1_000_000_000) // rate
    codes = truth.codes_at(t_ns)
    f = np.array([AUDIO_TONES[c][0] for c in truth.names])[codes]
    a = np.array([AUDIO_TONES[c][1] for c in truth.names])[codes]
    s = np.array([AUDIO_TONES[c][2] for c in truth.names])[codes]
    tt = np.arange(n) / rate
    x = a * np.sin(2 * np.pi * f * tt + rng.uniform(0, 6.28)) * (1 + 0.2 * rng.standard_normal(n) * 0.1)
    x += s * rng.standard_normal(n)
    return AudioLog(x.astype(np.float32), rate, 0)
