"""Fusion of the force and audio timelines into one contact-state timeline for the map.

1. Each source's labels are mapped onto the map's label table (unknown, empty, bone, dura).
   The defaults (ours; the paper is silent):

   ========================  ==========  =====================================================
   source label              map label   why
   ========================  ==========  =====================================================
   force ``off``             empty       no contact load: the tool is in free space, whether
                                         the miller turns or not
   force ``air``             empty       milling without contact
   force ``bone``/``dura``   bone/dura
   audio ``motion``          unknown     a still miller makes no sound in contact either, so
                                         silence says nothing about the tool's surroundings
   audio ``milling``         empty       milling noise without contact
   audio ``bone``            bone
   audio ``resonance``       unknown     resonance masks the contact sound
   ``unknown`` (rejected)    unknown
   ========================  ==========  =====================================================

2. Time alignment: the output has one result at every time stamp of any source (after each
   source's ``offset``, for a known latency). A source's result holds from its time stamp
   until its next one, at most ``hold`` seconds; beyond that the source says unknown.
3. Hierarchy: at each time the highest-ranked mapped label wins (bone > dura > empty >
   unknown, the map's ranks), so one sensor's unknown never hides the other's knowledge
   and any sensor's bone is kept.
4. Optional median smoothing over ``smooth`` results (odd), on the rank order of labels.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError, LabelError
from lmaps.mapping.labels import UNKNOWN, LabelTable
from lmaps.sensing.timeline import Timeline

FORCE_TO_MAP: dict[str, str] = {"off": "empty", "air": "empty", "bone": "bone", "dura": "dura",
                                "unknown": "unknown"}
AUDIO_TO_MAP: dict[str, str] = {"motion": "unknown", "milling": "empty", "bone": "bone",
                                "resonance": "unknown", "unknown": "unknown"}
TRUTH_TO_MAP: dict[str, str] = {"air": "empty", "bone": "bone", "dura": "dura"}
#: largest offset or hold accepted, in seconds (about 31 years; nanoseconds fit in int64)
MAX_SECONDS = 1e9


def label_lookup(names: Sequence[str], mapping: Mapping[str, str], table: LabelTable,
                 what: str = "timeline") -> NDArray[np.int64]:
    """``source code -> map code``; a name missing from the mapping must be a map label."""
    out = []
    for n in names:
        target = mapping.get(n, n)
        if target not in table.names:
            raise LabelError(f"{what}: label {n!r} maps to {target!r}, which is not in the map's "
                             f"label table {list(table.names)}; give a mapping for it")
        out.append(table.code(target))
    return np.asarray(out, dtype=np.int64)


def to_map_labels(tl: Timeline, mapping: Mapping[str, str], table: LabelTable | None = None
                  ) -> Timeline:
    """One timeline's labels expressed in the map's label table."""
    tab = table or LabelTable.default()
    lut = label_lookup(tl.names, mapping, tab)
    return Timeline(tl.t_ns, lut[tl.codes].astype(np.int16), tl.score, tab.names)


def median_by_rank(codes: NDArray[np.integer], table: LabelTable, size: int) -> NDArray[np.int16]:
    """Median filter of label codes over ``size`` samples, on the hierarchy's rank order."""
    if size <= 1 or codes.size == 0:
        return codes.astype(np.int16)
    if size % 2 == 0:
        raise LabelError(f"median smoothing needs an odd window, got {size}")
    from scipy.ndimage import median_filter

    by_rank = table.by_rank()
    pos = np.empty_like(by_rank)
    pos[by_rank] = np.arange(by_rank.size)
    smoothed = median_filter(pos[codes.astype(np.int64)], size=size, mode="nearest")
    out: NDArray[np.int16] = by_rank[smoothed].astype(np.int16)
    return out


def _checked(n: int, mappings: Sequence[Mapping[str, str]], offsets_s: Sequence[float] | None,
             hold_s: float) -> list[float]:
    """The time offsets (s) of ``n`` timelines, once the mappings, offsets and hold are checked."""
    if len(mappings) != n:
        raise LabelError(f"{n} timelines but {len(mappings)} label mappings")
    offs = [0.0] * n if offsets_s is None else [float(o) for o in offsets_s]
    if len(offs) != n:
        raise InputError(f"fuse: {n} timelines but {len(offs)} time offsets")
    for k, o in enumerate(offs):
        if not (np.isfinite(o) and abs(o) <= MAX_SECONDS):
            raise InputError(f"fuse: the time offset of timeline {k + 1} must be a finite number "
                             f"of seconds (at most {MAX_SECONDS:g} in magnitude), got {o}")
    if not (np.isfinite(hold_s) and 0 <= hold_s <= MAX_SECONDS):
        raise InputError(f"fuse: the hold must be a finite, non-negative number of seconds (at "
                         f"most {MAX_SECONDS:g}), got {hold_s}")
    return offs


def fuse(timelines: Sequence[Timeline], mappings: Sequence[Mapping[str, str]], *,
         table: LabelTable | None = None, hold_s: float = 0.2,
         offsets_s: Sequence[float] | None = None, smooth: int = 1) -> Timeline:
    """One timeline on the map's label table from several classifier timelines."""
    tab = table or LabelTable.default()
    offs = _checked(len(timelines), mappings, offsets_s, hold_s)
    shifted = [tl.t_ns + np.int64(round(o * 1e9)) for tl, o in zip(timelines, offs, strict=True)]
    times = np.unique(np.concatenate(shifted)) if shifted else np.zeros(0, np.int64)
    hold = np.int64(round(hold_s * 1e9))
    ranks = tab.rank_array()
    best = np.full(times.size, UNKNOWN, np.int64)
    score = np.full(times.size, np.nan, np.float32)
    for tl, ts, mp in zip(timelines, shifted, mappings, strict=True):
        lut = label_lookup(tl.names, mp, tab)
        i = np.searchsorted(ts, times, side="right") - 1
        ok = i >= 0
        j = np.where(ok, i, 0)
        ok &= (times - ts[j] <= hold) if ts.size else False
        mapped = np.where(ok, lut[tl.codes[j]] if ts.size else UNKNOWN, UNKNOWN)
        win = ranks[mapped] > ranks[best]
        best = np.where(win, mapped, best)
        if ts.size:
            score = np.where(win, tl.score[j], score).astype(np.float32)
    codes = median_by_rank(best, tab, smooth)
    return Timeline(times.astype(np.int64), codes, score, tab.names)


class _Source:
    """One timeline read in blocks: the samples not yet behind the fused output (and the last
    one before it, which holds into it)."""

    def __init__(self, blocks: Iterable[Timeline], offset_ns: int) -> None:
        self._blocks = iter(blocks)
        self.offset = np.int64(offset_ns)
        self.t = np.zeros(0, np.int64)
        self.codes = np.zeros(0, np.int16)
        self.score = np.zeros(0, np.float32)
        self.done = False

    def pull(self) -> None:
        while not self.done:
            b = next(self._blocks, None)
            if b is None:
                self.done = True
                return
            if b.t_ns.size:
                self.t = np.concatenate([self.t, b.t_ns + self.offset])
                self.codes = np.concatenate([self.codes, b.codes])
                self.score = np.concatenate([self.score, b.score])
                return

    def keep_before(self, cut: int) -> None:
        """Forget every sample but the last one earlier than ``cut`` and those after it."""
        i = max(0, int(np.searchsorted(self.t, cut, side="left")) - 1)
        self.t, self.codes, self.score = self.t[i:], self.codes[i:], self.score[i:]


class _Median:
    """:func:`median_by_rank` over a stream: each value waits for the ``size // 2`` after it;
    the ``size // 2`` before it are kept from the values already given out."""

    def __init__(self, table: LabelTable, size: int) -> None:
        self.size, self.h, self.table = size, size // 2, table
        self.before = np.zeros(0, np.int16)
        self.wait: list[NDArray[Any]] = [np.zeros(0, np.int16), np.zeros(0, np.int64), np.zeros(0, np.float32)]

    def push(self, codes: NDArray[np.int16], times: NDArray[np.int64], score: NDArray[np.float32], last: bool
             ) -> tuple[NDArray[np.int16], NDArray[np.int64], NDArray[np.float32]]:
        if self.size <= 1:
            return codes, times, score
        c, t, s = (np.concatenate([w, x]) for w, x in zip(self.wait, (codes, times, score), strict=True))
        n_out = c.size if last else max(0, c.size - self.h)
        if n_out == 0:
            self.wait = [c, t, s]
            return c[:0], t[:0], s[:0]
        # the whole stream's median at these positions: all of their windows are inside
        # (before + c), or reach the stream's ends, which the filter pads as the whole one does
        smoothed = median_by_rank(np.concatenate([self.before, c]), self.table, self.size)[self.before.size:]
        out = smoothed[:n_out]
        self.before = np.concatenate([self.before, c[:n_out]])[-self.h:]
        self.wait = [c[n_out:], t[n_out:], s[n_out:]]
        return out, t[:n_out], s[:n_out]


def fuse_blocks(sources: Sequence[Iterable[Timeline]], names: Sequence[Sequence[str]],
                mappings: Sequence[Mapping[str, str]], *, table: LabelTable | None = None, hold_s: float = 0.2,
                offsets_s: Sequence[float] | None = None, smooth: int = 1) -> Iterator[Timeline]:
    """:func:`fuse` over timelines read in blocks (``sources``, each with its label table in
    ``names``): the fused timeline in blocks, equal to :func:`fuse` on the whole timelines;
    memory holds a few blocks whatever the timelines' length."""
    tab = table or LabelTable.default()
    offs = _checked(len(sources), mappings, offsets_s, hold_s)
    luts = [label_lookup(n, mp, tab) for n, mp in zip(names, mappings, strict=True)]
    if smooth > 1 and smooth % 2 == 0:
        raise LabelError(f"median smoothing needs an odd window, got {smooth}")
    hold = np.int64(round(hold_s * 1e9))
    ranks = tab.rank_array()
    src = [_Source(s, round(o * 1e9)) for s, o in zip(sources, offs, strict=True)]
    median = _Median(tab, smooth)
    start: int | None = None  # every time before this one is out
    while True:
        for s in src:
            if not s.done and (s.t.size == 0 or (start is not None and s.t[-1] < start)):
                s.pull()
        waiting = [int(s.t[-1]) for s in src if not s.done]
        if any(not s.done and s.t.size == 0 for s in src):
            continue
        cut = min(waiting) if waiting else None  # later samples may still share this time
        new = [s.t[(s.t >= start) if start is not None else slice(None)] for s in src]
        times = np.unique(np.concatenate(new)) if new else np.zeros(0, np.int64)
        if cut is not None:
            times = times[times < cut]
        best = np.full(times.size, UNKNOWN, np.int64)
        score = np.full(times.size, np.nan, np.float32)
        for s, lut in zip(src, luts, strict=True):
            i = np.searchsorted(s.t, times, side="right") - 1
            ok = i >= 0
            j = np.where(ok, i, 0)
            ok &= (times - s.t[j] <= hold) if s.t.size else False
            mapped = np.where(ok, lut[s.codes[j]] if s.t.size else UNKNOWN, UNKNOWN)
            win = ranks[mapped] > ranks[best]
            best = np.where(win, mapped, best)
            if s.t.size:
                score = np.where(win, s.score[j], score).astype(np.float32)
        codes, t_out, s_out = median.push(best.astype(np.int16), times.astype(np.int64), score, cut is None)
        if t_out.size:
            yield Timeline(t_out, codes.astype(np.int16), s_out, tab.names)
        if cut is None:
            return
        start = cut
        for s in src:
            s.keep_before(cut)
        # read on: the source holding the cut needs its next block
        for s in src:
            if not s.done and int(s.t[-1]) == cut:
                s.pull()
