"""The removal projection (issue 17): the cutting force says how much of what the tool cut
was material, and its direction roughly where.

Every voxel is cut by one entry, the first whose tool body covers it (the reading votes'
cut, :meth:`lmaps.mapping.votes.VoteCounter.cut_entries`). The cutting force grows with the
material removal rate, ``|F| = c rate^p`` (specific cutting energy; Kienzle's law in
machining gives ``p`` below 1), so the force over a short window says how many of the voxels
cut then were material. A reading alone cannot say it: the sensor reports the dominant label
inside the tool, and every voxel the tool's body cut while it read bone is bone in the PTM,
the air above the bone as much as the bone below. The force on the tool points from the
material to the tool, so the material of a cut lies against it.

The projection: a voxel the PTM reads as the law's ``reading`` (bone) and that was cut stays
so only if it is among its cut's ``n`` voxels furthest against the force, where ``n`` is the
cut's share of the window's material count; the others become empty. The law counts every
material the force responds to (every label of the initial environment but empty), since
the force it is applied to comes from all of them: what it tells apart is material from air.
Every other voxel keeps its PTM label, so the TFM is the map's own. The law (``c``, ``p``) is fitted on recordings whose
initial environment is known (a phantom), like a classifier is trained on labelled ones:
:func:`fit_law`. docs/maps-beyond-the-paper.md has the derivation and the measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, UNKNOWN

__all__ = [
    "LawFit",
    "RemovalLaw",
    "against_force",
    "fit_law",
    "fit_windows",
    "keep_first",
    "material_counts",
    "material_mask",
    "material_per_entry",
    "removal_projection",
    "window_sums",
]

#: the longest gap between two entries whose force is integrated: a gap in the readings (the
#: tool lifted, a dropped stretch) removes nothing the force could speak of
MAX_STEP_S = 0.05
#: the removal rates below which a window is left out of the fit (mm^3/s): about one 1 mm
#: voxel a second, too few for the force to say anything above the sensor's noise
MIN_FIT_RATE_MM3_S = 1.0
MIN_FIT_POINTS = 20


@dataclass(frozen=True)
class RemovalLaw:
    """``|F| = c_n * rate^p``: the cutting force (N) from the material's removal rate (mm^3/s).

    window_s: the half width of the window over which the force's material count is shared
    among the cuts (s); floor_n: forces at or below it remove nothing (the sensor's noise and
    drift); reading: the map label whose readings the view empties where the force does not
    account for them (the hierarchy's dominant material, whose readings bleed into the air);
    tare_s: the force sensor's offset is its mean over the recording's first ``tare_s``
    seconds, subtracted before the magnitude (the tool hangs free at the start; 0: none)."""

    c_n: float
    p: float
    window_s: float = 0.1
    floor_n: float = 1.0
    reading: str = "bone"
    tare_s: float = 0.5

    def __post_init__(self) -> None:
        for name, v in (("c", self.c_n), ("p", self.p), ("window", self.window_s)):
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"removal law: {name} must be a positive number, got {v}")
        if not (math.isfinite(self.floor_n) and self.floor_n >= 0):
            raise InputError(f"removal law: the force floor must be a number of N >= 0, got {self.floor_n}")
        if not (math.isfinite(self.tare_s) and self.tare_s >= 0):
            raise InputError(f"removal law: the tare span must be a number of seconds >= 0, got {self.tare_s}")

    def rate_mm3_s(self, force_n: NDArray[np.float64]) -> NDArray[np.float64]:
        """The removal rate (mm^3/s) the law gives for each force magnitude (N)."""
        f = np.asarray(force_n, np.float64)
        out: NDArray[np.float64] = np.where(f > self.floor_n, (np.maximum(f, 1e-12) / self.c_n) ** (1.0 / self.p), 0.0)
        return out


@dataclass(frozen=True, eq=False)
class LawFit:
    """A fitted law, with the windows it rests on (their removal rates and forces) and the
    spread of log |F| about it."""

    law: RemovalLaw
    rate_mm3_s: NDArray[np.float64]
    force_n: NDArray[np.float64]
    log_rms: float

    @property
    def points(self) -> int:
        return int(self.rate_mm3_s.size)


def window_sums(times_s: NDArray[np.float64], x: NDArray[np.float64], half_s: float) -> NDArray[np.float64]:
    """Per entry, the sum of ``x`` over the entries within ``half_s`` seconds of it (times in
    order)."""
    t = np.asarray(times_s, np.float64)
    cs = np.r_[0.0, np.cumsum(np.asarray(x, np.float64))]
    lo = np.searchsorted(t, t - half_s, side="left")
    hi = np.searchsorted(t, t + half_s, side="right")
    out: NDArray[np.float64] = cs[hi] - cs[lo]
    return out


def _steps(times_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """The time each entry stands for (to the next one), capped at :data:`MAX_STEP_S`."""
    t = np.asarray(times_s, np.float64)
    out: NDArray[np.float64] = np.clip(np.diff(t, append=t[-1] if t.size else 0.0), 0.0, MAX_STEP_S)
    return out


def material_mask(initial: NDArray[np.uint8]) -> NDArray[np.bool_]:
    """The voxels of a known initial environment (label codes) that hold material: every
    label but empty and unknown."""
    out: NDArray[np.bool_] = (initial != EMPTY) & (initial != UNKNOWN)
    return out


def material_per_entry(cut_at: NDArray[np.int64], material: NDArray[np.bool_], n_entries: int) -> NDArray[np.float64]:
    """Per entry, how many of the voxels it cut (``cut_at``, as in :func:`removal_projection`)
    were material (``material`` (n_voxels,): e.g. :func:`material_mask` of the known initial
    environment)."""
    cut = np.flatnonzero(cut_at >= 0)
    out: NDArray[np.float64] = np.bincount(cut_at[cut], weights=np.asarray(material)[cut].astype(np.float64),
                                           minlength=n_entries).astype(np.float64)
    return out


def fit_windows(
    times_s: NDArray[np.float64],
    force_n: NDArray[np.float64],
    material_cut: NDArray[np.float64],
    voxel_mm3: float,
    window_s: float,
    floor_n: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The (removal rate mm^3/s, |F| N) pairs one recording gives the fit: per entry, the
    material voxels cut (``material_cut``, from the known initial environment) within
    ``window_s`` of it, per second, and its force; the entries under the force floor or
    cutting less than :data:`MIN_FIT_RATE_MM3_S` are left out."""
    t = np.asarray(times_s, np.float64)
    f = np.asarray(force_n, np.float64)
    if not (t.shape == f.shape == np.shape(material_cut)):
        raise InputError("removal fit: times, forces and material counts differ in length")
    span = window_sums(t, _steps(t), window_s)
    rate = window_sums(t, material_cut, window_s) * voxel_mm3 / np.maximum(span, 1e-3)
    ok = (rate >= MIN_FIT_RATE_MM3_S) & (f > floor_n)
    return rate[ok], f[ok]


def fit_law(
    rate_mm3_s: NDArray[np.float64],
    force_n: NDArray[np.float64],
    window_s: float = 0.1,
    floor_n: float = 1.0,
    reading: str = "bone",
    tare_s: float = 0.5,
) -> LawFit:
    """Fit ``log |F| = log c + p log rate`` by least squares over the windows of
    :func:`fit_windows` (of one recording or several, concatenated)."""
    rate = np.asarray(rate_mm3_s, np.float64)
    f = np.asarray(force_n, np.float64)
    if rate.size < MIN_FIT_POINTS:
        raise InputError(f"removal fit: only {rate.size} entries cut the material under a force above {floor_n} N "
                         f"(at least {MIN_FIT_POINTS} needed)")
    x, y = np.log(rate), np.log(f)
    if np.ptp(x) == 0:
        raise InputError("removal fit: every entry cut the material at the same rate; the exponent is undefined")
    p, log_c = np.polyfit(x, y, 1)
    if not p > 0:
        raise InputError(f"removal fit: the force does not grow with the removal rate (exponent {p:.3g})")
    rms = float(np.sqrt(np.mean((y - (log_c + p * x)) ** 2)))
    law = RemovalLaw(float(np.exp(log_c)), float(p), window_s, floor_n, reading, tare_s)
    return LawFit(law, rate, f, rms)


def material_counts(
    law: RemovalLaw,
    times_s: NDArray[np.float64],
    force_n: NDArray[np.float64],
    cut_sizes: NDArray[np.int64],
    voxel_mm3: float,
) -> NDArray[np.int64]:
    """Per entry, how many of the voxels it cut (``cut_sizes``) were material: the law's
    material volume over the window, shared among the window's cuts by their sizes."""
    t = np.asarray(times_s, np.float64)
    sizes = np.asarray(cut_sizes, np.float64)
    removed = law.rate_mm3_s(force_n) / voxel_mm3 * _steps(t)  # voxels of material per entry
    share = window_sums(t, removed, law.window_s) / np.maximum(window_sums(t, sizes, law.window_s), 1e-9)
    out: NDArray[np.int64] = np.rint(np.clip(share, 0.0, 1.0) * sizes).astype(np.int64)
    return out


def against_force(
    grid: Grid, cut: NDArray[np.int64], by: NDArray[np.int64], centres_mm: NDArray[np.float64],
    force_n: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Per cut voxel (flat indices ``cut``, cut by the entries ``by``), its offset from the
    entry's tool centre along the force on the tool (``force_n`` (N, 3), the map's frame):
    the most negative lie furthest against the force, where the material was."""
    f = np.asarray(force_n, np.float64)[by]
    unit = f / np.maximum(np.linalg.norm(f, axis=1), 1e-12)[:, None]
    ijk = np.stack(np.unravel_index(cut, grid.shape), axis=1)
    rel = grid.centres(ijk) - np.asarray(centres_mm, np.float64)[by]
    out: NDArray[np.float64] = np.einsum("ij,ij->i", rel, unit)
    return out


def keep_first(
    ptm: NDArray[np.uint8], cut: NDArray[np.int64], by: NDArray[np.int64], key: NDArray[np.float64],
    keep: NDArray[np.int64], reading_code: int, empty_code: int,
) -> NDArray[np.uint8]:
    """The PTM (flat) with the voxels read as ``reading_code`` emptied in every cut (the voxels
    ``cut`` with the same entry in ``by``) beyond its ``keep[entry]`` lowest ``key``; ties go
    to the lower voxel index."""
    order = np.lexsort((cut, key, by))
    by_sorted = by[order]
    rank = np.arange(order.size) - np.searchsorted(by_sorted, by_sorted)
    voxels = cut[order]
    drop = (ptm[voxels] == reading_code) & (rank >= np.asarray(keep)[by_sorted])
    out = np.array(ptm, dtype=np.uint8, copy=True)
    out[voxels[drop]] = empty_code
    return out


def removal_projection(
    ptm: NDArray[np.uint8],
    grid: Grid,
    cut_at: NDArray[np.int64],
    centres_mm: NDArray[np.float64],
    force_n: NDArray[np.float64],
    keep: NDArray[np.int64],
    reading_code: int,
    empty_code: int,
) -> NDArray[np.uint8]:
    """The PTM (flat) with the voxels read as ``reading_code`` emptied, in every cut, beyond the
    ``keep[entry]`` furthest against the force on the tool (``force_n`` (N, 3), the map's
    frame). cut_at: (n_voxels,) the entry that cut each voxel, -1 where none did
    (:meth:`~lmaps.mapping.votes.VoteCounter.cut_entries`); centres_mm (N, 3): the entries'
    tool centres."""
    cut = np.flatnonzero(cut_at >= 0)
    by = cut_at[cut]
    key = against_force(grid, cut, by, centres_mm, force_n)
    return keep_first(ptm, cut, by, key, keep, reading_code, empty_code)
