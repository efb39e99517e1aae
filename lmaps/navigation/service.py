"""Power control as a service: request lines in, reply lines out (pure core: no sockets, no files).

``lmaps navigate serve`` (:mod:`lmaps.workflow.navigate_serve`) puts this behind a TCP port.
A client (a robot controller) sends JSON objects, one per line; every line gets exactly one
reply line, in order:

- ``{"type": "reading", "t": s, "label": "bone", "tip_mm": [x, y, z], "direction": [dx, dy, dz]}``
  (``direction`` optional, any length, zero or absent: no motion) or
  ``{"type": "reading", "readings": [{"t", "label", "tip_mm", "direction"}, ...]}``: classifier
  results entered into the session's :class:`~lmaps.mapping.online.OnlineMap` (times never go
  backwards) -> ``{"type": "ok", "changed": K, "outside": M}`` (K voxels whose PTM changed, M
  readings whose shapes missed the grid);
- ``{"type": "pose", "t": s, "tip_mm": [...], "velocity_mm_s": [...]}`` or ``{"type": "pose",
  "poses": [...]}`` -> ``{"type": "decision", "t", "state", "reason", "risk_clearance_mm",
  "boundary_clearance_mm"}`` (lists for a batch; a clearance is null where there is nothing to
  measure it to): :meth:`OnlineControl.decide <lmaps.navigation.online.OnlineControl.decide>`
  and :func:`~lmaps.navigation.control.hold` on the map as it stands. A pose whose tip or
  sweep end (P + v * latency) lies beyond the plan's grid is ``OFF`` / ``OUTSIDE`` (beyond the
  grid is outside the working volume), with null clearances: the controller always gets an answer;
- ``{"type": "ping"}`` -> ``{"type": "pong"}``; ``{"type": "stats"}`` -> the session's counts
  and its handling time per request (p50/p99 ms over the last :data:`TIMES_KEPT` requests);
- anything else -> ``{"type": "error", "message": "..."}``, the session unchanged and going on:
  invalid JSON or UTF-8, not an object, unknown types or keys, wrong types, non-finite numbers,
  coordinates beyond ``LIMIT_MM`` (1 km) or speeds beyond ``LIMIT_MM`` per second, unknown
  labels, times going backwards, a line longer than the limit (:class:`LineBuffer`).

A :class:`ServiceSession` is one connection's state: its own map (a new connection starts
from an empty map: what the tool met is known only to the connection that reported it), its
control and its hysteresis memory. :class:`ControlService` builds the control fields once
(seconds at 0.25 mm) and hands each session a copy.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError, LmapsError
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.online import OnlineMap
from lmaps.mapping.voxel_map import MapSettings
from lmaps.navigation.control import Decisions, HoldState, PowerState, Reason, hold
from lmaps.navigation.online import OnlineControl
from lmaps.navigation.plan import ControlSettings, Plan, Tool

__all__ = [
    "LIMIT_MM",
    "TIMES_KEPT",
    "ControlService",
    "LineBuffer",
    "Ping",
    "Poses",
    "ProtocolError",
    "Readings",
    "ServiceSession",
    "StatsRequest",
    "error_reply",
    "parse_request",
]

#: coordinates (mm) and speeds (mm/s) beyond this are refused: nothing real is a kilometre away
LIMIT_MM = 1e6
#: the handling times a session keeps for its p50/p99 (a ring: bounded memory)
TIMES_KEPT = 65536

_READING_KEYS = frozenset({"t", "label", "tip_mm", "direction"})
_POSE_KEYS = frozenset({"t", "tip_mm", "velocity_mm_s"})
_STATE_NAMES = {int(s): s.name for s in PowerState}
_REASON_NAMES = {int(r): r.name for r in Reason}


class ProtocolError(InputError):
    """A request line that cannot be used (the reply says why; the session goes on)."""


@dataclass(frozen=True, eq=False)
class Readings:
    """Classifier results: t_s (N,) s, labels (N,) int64 codes of the plan's table, tips_mm
    (N, 3) mm, directions (N, 3) (any length, zero: no motion); batch : sent as a list."""

    t_s: NDArray[np.float64]
    labels: NDArray[np.int64]
    tips_mm: NDArray[np.float64]
    directions: NDArray[np.float64]
    batch: bool


@dataclass(frozen=True, eq=False)
class Poses:
    """Poses to decide for: t_s (N,) s, tips_mm (N, 3) mm, velocity_mm_s (N, 3) mm/s; batch :
    sent as a list (the reply holds lists)."""

    t_s: NDArray[np.float64]
    tips_mm: NDArray[np.float64]
    velocity_mm_s: NDArray[np.float64]
    batch: bool


@dataclass(frozen=True)
class Ping:
    """``{"type": "ping"}``."""


@dataclass(frozen=True)
class StatsRequest:
    """``{"type": "stats"}``."""


Request = Readings | Poses | Ping | StatsRequest


def _reject_constant(name: str) -> float:
    raise ProtocolError(f"non-finite number {name} (JSON has no NaN or infinity)")


def _number(value: Any, where: str, limit: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(f"{where}: expected a number, got {type(value).__name__} {_short(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise ProtocolError(f"{where}: the number {_short(value)} is too large") from None
    if not math.isfinite(x):
        raise ProtocolError(f"{where}: expected a finite number, got {x}")
    if limit is not None and abs(x) > limit:
        raise ProtocolError(f"{where}: {x} is beyond the service's range of +-{limit:g}")
    return x


def _vector(value: Any, where: str, limit: float) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ProtocolError(f"{where}: expected a list of 3 numbers, got {_short(value)}")
    return (
        _number(value[0], f"{where}[0]", limit),
        _number(value[1], f"{where}[1]", limit),
        _number(value[2], f"{where}[2]", limit),
    )


def _short(value: Any) -> str:
    text = json.dumps(value) if isinstance(value, (dict, list, str, int, float, bool)) or value is None else "?"
    return text if len(text) <= 60 else text[:57] + "..."


def _check_keys(obj: dict[str, Any], allowed: frozenset[str], required: frozenset[str], where: str) -> None:
    keys = obj.keys()
    if keys <= allowed and required <= keys:
        return
    extra = sorted(set(obj) - allowed)
    if extra:
        raise ProtocolError(f"{where}: unknown key(s) {extra}; expected {sorted(allowed)}")
    missing = sorted(required - set(obj))
    if missing:
        raise ProtocolError(f"{where}: missing key(s) {missing}")


def _items(obj: dict[str, Any], key: str, kind: str) -> tuple[list[dict[str, Any]], bool]:
    """The request's items: the list under ``key`` (a batch) or the request itself."""
    if key in obj:
        _check_keys(obj, frozenset({"type", key}), frozenset({"type", key}), f"a {kind} batch")
        items = obj[key]
        if not isinstance(items, list):
            raise ProtocolError(f"{key}: expected a list of objects, got {_short(items)}")
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise ProtocolError(f"{key}[{i}]: expected an object, got {_short(item)}")
        return items, True
    return [{k: v for k, v in obj.items() if k != "type"}], False


def _readings(obj: dict[str, Any], table: LabelTable) -> Readings:
    items, batch = _items(obj, "readings", "reading")
    n = len(items)
    t = np.empty(n)
    labels = np.empty(n, np.int64)
    tips = np.empty((n, 3))
    dirs = np.zeros((n, 3))
    known = [name for name in table.names if name != "unknown"]
    for i, item in enumerate(items):
        where = f"readings[{i}]" if batch else "reading"
        _check_keys(item, _READING_KEYS, frozenset({"t", "label", "tip_mm"}), where)
        t[i] = _number(item["t"], f"{where}.t")
        label = item["label"]
        if not isinstance(label, str) or label not in known:
            raise ProtocolError(f"{where}.label: {_short(label)} is not a label of the plan's table {known}")
        labels[i] = table.names.index(label)
        tips[i] = _vector(item["tip_mm"], f"{where}.tip_mm", LIMIT_MM)
        if item.get("direction") is not None:
            d = np.asarray(_vector(item["direction"], f"{where}.direction", LIMIT_MM))
            scale = float(np.abs(d).max())
            dirs[i] = d / scale if scale > 0 else d  # any length means the same: keep it O(1)
    return Readings(t, labels, tips, dirs, batch)


def _poses(obj: dict[str, Any]) -> Poses:
    items, batch = _items(obj, "poses", "pose")
    t: list[float] = []
    tips: list[tuple[float, float, float]] = []
    vel: list[tuple[float, float, float]] = []
    for i, item in enumerate(items):
        where = f"poses[{i}]" if batch else "pose"
        _check_keys(item, _POSE_KEYS, _POSE_KEYS, where)
        t.append(_number(item["t"], f"{where}.t"))
        tips.append(_vector(item["tip_mm"], f"{where}.tip_mm", LIMIT_MM))
        vel.append(_vector(item["velocity_mm_s"], f"{where}.velocity_mm_s", LIMIT_MM))
    shape = (len(items), 3)  # (0, 3) for an empty batch
    return Poses(np.array(t, np.float64), np.reshape(tips, shape), np.reshape(vel, shape), batch)


def parse_request(line: bytes | str, table: LabelTable) -> Request:
    """One request line (without its newline) as a request record; :class:`ProtocolError`
    says what is wrong with it. Labels are names of ``table`` (not ``unknown``)."""
    try:
        text = line.decode("utf-8") if isinstance(line, bytes) else line  # not json's guess at UTF-16/32
    except UnicodeDecodeError as err:
        raise ProtocolError(f"the line is not UTF-8 ({err.reason} at byte {err.start})") from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except ProtocolError:
        raise
    except ValueError as err:
        raise ProtocolError(f"invalid JSON: {err}") from None
    except RecursionError:
        raise ProtocolError("invalid JSON: nested too deeply") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"a request is a JSON object with a 'type', got {_short(obj)}")
    kind = obj.get("type")
    if kind == "reading":
        return _readings(obj, table)
    if kind == "pose":
        return _poses(obj)
    if kind in ("ping", "stats"):
        _check_keys(obj, frozenset({"type"}), frozenset(), kind)
        return Ping() if kind == "ping" else StatsRequest()
    raise ProtocolError(f"unknown request type {_short(kind)}; expected reading, pose, ping or stats")


def error_reply(message: str) -> bytes:
    """The reply line of a request that could not be used."""
    return _line({"type": "error", "message": message})


def _line(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode()


def _finite_or_none(x: NDArray[np.float64]) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in x.tolist()]


class LineBuffer:
    """Splits a byte stream into lines of at most ``max_bytes`` (newline excluded, a trailing
    ``\\r`` dropped); holds at most ``max_bytes`` of an unfinished line. :meth:`feed` returns the
    complete lines, ``None`` in place of a line that grew too long (once per such line; the
    rest of it, up to its newline, is discarded)."""

    def __init__(self, max_bytes: int) -> None:
        if max_bytes < 1:
            raise InputError(f"the line limit must be at least 1 byte, got {max_bytes}")
        self.max_bytes = max_bytes
        self._buf = bytearray()
        self._discarding = False

    @property
    def pending(self) -> int:
        """Bytes of an unfinished line held (or being discarded: then 0)."""
        return len(self._buf)

    @property
    def discarding(self) -> bool:
        return self._discarding

    def feed(self, data: bytes) -> list[bytes | None]:
        out: list[bytes | None] = []
        start = 0
        while (nl := data.find(b"\n", start)) >= 0:
            if self._discarding:
                self._discarding = False
            elif len(self._buf) + nl - start > self.max_bytes:
                out.append(None)
            else:
                line = bytes(self._buf) + data[start:nl] if self._buf else data[start:nl]
                out.append(line[:-1] if line.endswith(b"\r") else line)
            self._buf.clear()
            start = nl + 1
        if not self._discarding and start < len(data):
            self._buf += data[start:]
            if len(self._buf) > self.max_bytes:
                out.append(None)
                self._buf.clear()
                self._discarding = True
        return out


class ServiceSession:
    """One connection's map, control and hysteresis memory (see the module notes)."""

    def __init__(
        self, online: OnlineMap, control: OnlineControl, dwell_s: float, *, clock: Callable[[], float]
    ) -> None:
        self.map = online
        self.control = control
        self.dwell_s = dwell_s
        self.hold_state = HoldState(PowerState.OFF, float("-inf"))
        self.t_reading = float("-inf")
        self.t_pose = float("-inf")
        self.counts = {"requests": 0, "readings": 0, "poses": 0, "errors": 0, "changed": 0, "outside_readings": 0}
        self._clock = clock
        self._times = np.zeros(TIMES_KEPT)
        self._n_times = 0

    # --- requests ------------------------------------------------------------------------
    def handle(self, line: bytes | None) -> bytes:
        """The reply line to one request line (``None``: a line that was too long). Errors
        of the request (:class:`~lmaps.errors.LmapsError`) become error replies."""
        t0 = self._clock()
        self.counts["requests"] += 1
        try:
            if line is None:
                raise ProtocolError("the line is longer than the server's limit (--max-line-bytes); it was discarded")
            reply = self.apply(parse_request(line, self.map.labels))
        except LmapsError as err:
            self.counts["errors"] += 1
            reply = error_reply(str(err))
        self._times[self._n_times % TIMES_KEPT] = (self._clock() - t0) * 1e3
        self._n_times += 1
        return reply

    def apply(self, request: Request) -> bytes:
        """Apply a parsed request to the session; its reply line."""
        if isinstance(request, Readings):
            return _line(self.enter(request))
        if isinstance(request, Poses):
            return _line(self.decide(request))
        if isinstance(request, Ping):
            return _line({"type": "pong"})
        return _line(self.stats())

    def enter(self, r: Readings) -> dict[str, Any]:
        """Enter classifier results into the map and the control."""
        t = r.t_s
        if t.size == 0:
            return {"type": "ok", "changed": 0, "outside": 0}
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size:
            i = int(back[0])
            raise ProtocolError(f"readings[{i + 1}].t: time goes backwards ({t[i]} -> {t[i + 1]} s)")
        if t[0] < self.t_reading:
            raise ProtocolError(
                f"reading time {t[0]} s is before this connection's last reading at {self.t_reading} s; "
                "times must not go backwards (a new connection starts a new map)"
            )
        report, changes = self.map.insert_batch(r.labels, t, r.tips_mm, r.directions)
        self.control.update(changes)
        self.t_reading = float(t[-1])
        self.counts["readings"] += int(t.size)
        self.counts["changed"] += len(changes)
        self.counts["outside_readings"] += report.entries_outside
        return {"type": "ok", "changed": len(changes), "outside": report.entries_outside}

    def decide(self, p: Poses) -> dict[str, Any]:
        """Held decisions for the poses (see the module notes for poses beyond the grid)."""
        t = p.t_s
        n = t.size
        if n > 1 and (back := np.flatnonzero(np.diff(t) < 0)).size:
            i = int(back[0])
            raise ProtocolError(f"poses[{i + 1}].t: time goes backwards ({t[i]} -> {t[i + 1]} s)")
        if n and t[0] < self.t_pose:
            raise ProtocolError(f"pose time {t[0]} s is before this connection's last pose at {self.t_pose} s")
        raw = decide_raw(self.control, p.tips_mm, p.velocity_mm_s)
        held, self.hold_state = hold(t, raw, self.dwell_s, self.hold_state)
        if n:
            self.t_pose = float(t[-1])
        self.counts["poses"] += n
        states = [_STATE_NAMES[s] for s in held.state.tolist()]
        reasons = [_REASON_NAMES[x] for x in held.reason.tolist()]
        risk = _finite_or_none(held.risk_clearance_mm)
        bound = _finite_or_none(held.boundary_clearance_mm)
        if p.batch:
            return {
                "type": "decision",
                "t": t.tolist(),
                "state": states,
                "reason": reasons,
                "risk_clearance_mm": risk,
                "boundary_clearance_mm": bound,
            }
        return {
            "type": "decision",
            "t": float(t[0]),
            "state": states[0],
            "reason": reasons[0],
            "risk_clearance_mm": risk[0],
            "boundary_clearance_mm": bound[0],
        }

    # --- figures -------------------------------------------------------------------------
    def handle_ms(self) -> dict[str, float | int]:
        """p50/p99 (ms) of the handling times kept, and how many there are."""
        x = self._times[: min(self._n_times, TIMES_KEPT)]
        if x.size == 0:
            return {"p50": 0.0, "p99": 0.0, "n": 0}
        p50, p99 = np.percentile(x, [50, 99]).tolist()
        return {"p50": round(p50, 4), "p99": round(p99, 4), "n": int(x.size)}

    def handle_times(self) -> NDArray[np.float64]:
        """(K,) the handling times kept (ms), oldest first."""
        k = min(self._n_times, TIMES_KEPT)
        return np.roll(self._times, -(self._n_times % TIMES_KEPT))[-k:] if k else np.zeros(0)

    def stats(self) -> dict[str, Any]:
        return {"type": "stats", **self.counts, "rebuilds": self.control.rebuilds, "handle_ms": self.handle_ms()}


def decide_raw(control: OnlineControl, tips_mm: NDArray[np.float64], velocity_mm_s: NDArray[np.float64]) -> Decisions:
    """Raw decisions (no hysteresis) for (N, 3) tips and velocities: ``control.decide`` where
    the tip and the sweep's end lie in the grid, ``OFF`` / ``OUTSIDE`` (clearances +inf / -inf)
    elsewhere."""
    grid = control.grid
    end = tips_mm + velocity_mm_s * control.field.settings.latency_s
    # the voxel index floor(u) is in [0, n) exactly when u is in [0, n): no integer arrays
    u = (np.stack([tips_mm, end]) - grid.origin) / grid.voxel_mm
    inside = ((u >= 0) & (u < grid.shape)).all(axis=(0, 2))
    if inside.size and inside.all():  # the usual case: the control's own arrays, no copies
        return control.decide(tips_mm, velocity_mm_s)
    n = inside.size
    state = np.full(n, int(PowerState.OFF), np.uint8)
    reason = np.full(n, int(Reason.OUTSIDE), np.uint8)
    risk = np.full(n, np.inf)
    bound = np.full(n, -np.inf)
    if inside.any():
        d = control.decide(tips_mm[inside], velocity_mm_s[inside])
        state[inside], reason[inside] = d.state, d.reason
        risk[inside], bound[inside] = d.risk_clearance_mm, d.boundary_clearance_mm
    return Decisions(state, reason, risk, bound)


class ControlService:
    """What every session shares: the plan, the tool, the settings, and the control fields
    built once for the empty map (each session takes a copy of its mutable part)."""

    def __init__(
        self,
        plan: Plan,
        table: LabelTable,
        tool: Tool,
        settings: ControlSettings,
        map_settings: MapSettings,
        *,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.plan = plan
        self.table = table
        self.tool = tool
        self.settings = settings
        self.map_settings = map_settings
        self._clock = clock
        self._template = OnlineControl(plan, plan.grid, table, tool, settings)

    def session(self) -> ServiceSession:
        """A new session: an empty map, the control for it."""
        t = self._template
        # the fields are frozen and never written (a rebuild replaces them): shared, not copied
        control = copy.deepcopy(t, memo={id(t.field): t.field})
        return ServiceSession(
            OnlineMap(self.plan.grid, self.table, self.map_settings), control, self.settings.dwell_s, clock=self._clock
        )

    def warm_up(self) -> None:
        """Compile the kernels (a first insertion and decision) on a throwaway session, so
        that the first client does not wait for them."""
        s = self.session()
        grid = self.plan.grid
        inside = np.flatnonzero(self.plan.working.ravel())
        at = grid.centres(np.stack(np.unravel_index(inside[inside.size // 2 : inside.size // 2 + 1], grid.shape), 1))
        up = np.array([[0.0, 0.0, 1.0]])
        s.enter(Readings(np.zeros(1), np.array([self.table.code(self.plan.risk[0])]), at, up, False))
        s.decide(Poses(np.zeros(1), at, up, False))
