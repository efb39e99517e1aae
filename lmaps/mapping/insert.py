"""Data entry kernels: b_M(C, t, P, v) for one entry and for a whole timeline.

State is kept as dense per-voxel arrays of each voxel's *open* (last) run, the ``Tails``,
plus an append-only log of closed runs. Two kernels apply voxel events to that state and
give identical results:

- ``apply_entry``: the events of one entry (each voxel at most once, since active and
  passive shapes are disjoint), vectorised over the stencil;
- ``apply_sorted``: the events of many entries sorted by (voxel, entry): Optimization 2 and
  run-length compression become segment operations (cumulative sums within voxel groups).

Optimization 2 makes empty absorbing: once a voxel's last label is empty, only empty may
follow. With events sorted by voxel in entry order this is "drop every non-empty event that
comes after the voxel's first empty event, or after an open empty run".

Optimization 3 (beyond the paper, :class:`lmaps.mapping.voxel_map.MapSettings`): a passive
event on a voxel with no history is preceded by an event of the entry's reading (when the
reading is occupied): the voxel is cut before any shape guessed at it, and the reading is the
material inside the tool at that moment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.mapping.histories import RunLog
from lmaps.mapping.labels import EMPTY, UNKNOWN


@dataclass
class Tails:
    """Open run of every voxel: label (unknown = no history), first/last time, count."""

    label: NDArray[np.uint8]
    t_first: NDArray[np.float64]
    t_last: NDArray[np.float64]
    count: NDArray[np.uint32]

    @classmethod
    def empty(cls, n_voxels: int) -> Tails:
        return cls(
            np.zeros(n_voxels, dtype=np.uint8),
            np.zeros(n_voxels, dtype=np.float64),
            np.zeros(n_voxels, dtype=np.float64),
            np.zeros(n_voxels, dtype=np.uint32),
        )

    @property
    def nbytes(self) -> int:
        return self.label.nbytes + self.t_first.nbytes + self.t_last.nbytes + self.count.nbytes


def _close(tails: Tails, log: RunLog, vox: NDArray[np.int64]) -> None:
    log.append(vox, tails.label[vox], tails.t_first[vox], tails.t_last[vox], tails.count[vox])


def apply_entry(
    tails: Tails,
    log: RunLog,
    vox: NDArray[np.int64],
    lab: NDArray[np.uint8],
    t: float,
    no_refill: bool,
    passive: NDArray[np.bool_] | None = None,
    reading: int | None = None,
) -> int:
    """Enter one entry's events (distinct voxels). Returns events dropped by Optimization 2.
    ``reading`` (Optimization 3): the entry's reading, taken first by the ``passive`` voxels
    with no history."""
    if reading is not None and passive is not None and reading not in (EMPTY, UNKNOWN):
        first = vox[passive & (tails.label[vox] == UNKNOWN)]
        tails.label[first] = reading  # no run to close: the voxels had none
        tails.t_first[first] = t
        tails.t_last[first] = t
        tails.count[first] = 1
    cur = tails.label[vox]
    dropped = 0
    if no_refill:
        keep = (lab == EMPTY) | (cur != EMPTY)
        dropped = int(keep.size - np.count_nonzero(keep))
        if dropped:
            vox, lab, cur = vox[keep], lab[keep], cur[keep]
    same = cur == lab
    v_same = vox[same]
    tails.t_last[v_same] = t
    tails.count[v_same] += 1
    change = ~same
    v_new, l_new, c_new = vox[change], lab[change], cur[change]
    _close(tails, log, v_new[c_new != UNKNOWN])
    tails.label[v_new] = l_new
    tails.t_first[v_new] = t
    tails.t_last[v_new] = t
    tails.count[v_new] = 1
    return dropped


def _starts(keys: NDArray[np.int64]) -> NDArray[np.bool_]:
    s = np.empty(keys.size, dtype=bool)
    if keys.size:
        s[0] = True
        np.not_equal(keys[1:], keys[:-1], out=s[1:])
    return s


def apply_sorted(
    tails: Tails,
    log: RunLog,
    vox: NDArray[np.int64],
    lab: NDArray[np.uint8],
    t: NDArray[np.float64],
    no_refill: bool,
) -> int:
    """Enter events sorted by voxel, in entry (time) order within a voxel.

    Returns the number of events dropped by Optimization 2.
    """
    if vox.size == 0:
        return 0
    dropped = 0
    if no_refill:
        start = _starts(vox)
        gid = np.cumsum(start) - 1
        is_empty = lab == EMPTY
        c = np.cumsum(is_empty, dtype=np.int64)
        before = c - is_empty
        seen = (before - before[start][gid] > 0) | (tails.label[vox[start]][gid] == EMPTY)
        keep = is_empty | ~seen
        dropped = int(keep.size - np.count_nonzero(keep))
        if dropped:
            vox, lab, t = vox[keep], lab[keep], t[keep]
            if vox.size == 0:
                return dropped
    # Runs: a new run starts at a new voxel or a label change.
    vstart = _starts(vox)
    rstart = vstart.copy()
    rstart[1:] |= lab[1:] != lab[:-1]
    ridx = np.flatnonzero(rstart)
    rend = np.empty_like(ridx)
    rend[:-1] = ridx[1:] - 1
    rend[-1] = vox.size - 1
    r_vox = vox[ridx]
    r_lab = lab[ridx]
    r_tf = t[ridx]
    r_tl = t[rend]
    r_cnt = (rend - ridx + 1).astype(np.uint32)
    # Per voxel: its first run may continue the open run, its last run becomes the open run.
    first = np.flatnonzero(vstart[ridx])
    last = np.empty_like(first)
    last[:-1] = first[1:] - 1
    last[-1] = ridx.size - 1
    g_vox = r_vox[first]
    t_lab = tails.label[g_vox]
    merge = t_lab == r_lab[first]
    fm, gm = first[merge], g_vox[merge]
    r_tf[fm] = tails.t_first[gm]
    r_cnt[fm] += tails.count[gm]
    _close(tails, log, g_vox[~merge & (t_lab != UNKNOWN)])
    closed = np.ones(ridx.size, dtype=bool)
    closed[last] = False
    log.append(r_vox[closed], r_lab[closed], r_tf[closed], r_tl[closed], r_cnt[closed])
    tails.label[g_vox] = r_lab[last]
    tails.t_first[g_vox] = r_tf[last]
    tails.t_last[g_vox] = r_tl[last]
    tails.count[g_vox] = r_cnt[last]
    return dropped


def cut_readings(
    tails: Tails,
    vox: NDArray[np.int64],
    lab: NDArray[np.uint8],
    t: NDArray[np.float64],
    passive: NDArray[np.bool_],
    reading: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.uint8], NDArray[np.float64]]:
    """Optimization 3 on events sorted by voxel (``reading``: each event's entry's reading):
    before the first event of a voxel with no history, when it is passive and its reading is
    occupied, an event of that reading at the same time."""
    start = _starts(vox)
    take = np.flatnonzero(
        start & passive & (tails.label[vox] == UNKNOWN) & (reading != EMPTY) & (reading != UNKNOWN)
    )
    return (
        np.insert(vox, take, vox[take]),
        np.insert(lab, take, reading[take].astype(np.uint8)),
        np.insert(t, take, t[take]),
    )


def sort_events(
    entry: NDArray[np.int64], voxel: NDArray[np.int64], passive: NDArray[np.bool_], n_entries: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """Order events by (voxel, entry) with one integer sort of packed keys."""
    ebits = max(1, int(n_entries - 1).bit_length())
    if voxel.size and int(voxel.max()).bit_length() + ebits + 1 > 63:
        order = np.lexsort((entry, voxel))
        return voxel[order], entry[order], passive[order]
    key = (voxel << (ebits + 1)) | (entry << 1) | passive.astype(np.int64)
    key.sort()
    return key >> (ebits + 1), (key >> 1) & ((1 << ebits) - 1), (key & 1).astype(bool)
