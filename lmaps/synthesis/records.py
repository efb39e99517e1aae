"""What a synthetic session is: the recorded streams and the ground truth behind them.

The contact-state vocabulary (docs/synthetic-data.md) is fixed here: each channel of
``Truth.intervals`` uses exactly these names, in this order (code = index).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.types import AudioLog, ForceLog, LabelLog, PoseLog

#: channel -> label names (code = index). ``force_state`` and ``audio_state`` are derived.
VOCABULARY: dict[str, tuple[str, ...]] = {
    "contact": ("air", "bone", "dura"),
    "miller": ("off", "on"),
    "resonance": ("no", "yes"),
    "motion": ("still", "moving"),
    "force_state": ("off", "air", "bone", "dura"),
    "audio_state": ("motion", "milling", "bone", "resonance"),
}
#: the compliance session's contact channel
OBSTACLE_CONTACT = ("air", "obstacle")

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Intervals:
    """Ground-truth states as half-open intervals ``[t_start_ns, t_end_ns)``.

    t_start_ns, t_end_ns : (K,) int64 ns, sorted, non-overlapping, contiguous
    codes : (K,) int16 indices into ``names``
    """

    t_start_ns: I64
    t_end_ns: I64
    codes: NDArray[np.int16]
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        k = self.t_start_ns.shape
        if self.t_end_ns.shape != k or self.codes.shape != k or len(k) != 1:
            raise InputError("intervals: t_start_ns, t_end_ns and codes must be (K,) arrays")
        if k[0] and (np.any(self.t_end_ns < self.t_start_ns) or np.any(np.diff(self.t_start_ns) < 0)):
            raise InputError("intervals: must be sorted with t_end >= t_start")
        if k[0] and (self.codes.min() < 0 or self.codes.max() >= len(self.names)):
            raise InputError(f"intervals: codes outside the {len(self.names)} names {self.names}")

    @classmethod
    def from_runs(cls, t_ns: I64, codes: NDArray[np.integer[Any]], t_end_ns: int,
                  names: tuple[str, ...]) -> Intervals:
        """Collapse a sampled state (``codes[i]`` holds from ``t_ns[i]`` to the next sample)."""
        c = np.asarray(codes, dtype=np.int16)
        if c.size == 0:
            e = np.zeros(0, np.int64)
            return cls(e, e.copy(), np.zeros(0, np.int16), names)
        start = np.r_[0, np.flatnonzero(np.diff(c)) + 1]
        t_start = np.asarray(t_ns, dtype=np.int64)[start]
        t_end = np.r_[t_start[1:], np.int64(t_end_ns)].astype(np.int64)
        return cls(t_start, t_end, c[start], names)

    def at(self, t_ns: I64) -> NDArray[np.int16]:
        """The code holding at each time; -1 outside every interval."""
        t = np.asarray(t_ns, dtype=np.int64)
        i = np.searchsorted(self.t_start_ns, t, side="right") - 1
        ok = (i >= 0) & (t < self.t_end_ns[np.clip(i, 0, None)]) if self.codes.size else i < -1
        out = np.full(t.shape, -1, dtype=np.int16)
        out[ok] = self.codes[i[ok]]
        return out

    def events(self) -> LabelLog:
        """The interval starts as a LabelLog (a label holds until the next event)."""
        return LabelLog(self.t_start_ns.copy(), self.codes.copy(), self.names)

    def total_ns(self) -> dict[str, int]:
        d = self.t_end_ns - self.t_start_ns
        return {n: int(d[self.codes == k].sum()) for k, n in enumerate(self.names)}


@dataclass(frozen=True)
class EnvironmentTruth:
    """The simulated block before and after, on the simulation grid (base frame).

    initial, final : (nx, ny, nz) uint8 codes of ``label_names``
    """

    origin_mm: tuple[float, float, float]
    voxel_mm: float
    label_names: tuple[str, ...]
    label_ranks: tuple[int, ...]
    initial: NDArray[np.uint8]
    final: NDArray[np.uint8]


@dataclass(frozen=True)
class Truth:
    """The ground truth of a synthetic session.

    tip_offset_mm, blueprint_offset_mm : (3,) flange frame; compliance_mm_per_n : (3, 3)
    tool frame; nonlinearity : ``true deflection = (1 + nonlinearity |F|) C F`` (1/N)
    intervals : channel -> Intervals (see VOCABULARY)
    arrays : group -> name -> array (e.g. ``path/tip_mm``), documented per session kind
    attrs : scalars and short texts (e.g. ``pivot_mm``, ``seed``)
    """

    kind: str
    tip_offset_mm: F64
    blueprint_offset_mm: F64
    compliance_mm_per_n: F64
    nonlinearity_per_n: float
    intervals: Mapping[str, Intervals]
    arrays: Mapping[str, Mapping[str, NDArray[Any]]] = field(default_factory=dict)
    attrs: Mapping[str, Any] = field(default_factory=dict)
    environment: EnvironmentTruth | None = None


@dataclass(frozen=True)
class SynthSession:
    """Streams to record plus the truth. ``audio`` samples are already 16-bit quantised."""

    kind: str
    pose: PoseLog
    force: ForceLog | None
    audio: AudioLog | None
    labels: LabelLog | None
    truth: Truth
    force_log_time_ns: I64 | None = None
    pose_log_time_ns: I64 | None = None
