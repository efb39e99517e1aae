"""What a synthetic session is: the recorded streams and the ground truth behind them.

The contact-state vocabulary (docs/synthetic-data.md) is fixed here: each channel of
``Truth.intervals`` uses exactly these names, in this order (code = index). The intervals
are :class:`lmaps.sensing.timeline.Intervals`, the record the classifiers read.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.sensing.timeline import Intervals
from lmaps.types import AudioLog, ForceLog, LabelLog, PoseLog

__all__ = ["OBSTACLE_CONTACT", "VOCABULARY", "EnvironmentTruth", "Intervals", "SynthSession", "Truth"]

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
