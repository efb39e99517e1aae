"""The reading-vote projection (issue 17): each voxel's initial label from the readings of
the entries whose active shape covered it while it was still intact.

A reading is the dominant label of the material inside the tool at that entry; Optimization
1's active shape writes it onto the voxels around, a guess that is right where the material
around is the material inside. Every voxel is met by many such guesses before the tool's body
(the passive shape) first covers it, its cut; after the cut it is empty, and guesses say
nothing about what it was. So: per voxel, the count of each reading among the entries whose
active shape covered it before its cut (or ever, if it was never cut), and the majority
label; ties go to the reading at its cut (the material cut with it), then to the hierarchy. A
voxel the map knows but no reading covered (only the tool's body met it, under an unknown or
empty reading) is empty, as in the paper's PTM.

The run-length histories cannot give this: they merge a voxel's readings before and after its
cut into one run when the labels agree, and Optimization 2 drops what follows an empty entry.
The votes are counted from the entries themselves, with the map's shapes: while the map is
built (``lmaps build --votes`` stores them in the map file's /votes, so the view is one
argmax) or afterwards from a map file's /timeline. The counting is compiled
(``_compiled_votes``) where numba is installed, with a numpy path as its oracle; the insertion
kernels are not involved (docs/maps-beyond-the-paper.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable
from lmaps.mapping.shapes import StencilCache, stamp

__all__ = ["ReadingVotes", "VoteCounter", "count_votes", "vote_labels"]

_NEVER = np.iinfo(np.int64).max


@dataclass(frozen=True, eq=False)
class ReadingVotes:
    """counts (n_voxels, L): readings of the entries whose active shape covered each voxel
    before its cut; cut_reading (n_voxels,): the reading at the entry that first covered it
    with the tool's body (unknown if none); seen (n_voxels,): any entry met it; entries: how
    many entries were counted; cut_entry (n_voxels,): the index of that entry, -1 where none
    (None: not kept, as in map files written before it was)."""

    counts: NDArray[np.uint32]
    cut_reading: NDArray[np.uint8]
    seen: NDArray[np.bool_]
    entries: int = 0
    cut_entry: NDArray[np.int64] | None = None


class VoteCounter:
    """The votes of a timeline entered block by block, in time order (the entries of a long
    recording need not be in memory at once); :meth:`result` gives them so far."""

    def __init__(self, stencils: StencilCache, n_labels: int) -> None:
        n = stencils.grid.n_voxels
        self.stencils = stencils
        self._counts = np.zeros((n, n_labels), np.uint32)
        self._cut_at = np.full(n, _NEVER, np.int64)
        self._cut_reading = np.full(n, UNKNOWN, np.uint8)
        self._seen = np.zeros(n, bool)
        self._entries = 0

    def add(
        self,
        readings: NDArray[np.integer],
        positions_mm: NDArray[np.float64],
        directions: NDArray[np.float64] | None,
        *,
        method: str = "auto",
    ) -> None:
        """Readings (N,) codes, tool centres (N, 3) mm, motion directions (N, 3), or None for
        the naive shape (no cut). ``method``: ``auto`` (compiled where numba is installed),
        ``compiled`` or ``numpy``; both count the same."""
        from lmaps.mapping.voxel_map import compiled_available

        if method == "auto":
            method = "compiled" if compiled_available() else "numpy"
        if method == "compiled":
            self._add_compiled(np.asarray(readings), np.asarray(positions_mm, np.float64), directions)
        elif method == "numpy":
            self._add_numpy(np.asarray(readings), np.asarray(positions_mm, np.float64), directions)
        else:
            raise ValueError(f"unknown vote counting method {method!r}")

    def _add_compiled(
        self, readings: NDArray[np.integer], positions_mm: NDArray[np.float64], directions: NDArray[np.float64] | None
    ) -> None:
        from lmaps.mapping import _compiled_votes
        from lmaps.mapping.shapes import PLANE_TOL, CompiledEntries

        n = readings.size
        if n == 0:
            return
        ce = CompiledEntries.of(self.stencils, positions_mm, directions)
        pk = ce.packed
        kernel: Any = _compiled_votes.count_votes  # numba's Dispatcher hides the signature
        kernel(pk.start, pk.offsets, pk.rel_mm, pk.in_tool, pk.in_active, pk.n_tool, ce.key, ce.base, ce.unit,
               ce.directional, readings.astype(np.uint8), np.asarray(self.stencils.grid.shape, np.int64),
               PLANE_TOL * self.stencils.grid.voxel_mm, self._entries, self._counts, self._cut_at,
               self._cut_reading, self._seen)
        self._entries += n

    def _add_numpy(
        self, readings: NDArray[np.integer], positions_mm: NDArray[np.float64], directions: NDArray[np.float64] | None
    ) -> None:
        lab_block = np.asarray(readings, np.int64)
        st, _ = stamp(self.stencils, np.asarray(positions_mm, np.float64), directions)
        entry = st.entry + self._entries
        lab = lab_block[st.entry]
        informative = st.passive | (lab != UNKNOWN)
        self._seen[st.voxel[informative]] = True
        # the cut: the first entry whose passive shape covers the voxel (earlier blocks' kept)
        fresh = st.passive & (self._cut_at[st.voxel] == _NEVER)
        np.minimum.at(self._cut_at, st.voxel[fresh], entry[fresh])
        new = np.unique(st.voxel[fresh])  # the voxels cut in this block (not a pass over the grid)
        self._cut_reading[new] = lab_block[self._cut_at[new] - self._entries].astype(np.uint8)
        act = ~st.passive & (lab != UNKNOWN)
        v, e = st.voxel[act], entry[act]
        keep = e < self._cut_at[v]
        np.add.at(self._counts, (v[keep], lab[act][keep]), 1)
        self._entries += lab_block.size

    def cut_entries(self) -> NDArray[np.int64]:
        """(n_voxels,) the index of the entry whose tool body first covered each voxel (its
        cut), counted over every block so far; -1 where none did."""
        out: NDArray[np.int64] = np.where(self._cut_at == _NEVER, -1, self._cut_at)
        return out

    def result(self) -> ReadingVotes:
        return ReadingVotes(self._counts.copy(), self._cut_reading.copy(), self._seen.copy(), self._entries,
                            self.cut_entries())


def count_votes(
    stencils: StencilCache,
    n_labels: int,
    readings: NDArray[np.integer],
    positions_mm: NDArray[np.float64],
    directions: NDArray[np.float64] | None,
    chunk: int = 4096,
) -> ReadingVotes:
    """The votes of a whole timeline (as :meth:`VoteCounter.add`), ``chunk`` entries at a time."""
    counter = VoteCounter(stencils, n_labels)
    for lo in range(0, len(readings), chunk):
        sl = slice(lo, lo + chunk)
        counter.add(readings[sl], positions_mm[sl], None if directions is None else directions[sl])
    return counter.result()


def vote_labels(votes: ReadingVotes, labels: LabelTable, *, method: str = "auto") -> NDArray[np.uint8]:
    """(n_voxels,) the projection (see the module notes): unknown where nothing met the voxel.
    ``method``: ``auto`` (compiled where numba is installed), ``compiled`` or ``numpy``."""
    from lmaps.mapping.voxel_map import compiled_available

    out: NDArray[np.uint8]
    if method == "auto":
        method = "compiled" if compiled_available() else "numpy"
    if method == "compiled":
        from lmaps.mapping import _compiled_votes

        out = np.empty(votes.seen.size, np.uint8)
        kernel: Any = _compiled_votes.vote_labels  # numba's Dispatcher hides the signature
        kernel(votes.counts, votes.cut_reading, votes.seen, labels.rank_array().astype(np.float64), EMPTY, out)
        return out
    if method != "numpy":
        raise ValueError(f"unknown vote projection method {method!r}")
    score = votes.counts.astype(np.float64)
    has_cut = np.flatnonzero(votes.cut_reading != UNKNOWN)
    score[has_cut, votes.cut_reading[has_cut]] += 0.5  # breaks a tie, never outvotes one reading
    score[:, UNKNOWN] = -1.0
    score += 1e-3 * labels.rank_array()[None, :] / max(1, len(labels.names))  # then the hierarchy
    out = np.asarray(np.argmax(score, axis=1), dtype=np.uint8)
    out[votes.counts.sum(axis=1) + (votes.cut_reading > EMPTY) == 0] = EMPTY
    out[~votes.seen] = UNKNOWN
    return out
