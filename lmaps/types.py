"""Boundary records: the in-memory form of every recorded stream.

Readers in :mod:`lmaps.formats` return these, the core computes on them. Each record is a
frozen dataclass of numpy arrays whose shapes, dtypes and units are checked on construction,
so a record that exists is a record that can be used.

Conventions: time stamps are int64 nanoseconds on one clock; lengths are millimetres;
quaternions are unit quaternions in x, y, z, w order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError


def _check_times(t_ns: NDArray[np.int64], what: str) -> None:
    if t_ns.ndim != 1:
        raise InputError(f"{what}: time stamps must be one-dimensional, got shape {t_ns.shape}")
    if t_ns.dtype != np.int64:
        raise InputError(f"{what}: time stamps must be int64 nanoseconds, got {t_ns.dtype}")
    if t_ns.size > 1:
        back = np.flatnonzero(np.diff(t_ns) < 0)
        if back.size:
            i = int(back[0])
            raise InputError(
                f"{what}: time stamps go backwards at sample {i + 1} "
                f"({int(t_ns[i])} ns -> {int(t_ns[i + 1])} ns)"
            )


def _check_values(values: NDArray[np.float64], n: int, cols: int, what: str) -> None:
    if values.shape != (n, cols):
        raise InputError(f"{what}: expected shape ({n}, {cols}), got {values.shape}")
    if not np.all(np.isfinite(values)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise InputError(f"{what}: non-finite value (NaN or inf) at sample {bad}")


@dataclass(frozen=True)
class ForceLog:
    """Force/torque samples.

    t_ns : (N,) int64, nanoseconds, non-decreasing
    force : (N, 3) float64, newtons, in ``frame_id``
    torque : (N, 3) float64, newton-metres, in ``frame_id``
    """

    t_ns: NDArray[np.int64]
    force: NDArray[np.float64]
    torque: NDArray[np.float64]
    frame_id: str = "sensor"

    def __post_init__(self) -> None:
        _check_times(self.t_ns, "force")
        _check_values(self.force, self.t_ns.size, 3, "force")
        _check_values(self.torque, self.t_ns.size, 3, "torque")


@dataclass(frozen=True)
class PoseLog:
    """Poses of ``child_frame_id`` in ``frame_id``.

    t_ns : (N,) int64, nanoseconds, non-decreasing
    position : (N, 3) float64, millimetres
    orientation : (N, 4) float64, unit quaternions x, y, z, w
    """

    t_ns: NDArray[np.int64]
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    frame_id: str = "base"
    child_frame_id: str = "flange"

    def __post_init__(self) -> None:
        _check_times(self.t_ns, "pose")
        _check_values(self.position, self.t_ns.size, 3, "pose position")
        _check_values(self.orientation, self.t_ns.size, 4, "pose orientation")
        if self.t_ns.size:
            norm = np.linalg.norm(self.orientation, axis=1)
            bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-3)
            if bad.size:
                raise InputError(
                    f"pose orientation: quaternion {int(bad[0])} has norm {norm[bad[0]]:.6g}, "
                    "expected a unit quaternion (x, y, z, w)"
                )


@dataclass(frozen=True)
class AudioLog:
    """A mono audio track.

    samples : (N,) float32, full scale = 1.0
    sample_rate : samples per second (exact, integer)
    t0_ns : time stamp of the first sample, nanoseconds
    """

    samples: NDArray[np.float32]
    sample_rate: int
    t0_ns: int = 0

    def __post_init__(self) -> None:
        if self.samples.ndim != 1:
            raise InputError(f"audio: expected mono samples (N,), got shape {self.samples.shape}")
        if self.sample_rate <= 0:
            raise InputError(f"audio: sample rate must be positive, got {self.sample_rate}")

    @property
    def duration_s(self) -> float:
        return self.samples.size / self.sample_rate


@dataclass(frozen=True)
class LabelLog:
    """A sequence of labelled events (a label topic, ground-truth states, classifier output).

    t_ns : (N,) int64, nanoseconds, non-decreasing
    codes : (N,) int16, indices into ``names``
    names : the label names, ``names[code]``
    """

    t_ns: NDArray[np.int64]
    codes: NDArray[np.int16]
    names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        _check_times(self.t_ns, "labels")
        if self.codes.shape != self.t_ns.shape:
            raise InputError(f"labels: {self.codes.shape} codes for {self.t_ns.shape} times")
        if self.codes.size and (self.codes.min() < 0 or self.codes.max() >= len(self.names)):
            raise InputError(f"labels: codes outside the name table of {len(self.names)} names")
