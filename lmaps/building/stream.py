"""Tips and directions from streams of blocks: the same numbers as :mod:`lmaps.building.tips`
in memory that does not grow with the recording's duration.

The poses (and forces) arrive as time-ordered blocks (any sizes); the classification times
as blocks too. A :class:`Window` keeps the rows that the current block of times needs: for
the poses the distinct times from one before the earliest query to two after the latest
(the interpolation's brackets and the coverage test's), for the forces from the last sample
at or before the earliest query to the first after the latest. Every formula is the one of
the in-memory code applied to the same rows (times relative to the first sample are exact
integers in float64, so a window's own origin gives the same interpolation), so the results
are identical to :func:`lmaps.building.tips.tip_timeline` on the whole logs.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.building.tips import TipOptions, Tips
from lmaps.calibration.compliance import Compliance
from lmaps.calibration.tool import ToolModel, tip_positions
from lmaps.errors import InputError
from lmaps.transforms import interpolate
from lmaps.types import ForceLog, PoseLog

__all__ = ["Coverage", "TipStream", "Window", "scan_coverage"]

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]


class Window:
    """The rows of a time-sorted stream of blocks that the current queries need; rows are
    read ahead on demand and forgotten behind. ``t`` : (n,) int64; ``cols`` : float64 columns."""

    def __init__(self, blocks: Iterable[tuple[I64, tuple[F64, ...]]]) -> None:
        self._blocks = iter(blocks)
        self.t: I64 = np.zeros(0, np.int64)
        self.cols: tuple[F64, ...] = ()
        self.first_t: int | None = None
        self.done = False

    def _pull(self) -> bool:
        nxt = next(self._blocks, None)
        if nxt is None:
            self.done = True
            return False
        t, cols = nxt
        if t.size == 0:
            return True
        if self.first_t is None:
            self.first_t = int(t[0])
        if not self.cols:
            self.t, self.cols = t, cols
        else:
            self.t = np.concatenate([self.t, t])
            self.cols = tuple(np.concatenate([a, b]) for a, b in zip(self.cols, cols, strict=True))
        return True

    def start(self) -> None:
        """Read until the first row (or the end)."""
        while self.t.size == 0 and not self.done:
            self._pull()

    def fill_past(self, t_hi: int, distinct: int = 1) -> None:
        """Read until ``distinct`` different times later than ``t_hi`` are held (or the end)."""
        while not self.done:
            later = self.t[np.searchsorted(self.t, t_hi, side="right"):]
            if later.size and (distinct <= 1 or np.unique(later).size >= distinct):
                return
            self._pull()

    def keep_from(self, i: int) -> None:
        if i > 0:
            self.t = self.t[i:]
            self.cols = tuple(c[i:] for c in self.cols)

    def drain(self) -> None:
        """Read (and so check) every remaining block, keeping nothing."""
        while not self.done:
            self._pull()
            self.keep_from(max(0, self.t.size - 1))

    @property
    def last_t(self) -> int:
        return int(self.t[-1])


def _pose_rows(blocks: Iterable[PoseLog]) -> Iterator[tuple[I64, tuple[F64, ...]]]:
    for b in blocks:
        yield b.t_ns, (b.position, b.orientation)


def _force_rows(blocks: Iterable[ForceLog]) -> Iterator[tuple[I64, tuple[F64, ...]]]:
    for b in blocks:
        yield b.t_ns, (b.force,)


def _unique(w: Window, lo: int) -> tuple[I64, F64, F64]:
    """Distinct times of the window from row ``lo`` (the start of a group of equal times), the
    first row of each time kept, as ``np.unique(..., return_index=True)`` on the whole log."""
    t = w.t[lo:]
    first = np.ones(t.size, dtype=bool)
    first[1:] = t[1:] != t[:-1]
    return t[first], w.cols[0][lo:][first], w.cols[1][lo:][first]


def _group_start(t: I64, q: int) -> int:
    """Row where the group of the last distinct time strictly before ``q`` starts (0 if none)."""
    u = int(np.searchsorted(t, q, side="left"))
    if u == 0:
        return 0
    return int(np.searchsorted(t, t[u - 1], side="left"))


@dataclass(frozen=True)
class Coverage:
    """What one pass over the classification times found: n : times; kept : covered times;
    first_bad : index of the first uncovered time (-1: none) and its time; t0_pose : the first
    pose time (ns); first_kept_t : the first covered time (ns; 0 if none)."""

    n: int
    kept: int
    first_bad: int
    first_bad_t: int
    t0_pose: int
    first_kept_t: int

    def check(self, options: TipOptions) -> None:
        """The refusals of :func:`lmaps.building.tips.tip_timeline`, word for word."""
        if self.kept == self.n:
            return
        bad = self.n - self.kept
        msg = (
            f"{bad} of {self.n} classification times lie outside the pose coverage or in a pose "
            f"gap longer than {options.max_gap_s} s (first at {(self.first_bad_t - self.t0_pose) * 1e-9:+.3f} s "
            "from the first pose)"
        )
        if not options.drop_uncovered:
            raise InputError(msg + "; pass --trim to drop them")
        if self.kept == 0:
            raise InputError(msg + "; none is left")


def _covered(u: I64, first: int, q: I64, max_gap_s: float, last: int | None) -> NDArray[np.bool_]:
    """:func:`lmaps.building.tips.covered` on the window's distinct times ``u`` (which hold
    the brackets of every query); ``first``/``last`` : the log's first and last time (None:
    later than every query)."""
    inside = q >= first
    if last is not None:
        inside &= q <= last
    if u.size <= 1:  # the whole log is one time
        return inside
    hi = np.clip(np.searchsorted(u, q, side="left"), 1, u.size - 1)
    gap = u[hi] - u[hi - 1]
    ok: NDArray[np.bool_] = inside & ((gap <= max_gap_s * 1e9) | (q == u[np.minimum(hi, u.size - 1)]))
    return ok


def scan_coverage(times: Iterable[I64], poses: Iterable[PoseLog], max_gap_s: float) -> tuple[Coverage, list[int]]:
    """One pass over the classification times (blocks) and the poses (blocks, all read, so
    all checked): which times are covered. Returns the coverage and the kept count per block."""
    w = Window(_pose_rows(poses))
    w.start()
    if w.first_t is None:
        raise InputError("the session has no poses")
    n = kept = 0
    first_bad, first_bad_t, first_kept = -1, 0, None
    per_block: list[int] = []
    for q in times:
        if q.size == 0:
            per_block.append(0)
            continue
        ok = _block_coverage(w, q, max_gap_s)
        k = int(np.count_nonzero(ok))
        if first_bad < 0 and k < q.size:
            i = int(np.flatnonzero(~ok)[0])
            first_bad, first_bad_t = n + i, int(q[i])
        if first_kept is None and k:
            first_kept = int(q[ok][0])
        n += q.size
        kept += k
        per_block.append(k)
    w.drain()
    return Coverage(n, kept, first_bad, first_bad_t, int(w.first_t), first_kept or 0), per_block


def _block_coverage(w: Window, q: I64, max_gap_s: float, trim: bool = True) -> NDArray[np.bool_]:
    assert w.first_t is not None
    if trim:
        w.keep_from(_group_start(w.t, max(int(q[0]), w.first_t)))
    w.fill_past(int(q[-1]), distinct=2)
    u, _, _ = _unique(w, 0)
    return _covered(u, w.first_t, q, max_gap_s, w.last_t if w.done else None)


class TipStream:
    """Tips and directions of blocks of classification times, block by block, equal to
    :func:`lmaps.building.tips.tip_timeline` on the whole logs.

    ``total_kept`` : the number of covered times over all blocks (from :func:`scan_coverage`):
    a block of one time is computed as the whole-log code computes one time among many.
    """

    def __init__(
        self,
        poses: Iterable[PoseLog],
        tool: ToolModel,
        *,
        force: Iterable[ForceLog] | None = None,
        compliance: Compliance | None = None,
        options: TipOptions | None = None,
        frames: tuple[str, str] = ("base", "flange"),
        total_kept: int = 2,
    ) -> None:
        self.options = options or TipOptions()
        self.tool = tool
        self.compliance = compliance if force is not None else None
        self._poses = Window(_pose_rows(poses))
        self._poses.start()
        self._frames = frames
        self._force = Window(_force_rows(force)) if force is not None and compliance is not None else None
        if self._force is not None:
            self._force.start()
            if self._force.first_t is None:
                raise InputError("deflection correction: the force log is empty")
        self.total_kept = total_kept
        if self._poses.first_t is None:
            raise InputError("the session has no poses")

    def covered(self, q: I64) -> NDArray[np.bool_]:
        """Which times of ``q`` the poses cover (the poses before them are kept: the motion
        directions look back half a window)."""
        return _block_coverage(self._poses, q, self.options.max_gap_s, trim=False)

    def tips(self, q: I64, *, directions: bool = True) -> Tips:
        """Tips (and directions) at the times ``q`` of one block; uncovered times dropped."""
        ok = self.covered(q) if q.size else np.zeros(0, dtype=bool)
        tk = q[ok]
        w = self._poses
        assert w.first_t is not None
        half = int(self.options.direction_window_s * 5e8)
        if tk.size == 0:
            if q.size:
                w.keep_from(_group_start(w.t, max(int(q[-1]) - half, w.first_t)))
            z = np.zeros((0, 3))
            return Tips(tk, z, z.copy(), np.zeros(0), z.copy(), ok, int((~ok).sum()))
        lo_t = w.first_t
        # the queries of this block: tk, and tk -+ half clamped to the pose coverage
        q_lo = max(int(tk[0]) - half, lo_t) if directions else int(tk[0])
        q_hi = int(tk[-1]) + half if directions else int(tk[-1])
        w.fill_past(q_hi, distinct=2)
        hi_t = w.last_t if w.done else None
        u, p, o = _unique(w, 0)
        lo = max(0, int(np.searchsorted(u, q_lo, side="left")) - 1)
        hi = min(u.size, int(np.searchsorted(u, min(q_hi, hi_t) if hi_t is not None else q_hi, side="left")) + 2)
        u, p, o = u[lo:hi], p[lo:hi], o[lo:hi]
        if self._force is not None:
            fw = self._force
            fw.keep_from(max(0, int(np.searchsorted(fw.t, q_lo, side="right")) - 1))
            fw.fill_past(q_hi)
        tips, deflection = self._tips_at(u, p, o, tk)
        if directions:
            ta = np.clip(tk - half, lo_t, hi_t) if hi_t is not None else np.maximum(tk - half, lo_t)
            tb = np.clip(tk + half, lo_t, hi_t) if hi_t is not None else np.maximum(tk + half, lo_t)
            a, _ = self._tips_at(u, p, o, ta)
            b, _ = self._tips_at(u, p, o, tb)
            dt = (tb - ta).astype(np.float64) * 1e-9
            vel = np.zeros_like(tips)
            moving = dt > 0
            vel[moving] = (b[moving] - a[moving]) / dt[moving, None]
            speed = np.linalg.norm(vel, axis=1)
            fast = speed >= max(self.options.min_speed_mm_s, 1e-12)
            dirs = np.zeros_like(tips)
            dirs[fast] = vel[fast] / speed[fast, None]
        else:
            speed, dirs = np.zeros(tk.size), np.zeros_like(tips)
        # forget the poses that the next block (later times) cannot need
        w.keep_from(_group_start(w.t, max(int(tk[-1]) - half, lo_t)))
        return Tips(tk, tips, dirs, speed, deflection, ok, int((~ok).sum()))

    def _tips_at(self, u: I64, p: F64, o: F64, t_ns: I64) -> tuple[F64, F64]:
        if t_ns.size == 1 and self.total_kept > 1:
            # scipy and numpy treat one row by another path than many (the last bits differ):
            # compute it as a row among others, as the whole-log code does
            tips, deflection = self._tips_at(u, p, o, np.repeat(t_ns, 2))
            return tips[:1], deflection[:1]
        pos, quat = interpolate(u, p, o, t_ns)
        frame_id, child = self._frames
        at = PoseLog(np.asarray(t_ns, dtype=np.int64), pos, quat, frame_id, child)
        tips = tip_positions(at, self.tool)
        deflection = np.zeros_like(tips)
        if self._force is not None and self.compliance is not None and t_ns.size:
            deflection = self._deflection(quat, t_ns)
        return tips + deflection, deflection

    def _deflection(self, quat: F64, t_ns: I64) -> F64:
        fw = self._force
        assert fw is not None and fw.first_t is not None and self.compliance is not None
        tf = (fw.t - fw.first_t).astype(np.float64)
        tq = (np.asarray(t_ns) - fw.first_t).astype(np.float64)
        f = np.stack([np.interp(tq, tf, fw.cols[0][:, k]) for k in range(3)], axis=1)
        return self.compliance.deflection_mm(quat, f)
