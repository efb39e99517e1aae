"""The map from local sensors: a voxel grid whose voxels keep their label histories."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.histories import RUN_DTYPES, Histories, RunLog
from lmaps.mapping.insert import Tails, apply_entry, apply_sorted, cut_readings, sort_events
from lmaps.mapping.labels import EMPTY, UNKNOWN, LabelTable
from lmaps.mapping.shapes import PLANE_TOL, CompiledEntries, ShapeSpec, StencilCache, stamp

# The optimisation levels, defined here once: name -> (directional (Opt 1), no_refill (Opt 2)),
# in the paper's column order, and how the paper's tables head them.
LEVELS = {"none": (False, False), "opt1": (True, False), "opt2": (False, True), "opt1+2": (True, True)}
LEVEL_TITLES = {"none": "Opt –", "opt1": "Opt 1", "opt2": "Opt 2", "opt1+2": "Opt 1+2", "opt1+2+3": "Opt 1+2+3"}
_LEVEL_ALIASES = {"-": "none", "1": "opt1", "2": "opt2", "1+2": "opt1+2", "12": "opt1+2", "1+2+3": "opt1+2+3"}
# Beyond the paper (issue 17; docs/maps-beyond-the-paper.md): Optimisation 3, the cut's
# reading, over Opt 1+2. Not in LEVELS: the paper's tables have its four levels only.
NEW_LEVELS = {"opt1+2+3": (True, True, True)}
ALL_LEVELS = (*LEVELS, *NEW_LEVELS)  # what the experiment builds and tabulates

# Events per chunk of the sorted batch kernel (bounds its temporary memory to ~100 MB).
_CHUNK_EVENTS = 1 << 22
# Stencils larger than this are entered entry by entry against the dense open runs, which
# the benchmark shows is faster than sorting their many events (fine voxels).
_DENSE_STENCIL = 1500


@dataclass(frozen=True)
class MapSettings:
    """Optimisations and shapes of a map.

    directional : Optimization 1 (directional active shape, passive shape entered as empty)
    no_refill : Optimization 2 (never append a non-empty label where the last one is empty)
    cut_reading : Optimization 3 (beyond the paper): a voxel that the tool's body (the
        passive shape) meets before anything else was entered there takes the entry's
        reading first, then empty: the sensor felt the material inside the tool, and the
        voxels cut at that moment are part of it (over Opt 1+2: level ``opt1+2+3``)
    """

    directional: bool = True
    no_refill: bool = True
    shapes: ShapeSpec = ShapeSpec()
    cut_reading: bool = False

    def __post_init__(self) -> None:
        if self.cut_reading and not (self.directional and self.no_refill):
            raise InputError("Optimization 3 (the cut's reading) is defined over Optimizations 1 and 2 (level 1+2+3)")

    @classmethod
    def from_level(cls, level: str, shapes: ShapeSpec | None = None) -> MapSettings:
        """``none``, ``opt1``, ``opt2``, ``opt1+2``, ``opt1+2+3`` (also ``-``, ``1``, ``2``,
        ``1+2``, ``1+2+3``)."""
        name = _LEVEL_ALIASES.get(level, level)
        if name in NEW_LEVELS:
            d, n, c = NEW_LEVELS[name]
            return cls(d, n, shapes or ShapeSpec(), c)
        if name not in LEVELS:
            raise InputError(f"unknown optimisation level {level!r}; use none, 1, 2, 1+2 or 1+2+3")
        d, n = LEVELS[name]
        return cls(d, n, shapes or ShapeSpec())

    @property
    def level(self) -> str:
        if self.cut_reading:
            return {v: k for k, v in NEW_LEVELS.items()}[(self.directional, self.no_refill, True)]
        return {v: k for k, v in LEVELS.items()}[(self.directional, self.no_refill)]


@dataclass(frozen=True)
class InsertReport:
    """What one insertion did; counts are voxel events unless named entries."""

    entries: int = 0
    voxel_events: int = 0
    clipped_events: int = 0
    entries_clipped: int = 0
    entries_outside: int = 0
    naive_fallbacks: int = 0
    refill_dropped: int = 0

    def __add__(self, other: InsertReport) -> InsertReport:
        return InsertReport(*(getattr(self, k) + getattr(other, k) for k in self.__dataclass_fields__))


def compiled_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:  # the numpy kernels give the same map, only slower
        return False
    return True


def _as_timeline(
    labels: ArrayLike, times: ArrayLike, positions: ArrayLike, directions: ArrayLike | None
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    lab = np.atleast_1d(np.asarray(labels))
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = lab.size
    if t.size != n or p.shape[0] != n:
        raise InputError(f"timeline lengths differ: {n} labels, {t.size} times, {p.shape[0]} positions")
    if not np.issubdtype(lab.dtype, np.integer):
        raise InputError(f"labels must be integer codes, got dtype {lab.dtype}")
    if not np.all(np.isfinite(t)):
        raise InputError(f"timeline: non-finite time at entry {int(np.flatnonzero(~np.isfinite(t))[0])}")
    if not np.all(np.isfinite(p)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=1))[0])
        raise InputError(f"timeline: non-finite position at entry {bad}: {p[bad].tolist()}")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        i = int(back[0])
        raise InputError(f"timeline: time goes backwards at entry {i + 1} ({t[i]} -> {t[i + 1]} s)")
    d = None
    if directions is not None:
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        if d.shape[0] != n:
            raise InputError(f"timeline: {d.shape[0]} directions for {n} entries")
        if not np.all(np.isfinite(d)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(d), axis=1))[0])
            raise InputError(f"timeline: non-finite direction at entry {bad}")
    return lab.astype(np.int64), t, p, d


class VoxelMap:
    """A map from local sensors over ``grid``; every voxel keeps its run-length history.

    Enter data with :meth:`insert` (one entry) or :meth:`insert_batch` (a timeline, in time
    order); both give exactly the same map as entering the samples one by one. Times are
    seconds, positions millimetres. Read it through :meth:`histories` and :mod:`views`.
    """

    def __init__(
        self,
        grid: Grid,
        labels: LabelTable | None = None,
        settings: MapSettings | None = None,
    ) -> None:
        self.grid = grid
        self.labels = labels or LabelTable.default()
        self.settings = settings or MapSettings()
        self.stencils = StencilCache(grid, self.settings.shapes)
        self._tails = Tails.empty(grid.n_voxels)
        self._log = RunLog()
        self._t_last = -np.inf
        self.report = InsertReport()
        self._histories: Histories | None = None

    # --- entry -------------------------------------------------------------------------
    def insert(self, label: int, t: float, position: ArrayLike, direction: ArrayLike | None = None) -> InsertReport:
        """b_M(C, t, P, v): enter one sensor reading."""
        return self.insert_batch(
            [label],
            [t],
            np.reshape(np.asarray(position, dtype=float), (1, 3)),
            None if direction is None else np.reshape(np.asarray(direction, dtype=float), (1, 3)),
        )

    def insert_batch(
        self,
        labels: ArrayLike,
        times: ArrayLike,
        positions: ArrayLike,
        directions: ArrayLike | None = None,
        *,
        method: str = "auto",
    ) -> InsertReport:
        """Enter a timeline: labels (N,) codes, times (N,) s, positions (N, 3) mm,
        directions (N, 3) motion vectors (any length; zero means no motion).

        ``method`` is ``auto`` (compiled where numba is installed), ``compiled``, ``sorted`` or
        ``dense``; every kernel gives the same map.
        """
        lab, t, p, d = _as_timeline(labels, times, positions, directions)
        self.labels.check_codes(lab, "timeline labels")
        if lab.size == 0:
            return InsertReport()
        if t[0] < self._t_last:
            raise InputError(f"timeline starts at {t[0]} s, before the map's last entry at {self._t_last} s")
        if not self.settings.directional:
            d = None
        if method == "auto":
            method = "compiled" if compiled_available() else self._numpy_method()
        if method not in ("sorted", "dense", "compiled"):
            raise InputError(f"unknown insertion method {method!r}")
        report = InsertReport()
        step = 1 if method == "dense" else max(1, _CHUNK_EVENTS // max(1, self._stencil_size()))
        insert = self._insert_compiled if method == "compiled" else self._insert_chunk
        for lo in range(0, lab.size, step):
            sl = slice(lo, lo + step)
            report = report + insert(lab[sl], t[sl], p[sl], None if d is None else d[sl], method)
        self._t_last = float(t[-1])
        self._histories = None
        self.report = self.report + report
        return report

    def _numpy_method(self) -> str:
        return "dense" if sum(self.stencils.stencil_sizes(0)) > _DENSE_STENCIL else "sorted"

    def _insert_compiled(
        self,
        lab: NDArray[np.int64],
        t: NDArray[np.float64],
        p: NDArray[np.float64],
        d: NDArray[np.float64] | None,
        method: str,
    ) -> InsertReport:
        from lmaps.mapping import _compiled

        n = lab.size
        ce = CompiledEntries.of(self.stencils, p, d)
        pk = ce.packed
        clipped = np.zeros(n, dtype=np.int64)
        members = np.zeros(n, dtype=np.int64)
        cap = n * pk.largest
        out = [np.empty(cap, dtype=dt) for dt in RUN_DTYPES.values()]
        tails = self._tails
        kernel: Any = _compiled.enter_entries  # numba's Dispatcher hides the signature
        n_closed, n_events, dropped = kernel(
            pk.start,
            pk.offsets,
            pk.flat,
            pk.rel_mm,
            pk.in_tool,
            pk.in_active,
            pk.n_tool,
            ce.key,
            ce.base,
            ce.unit,
            ce.directional,
            lab.astype(np.uint8),
            t,
            np.asarray(self.grid.shape, dtype=np.int64),
            self.stencils.reach,
            PLANE_TOL * self.grid.voxel_mm,
            self.settings.no_refill,
            self.settings.cut_reading,
            tails.label,
            tails.t_first,
            tails.t_last,
            tails.count,
            *out,
            clipped,
            members,
        )
        self._log.append(*(o[:n_closed] for o in out))
        return InsertReport(
            entries=int(n),
            voxel_events=int(n_events),
            clipped_events=int(clipped.sum()),
            entries_clipped=int(np.count_nonzero(clipped)),
            entries_outside=int(np.count_nonzero((clipped > 0) & (members == 0))),
            naive_fallbacks=0 if d is None else int(np.count_nonzero(~ce.directional)),
            refill_dropped=int(dropped),
        )

    def _stencil_size(self) -> int:
        return max(self.stencils.stencil_sizes(0))

    def _insert_chunk(
        self,
        lab: NDArray[np.int64],
        t: NDArray[np.float64],
        p: NDArray[np.float64],
        d: NDArray[np.float64] | None,
        method: str,
    ) -> InsertReport:
        st, directional = stamp(self.stencils, p, d)
        ev_label = np.where(st.passive, EMPTY, lab[st.entry]).astype(np.uint8)
        # An unknown reading says nothing about the active shape; the passive shape is still
        # known to be empty from the tool's geometry.
        informative = ev_label != UNKNOWN
        entry, voxel, ev_label = st.entry[informative], st.voxel[informative], ev_label[informative]
        passive = st.passive[informative]
        nb = self.settings.no_refill
        cut = self.settings.cut_reading
        if method == "dense":
            dropped = 0
            if entry.size:
                reading = int(lab[0]) if cut else None
                dropped = apply_entry(self._tails, self._log, voxel, ev_label, float(t[0]), nb, passive, reading)
        else:
            vox, ent, passive = sort_events(entry, voxel, passive, lab.size)
            lab_sorted = np.where(passive, EMPTY, lab[ent]).astype(np.uint8)
            times = t[ent]
            if cut:
                vox, lab_sorted, times = cut_readings(self._tails, vox, lab_sorted, times, passive, lab[ent])
            dropped = apply_sorted(self._tails, self._log, vox, lab_sorted, times, nb)
        stencil_total = st.clipped + np.bincount(st.entry, minlength=lab.size)
        return InsertReport(
            entries=int(lab.size),
            voxel_events=int(entry.size),
            clipped_events=int(st.clipped.sum()),
            entries_clipped=int(np.count_nonzero(st.clipped)),
            entries_outside=int(np.count_nonzero((st.clipped > 0) & (st.clipped == stencil_total))),
            naive_fallbacks=0 if d is None else int(np.count_nonzero(~directional)),
            refill_dropped=dropped,
        )

    # --- reading -----------------------------------------------------------------------
    @property
    def t_last(self) -> float:
        """Time of the last entry (s); -inf for an empty map."""
        return self._t_last

    def tail_labels(self) -> NDArray[np.uint8]:
        """(n_voxels,) label of each voxel's last run (unknown where no history): the TFM."""
        return self._tails.label.copy()

    def tail_labels_at(self, flat: NDArray[np.int64]) -> NDArray[np.uint8]:
        """Labels of the open runs of voxels ``flat`` (unknown where no history)."""
        out: NDArray[np.uint8] = self._tails.label[flat]
        return out

    def tail_first_at(self, flat: NDArray[np.int64]) -> NDArray[np.float64]:
        """Start times (s) of the open runs of voxels ``flat``."""
        out: NDArray[np.float64] = self._tails.t_first[flat]
        return out

    def tail_labels_box(self, box: tuple[slice, ...]) -> NDArray[np.uint8]:
        """Labels of the open runs in a box of the grid (slices along x, y, z): a copy."""
        out: NDArray[np.uint8] = self._tails.label.reshape(self.grid.shape)[box].copy()
        return out

    def tail_first_box(self, box: tuple[slice, ...]) -> NDArray[np.float64]:
        """Start times (s) of the open runs in a box of the grid: a copy."""
        out: NDArray[np.float64] = self._tails.t_first.reshape(self.grid.shape)[box].copy()
        return out

    @property
    def n_closed(self) -> int:
        """How many runs have been closed (the log's length)."""
        return self._log.n

    def closed_since(self, k: int) -> tuple[NDArray[np.int64], NDArray[np.uint8]]:
        """Voxel and label of the runs closed after the first ``k``, in the order closed."""
        voxel: NDArray[np.int64] = self._log.column("voxel")[k:].astype(np.int64)
        label: NDArray[np.uint8] = self._log.column("label")[k:].astype(np.uint8)
        return voxel, label

    def histories(self) -> Histories:
        """All runs, sorted by voxel then time."""
        if self._histories is None:
            tails = self._tails
            open_vox = np.flatnonzero(tails.label != UNKNOWN)

            def column(k: str) -> NDArray[Any]:
                return np.concatenate([self._log.column(k), open_vox if k == "voxel" else getattr(tails, k)[open_vox]])

            order = np.argsort(column("voxel"), kind="stable")
            # one unsorted column at a time: the histories' own memory once, not twice, beside the log
            self._histories = Histories(
                **{k: np.ascontiguousarray(column(k)[order]) for k in RUN_DTYPES},
                n_voxels=self.grid.n_voxels,
            )
        return self._histories

    @classmethod
    def from_histories(
        cls,
        grid: Grid,
        labels: LabelTable,
        settings: MapSettings,
        histories: Histories,
        t_last: float | None = None,
    ) -> VoxelMap:
        """Rebuild a map (e.g. read from a file) that can take further entries."""
        m = cls(grid, labels, settings)
        last = histories.last_of_voxel()
        v = histories.voxel[last]
        m._tails.label[v] = histories.label[last]
        m._tails.t_first[v] = histories.t_first[last]
        m._tails.t_last[v] = histories.t_last[last]
        m._tails.count[v] = histories.count[last]
        closed = ~last
        m._log.append(*(getattr(histories, k)[closed] for k in RUN_DTYPES))
        if t_last is None:
            t_last = float(histories.t_last.max()) if histories.n_runs else -np.inf
        m._t_last = t_last
        m._histories = histories
        return m

    def with_settings(self, settings: MapSettings) -> VoxelMap:
        """An empty map on the same grid and labels with other settings."""
        return VoxelMap(self.grid, self.labels, replace(settings))

    @property
    def nbytes(self) -> int:
        """Memory held by the map's state (dense open runs + closed-run log)."""
        return self._tails.nbytes + self._log.nbytes
