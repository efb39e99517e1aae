"""Temporal projections tau(., t) of every voxel's history, as dense label volumes.

Modes (paper-notes.md):

- ``first``: the first run's label;
- ``last``: the last run's label (TFM, the Terminal Fate Map);
- ``last_occupied``: the last run that is not empty, or empty if the history holds only
  empty (PTM, the Pre-Terminal Last-Known Map);
- ``at``: the run nearest to time t: a run covers [t_first, t_last] (distance 0 inside),
  ties go to the earlier run. Before the map's first entry (:func:`known_since`) nothing
  was known: every voxel is unknown; after its last entry the last state holds.
- ``as_of``: the map as it stood at time t, built from the entries up to t only: each
  voxel's latest run begun by t, unknown where none had begun. ``at`` looks both ways in
  time (a voxel first met a second after t is already known at t); ``as_of`` never looks
  ahead, so a sequence of ``as_of`` frames replays the map growing with the tool.

A voxel with an empty history projects to unknown in every mode.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.histories import Histories
from lmaps.mapping.labels import EMPTY, UNKNOWN

MODES = ("first", "last", "last_occupied", "at", "as_of")
ALIASES = {"ptm": "last_occupied", "tfm": "last"}


def mode_name(mode: str) -> str:
    name = ALIASES.get(mode, mode)
    if name not in MODES:
        raise InputError(f"unknown projection {mode!r}; use one of {', '.join(MODES + tuple(ALIASES))}")
    return name


def known_since(h: Histories) -> float:
    """Time (s) of the map's first entry: the earliest run; +inf for an empty map."""
    return float(h.t_first.min()) if h.n_runs else float("inf")


def run_distance(
    h: Histories, t: float | NDArray[np.float64], idx: NDArray[np.int64] | None = None
) -> NDArray[np.float64]:
    """Distance in time from t to each run's interval [t_first, t_last]."""
    tf = h.t_first if idx is None else h.t_first[idx]
    tl = h.t_last if idx is None else h.t_last[idx]
    return np.maximum(np.maximum(tf - t, t - tl), 0.0)


def nearest_runs(group: NDArray[np.int64], dist: NDArray[np.float64]) -> NDArray[np.int64]:
    """Index (into the arrays) of the smallest distance per group, earliest on ties.

    ``group`` must be sorted and runs within a group in time order.
    """
    order = np.lexsort((np.arange(dist.size), dist, group))
    first = np.ones(order.size, dtype=bool)
    g = group[order]
    first[1:] = g[1:] != g[:-1]
    return np.asarray(order[first], dtype=np.int64)


def project(h: Histories, mode: str = "last", t: float | None = None) -> NDArray[np.uint8]:
    """(n_voxels,) label codes of one temporal projection of every voxel."""
    mode = mode_name(mode)
    out = np.full(h.n_voxels, UNKNOWN, dtype=np.uint8)
    if h.n_runs == 0:
        return out
    if mode == "first":
        sel = h.first_of_voxel()
        out[h.voxel[sel]] = h.label[sel]
    elif mode == "last":
        sel = h.last_of_voxel()
        out[h.voxel[sel]] = h.label[sel]
    elif mode == "last_occupied":
        out[h.voxel] = EMPTY  # every known voxel: empty unless an occupied run exists
        occ = np.flatnonzero(h.label != EMPTY)
        if occ.size:
            v = h.voxel[occ]
            last = np.ones(occ.size, dtype=bool)
            last[:-1] = v[1:] != v[:-1]
            out[v[last]] = h.label[occ[last]]
    elif mode == "as_of":
        if t is None or not np.isfinite(t):
            raise InputError("projection 'as_of' needs a finite time t (s)")
        return next(frames_as_of(h, np.array([float(t)])))[1]
    else:
        if t is None or not np.isfinite(t):
            raise InputError("projection 'at' needs a finite time t (s)")
        if t < known_since(h):
            return out
        best = nearest_runs(h.voxel, run_distance(h, float(t)))
        out[h.voxel[best]] = h.label[best]
    return out


def change_times(h: Histories) -> NDArray[np.float64]:
    """(K,) sorted times (s) at which some voxel's label changed: the runs' starts."""
    return np.unique(h.t_first)


def frames_as_of(h: Histories, times: NDArray[np.float64]) -> Iterator[tuple[float, NDArray[np.uint8]]]:
    """(t, (n_voxels,) ``as_of`` projection) for each of the increasing ``times``, computed
    incrementally: each frame applies the runs begun since the previous one (O(runs) for all
    frames together, not per frame). The yielded array is a fresh copy per frame."""
    times = np.asarray(times, dtype=np.float64)
    if times.size and np.any(np.diff(times) < 0):
        raise InputError("frame times must be increasing")
    order = np.argsort(h.t_first, kind="stable")  # runs of a voxel stay in time order
    starts = h.t_first[order]
    state = np.full(h.n_voxels, UNKNOWN, dtype=np.uint8)
    done = 0
    for t in times.tolist():
        upto = int(np.searchsorted(starts, t, side="right"))
        if upto > done:
            sl = order[done:upto]
            # the last run per voxel among those begun in (previous frame, t]
            v = h.voxel[sl][::-1]
            _, first = np.unique(v, return_index=True)
            state[v[first]] = h.label[sl][::-1][first]
            done = upto
        yield t, state.copy()


def as_volume(flat_labels: NDArray[np.uint8], shape: tuple[int, int, int]) -> NDArray[np.uint8]:
    """A flat projection as an (nx, ny, nz) label volume."""
    return flat_labels.reshape(shape)
