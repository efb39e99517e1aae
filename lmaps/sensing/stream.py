"""Incremental audio classification: feed blocks of samples, get results for whole frames.

The results equal those of :meth:`AudioClassifier.classify` on the concatenated samples
(same frames, time stamps and labels), whatever the block sizes; with ``smoothing="forward"``
those of ``classify(..., "forward")`` (the HMM's filter carried from block to block: each
result from the past only, as a stream must).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.sensing.classifiers import AudioClassifier, to_timeline
from lmaps.sensing.features import Features, spectra
from lmaps.sensing.hmm import ForwardState
from lmaps.sensing.timeline import Timeline


class AudioStream:
    """Stateful framing over a stream at the model's sample rate (no resampling)."""

    def __init__(self, clf: AudioClassifier, sample_rate: int, t0_ns: int = 0, smoothing: str = "none") -> None:
        if smoothing not in ("none", "forward"):
            raise InputError(f"a stream can be smoothed forward only (each result from the past), got {smoothing!r}")
        if smoothing != "none" and (clf.chain is None or clf.emission is None):
            raise InputError("the model has no Markov chain of its classes (trained before 2026-12-25 or from "
                             "clips): retrain it from labelled sessions to smooth the stream")
        if sample_rate != clf.config.sample_rate:
            raise InputError(f"stream is sampled at {sample_rate} Hz but the model needs "
                             f"{clf.config.sample_rate} Hz; resample the input (streams are "
                             "not resampled)")
        self.clf = clf
        if clf.model.resolved_algorithm() == "kdtree":
            clf.model.search_tree()  # build the KD-tree now, not inside the first block
        self.rate = sample_rate
        self.t0_ns = int(t0_ns)
        self._buf = np.zeros(0, np.float32)
        self._buf_start = 0  # sample index of _buf[0]
        self._next_frame = 0  # index of the next frame to emit
        self.smoothing = smoothing
        self._state: ForwardState | None = None

    def feed(self, samples: NDArray[np.floating]) -> Timeline:
        """Classify every frame that the new samples complete."""
        c = self.clf.config
        self._buf = np.concatenate([self._buf, np.asarray(samples, np.float32).ravel()])
        first_sample = self._next_frame * c.hop - self._buf_start
        avail = self._buf.size - first_sample
        n = 0 if avail < c.frame else (avail - c.frame) // c.hop + 1
        if n:
            vals, valid, clipped = spectra(self._buf[first_sample:], c, count=n)
        else:
            vals = np.zeros((0, c.dim), np.float32)
            valid = clipped = np.zeros(0, bool)
        starts = (self._next_frame + np.arange(n, dtype=np.int64)) * c.hop
        t_from = self.t0_ns + (starts * 1_000_000_000) // self.rate
        t_to = self.t0_ns + ((starts + c.frame - 1) * 1_000_000_000) // self.rate
        t_mid = self.t0_ns + ((2 * starts + c.frame) * 500_000_000) // self.rate
        feats = Features(t_mid, t_from, t_to, vals, valid, clipped, c.columns())
        codes, score, self._state = self.clf.decide(feats, self.smoothing, self._state)
        self._next_frame += n
        drop = max(0, self._next_frame * c.hop - self._buf_start)
        drop = min(drop, self._buf.size)
        self._buf = self._buf[drop:]
        self._buf_start += drop
        return to_timeline(feats, codes, score, self.clf.model.names)
