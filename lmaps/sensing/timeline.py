"""Classification timelines and labelled intervals: the records the classifiers exchange.

A :class:`Timeline` is what a classifier produces: one result per feature vector, with its
time stamp, a label code and a score. Its name table always starts with ``"unknown"``
(code 0), the code of rejected or unclassifiable samples, mirroring the map's label table.

:class:`Intervals` are ground truth: labelled half-open spans ``[t_start, t_end)``. Times not
covered by any interval are *unlabelled* (code -1 from :meth:`Intervals.codes_at`). It is the
one intervals record of lmaps: the classifiers' labels, the truth files and the synthetic
sessions' states all use it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.types import LabelLog

UNKNOWN_NAME = "unknown"


@dataclass(frozen=True)
class Timeline:
    """Classifier output.

    t_ns : (N,) int64 nanoseconds, non-decreasing
    codes : (N,) int16, indices into ``names``; 0 is ``"unknown"``
    score : (N,) float32, the confidence of the result (posterior, vote share), NaN if none
    names : label names, ``names[0] == "unknown"``
    """

    t_ns: NDArray[np.int64]
    codes: NDArray[np.int16]
    score: NDArray[np.float32]
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        n = self.t_ns.shape
        if self.t_ns.ndim != 1 or self.t_ns.dtype != np.int64:
            raise InputError("timeline: t_ns must be a 1-D int64 array of nanoseconds")
        if self.codes.shape != n or self.score.shape != n:
            raise InputError(f"timeline: {self.codes.shape} codes and {self.score.shape} scores "
                             f"for {n} times")
        if not self.names or self.names[0] != UNKNOWN_NAME:
            raise InputError(f"timeline: the name table must start with 'unknown', got {self.names}")
        if self.codes.size and (self.codes.min() < 0 or self.codes.max() >= len(self.names)):
            raise InputError(f"timeline: codes outside the name table of {len(self.names)} names")
        if self.t_ns.size > 1 and np.any(np.diff(self.t_ns) < 0):
            raise InputError("timeline: time stamps go backwards")

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def label_names(self) -> list[str]:
        """The label name of every result."""
        return [self.names[c] for c in self.codes.tolist()]


@dataclass(frozen=True)
class Intervals:
    """Labelled spans ``[t_start_ns, t_end_ns)``: the one record of ground-truth states,
    whether read from a truth file, a CSV, a label topic or made by the synthesis.

    t_start_ns, t_end_ns : (M,) int64 nanoseconds, ``t_end_ns >= t_start_ns``; usually sorted
        and disjoint; where intervals overlap, later ones win
    codes : (M,) int16, indices into ``names``
    """

    t_start_ns: NDArray[np.int64]
    t_end_ns: NDArray[np.int64]
    codes: NDArray[np.int16]
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        m = self.t_start_ns.shape
        if self.t_end_ns.shape != m or self.codes.shape != m or self.t_start_ns.ndim != 1:
            raise InputError("intervals: t_start, t_end and label must be 1-D of one length")
        if np.any(self.t_end_ns < self.t_start_ns):
            i = int(np.flatnonzero(self.t_end_ns < self.t_start_ns)[0])
            raise InputError(f"intervals: interval {i} ends before it starts")
        if self.codes.size and (self.codes.min() < 0 or self.codes.max() >= len(self.names)):
            raise InputError(f"intervals: label codes outside the name table {list(self.names)}")

    @classmethod
    def from_events(cls, t_ns: NDArray[np.int64], codes: NDArray[np.int16],
                    names: tuple[str, ...], end_ns: int) -> Intervals:
        """From a label topic: each event holds until the next one, the last until ``end_ns``."""
        t = np.asarray(t_ns, dtype=np.int64)
        if t.size == 0:
            return cls(t, t.copy(), np.zeros(0, np.int16), names)
        end = np.r_[t[1:], max(int(end_ns), int(t[-1]))].astype(np.int64)
        return cls(t, end, np.asarray(codes, dtype=np.int16), names)

    @classmethod
    def from_runs(cls, t_ns: NDArray[np.int64], codes: NDArray[np.integer[Any]], t_end_ns: int,
                  names: tuple[str, ...]) -> Intervals:
        """Collapse a sampled state (``codes[i]`` holds from ``t_ns[i]`` to the next sample,
        the last until ``t_end_ns``) into one interval per run of equal codes."""
        c = np.asarray(codes, dtype=np.int16)
        if c.size == 0:
            e = np.zeros(0, np.int64)
            return cls(e, e.copy(), np.zeros(0, np.int16), names)
        start = np.r_[0, np.flatnonzero(np.diff(c)) + 1]
        t_start = np.asarray(t_ns, dtype=np.int64)[start]
        t_end = np.r_[t_start[1:], np.int64(t_end_ns)].astype(np.int64)
        return cls(t_start, t_end, c[start], names)

    def codes_at(self, t_ns: NDArray[np.int64]) -> NDArray[np.int16]:
        """The label code at each time; -1 where no interval covers it."""
        t = np.asarray(t_ns, dtype=np.int64)
        out = np.full(t.shape, -1, dtype=np.int16)
        if self.codes.size == 0 or t.size == 0:
            return out
        order = np.argsort(self.t_start_ns, kind="stable")
        starts, ends, codes = self.t_start_ns[order], self.t_end_ns[order], self.codes[order]
        if np.all(starts[1:] >= ends[:-1]):  # disjoint: one searchsorted
            i = np.searchsorted(starts, t, side="right") - 1
            ok = i >= 0
            j = np.where(ok, i, 0)
            ok &= t < ends[j]
            out[ok] = codes[j[ok]]
            return out
        for k in range(starts.size):  # overlapping intervals: later ones win (rare, small)
            inside = (t >= starts[k]) & (t < ends[k])
            out[inside] = codes[k]
        return out

    def codes_over(self, t_from_ns: NDArray[np.int64], t_to_ns: NDArray[np.int64]) -> NDArray[np.int16]:
        """The label of spans ``[from, to]`` when both ends carry the same label, else -1.

        A feature window that straddles a change of state (or an unlabelled gap at either end)
        is impure and gets no label.
        """
        a = self.codes_at(t_from_ns)
        b = self.codes_at(t_to_ns)
        return np.where(a == b, a, np.int16(-1)).astype(np.int16)

    def renamed(self, names: tuple[str, ...]) -> NDArray[np.int16]:
        """Map this table's codes onto ``names``: a lookup ``old code -> new code`` (-1 if absent)."""
        return np.asarray([names.index(n) if n in names else -1 for n in self.names], dtype=np.int16)

    def relabelled(self, mapping: Mapping[str, str]) -> Intervals:
        """The same spans with each name replaced by ``mapping.get(name, name)``; names that
        map to one target share its code (e.g. ``air`` and ``dura`` both ``milling``)."""
        targets = [mapping.get(n, n) for n in self.names]
        names = tuple(dict.fromkeys(targets))
        lut = np.asarray([names.index(t) for t in targets], dtype=np.int16)
        codes = lut[self.codes] if self.codes.size else self.codes.copy()
        return Intervals(self.t_start_ns, self.t_end_ns, codes.astype(np.int16), names)

    def events(self) -> LabelLog:
        """The interval starts as a label topic (each label holds until the next event)."""
        return LabelLog(self.t_start_ns.copy(), self.codes.copy(), self.names)

    def total_ns(self) -> dict[str, int]:
        """Time covered by each label (ns)."""
        d = self.t_end_ns - self.t_start_ns
        return {n: int(d[self.codes == k].sum()) for k, n in enumerate(self.names)}
