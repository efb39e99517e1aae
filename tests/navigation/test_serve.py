"""navigate serve: the service over real sockets on 127.0.0.1 (a server thread on port 0),
against an oracle built here from OnlineMap + OnlineControl + hold, and the protocol's bad input."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.plan_file import read_plan
from lmaps.mapping.online import OnlineMap
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.voxel_map import MapSettings
from lmaps.navigation import ControlSettings, HoldState, PowerState, Reason, Tool, hold
from lmaps.navigation.control import Decisions
from lmaps.navigation.online import OnlineControl
from lmaps.navigation.service import LineBuffer, ProtocolError, decide_raw, parse_request
from lmaps.workflow.navigate_serve import ServeOptions, ServeResult, navigate_serve

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

PLAN = "box:-8,-8,-2,8,8,16"
VOXEL = 0.5
DURA_TOP = 3.0  # mm: the sensor reads dura once the tool sphere reaches below it


@dataclass
class Server:
    addr: tuple[str, int]
    stop: threading.Event
    result: list[ServeResult]
    events: list[str]
    clients: list[Client]

    def client(self) -> Client:
        """A new connection, closed at the latest when the server stops."""
        self.clients.append(Client(self.addr))
        return self.clients[-1]


@contextmanager
def serving(**kw: Any) -> Iterator[Server]:
    opts = ServeOptions(plan=PLAN, voxel=VOXEL, port=0, **kw)
    ready = threading.Event()
    addr: list[tuple[str, int]] = []
    stop = threading.Event()
    result: list[ServeResult] = []
    events: list[str] = []

    def on_listen(h: str, p: int) -> None:
        addr.append((h, p))
        ready.set()

    th = threading.Thread(
        target=lambda: result.append(navigate_serve(opts, on_listen, stop=stop, on_event=events.append)), daemon=True
    )
    th.start()
    assert ready.wait(10), "the server did not listen"
    srv = Server(addr[0], stop, result, events, [])
    try:
        yield srv
    finally:
        for c in srv.clients:
            c.close()
        stop.set()
        th.join(5)
        assert not th.is_alive()


class Client:
    def __init__(self, addr: tuple[str, int]) -> None:
        self.sock = socket.create_connection(addr, timeout=5)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.rest = b""

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def reply(self) -> dict[str, Any]:
        while b"\n" not in self.rest:
            chunk = self.sock.recv(65536)
            assert chunk, "the server closed the connection"
            self.rest += chunk
        line, self.rest = self.rest.split(b"\n", 1)
        out: dict[str, Any] = json.loads(line)
        return out

    def ask(self, obj: dict[str, Any] | bytes) -> dict[str, Any]:
        self.send(obj if isinstance(obj, bytes) else json.dumps(obj).encode() + b"\n")
        return self.reply()

    def close(self) -> None:
        self.sock.close()


def _oracle() -> tuple[OnlineMap, OnlineControl, ControlSettings]:
    plan, table = read_plan(PLAN, voxel_mm=VOXEL, margin_mm=10.0)
    settings = ControlSettings(2.0, 3.0, 0.020, 0.1)
    online = OnlineMap(plan.grid, table, MapSettings.from_level("1+2", ShapeSpec(4.5, 5.5)))
    return online, OnlineControl(plan, plan.grid, table, Tool(4.5), settings), settings


def _descent() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """A tool descending at 10 mm/s from z = 12 mm: readings at 100 Hz (bone, then dura once the
    sphere reaches below DURA_TOP), poses at 1 kHz; some poses wander beyond the grid."""
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 0.8, 0.001)
    z = 12.0 - 10.0 * t
    tips = np.stack([0.3 * np.sin(7 * t), 0.2 * np.cos(5 * t), z], axis=1)
    vel = np.gradient(tips, t, axis=0)
    poses = [
        {"t": float(a), "tip_mm": p.tolist(), "velocity_mm_s": v.tolist()} for a, p, v in zip(t, tips, vel, strict=True)
    ]
    for i in rng.choice(len(poses), 12, replace=False).tolist():
        poses[i]["tip_mm"] = [40.0, 0.0, 5.0]  # beyond the grid: OFF / OUTSIDE
    readings = [
        {
            "t": float(t[i]),
            "label": "dura" if z[i] - 2.25 <= DURA_TOP else "bone",
            "tip_mm": tips[i].tolist(),
            "direction": [0.0, 0.0, -1.0],
        }
        for i in range(0, t.size, 10)
    ]
    return readings, poses


def test_decisions_equal_online_control_and_hold_for_the_same_readings_and_poses() -> None:
    readings, poses = _descent()
    online, control, settings = _oracle()
    memory = HoldState(PowerState.OFF, float("-inf"))
    got: list[dict[str, Any]] = []
    want: list[tuple[str, str, float | None, float | None]] = []
    grid = control.grid
    with serving() as srv:
        c = srv.client()
        r = 0
        i = 0
        while i < len(poses):
            while r < len(readings) and readings[r]["t"] <= poses[i]["t"]:
                batch = readings[r : r + (2 if r % 7 == 0 else 1)]  # some readings sent two at a time
                msg: dict[str, Any] = {"type": "reading", "readings": batch} if len(batch) > 1 else batch[0]
                if len(batch) == 1:
                    msg = {"type": "reading", **msg}
                ok = c.ask(msg)
                _, changes = online.insert_batch(
                    [online.labels.code(b["label"]) for b in batch],
                    [b["t"] for b in batch],
                    [b["tip_mm"] for b in batch],
                    [b["direction"] for b in batch],
                )
                control.update(changes)
                assert ok == {"type": "ok", "changed": len(changes), "outside": 0}
                r += len(batch)
            group = poses[i : i + (5 if i % 50 == 0 else 1)]  # and some poses in batches
            reply = c.ask({"type": "pose", "poses": group} if len(group) > 1 else {"type": "pose", **group[0]})
            if len(group) == 1:
                reply = {k: v if k == "type" else [v] for k, v in reply.items()}
            got += [
                dict(zip(("state", "reason", "r", "b"), x, strict=True))
                for x in zip(
                    reply["state"],
                    reply["reason"],
                    reply["risk_clearance_mm"],
                    reply["boundary_clearance_mm"],
                    strict=True,
                )
            ]
            # the oracle: decide where the tip and the sweep's end lie in the grid, OFF beyond it, then hold
            p = np.array([g["tip_mm"] for g in group])
            v = np.array([g["velocity_mm_s"] for g in group])
            n = len(group)
            raw = Decisions(
                np.zeros(n, np.uint8), np.full(n, Reason.OUTSIDE, np.uint8), np.full(n, np.inf), np.full(n, -np.inf)
            )
            for k in range(n):
                ends = (p[k : k + 1], p[k : k + 1] + v[k : k + 1] * settings.latency_s)
                if all(grid.contains(grid.index_of(e))[0] for e in ends):
                    d = control.decide(p[k : k + 1], v[k : k + 1])
                    raw.state[k], raw.reason[k] = d.state[0], d.reason[0]
                    raw.risk_clearance_mm[k], raw.boundary_clearance_mm[k] = (
                        d.risk_clearance_mm[0],
                        d.boundary_clearance_mm[0],
                    )
            held, memory = hold([g["t"] for g in group], raw, settings.dwell_s, memory)
            for k in range(n):
                rc, bc = float(held.risk_clearance_mm[k]), float(held.boundary_clearance_mm[k])
                want.append(
                    (
                        PowerState(held.state[k]).name,
                        Reason(held.reason[k]).name,
                        rc if np.isfinite(rc) else None,
                        bc if np.isfinite(bc) else None,
                    )
                )
            i += len(group)
        stats = c.ask({"type": "stats"})
        c.close()
    assert [(g["state"], g["reason"], g["r"], g["b"]) for g in got] == want
    states = {w[0] for w in want}
    assert states == {"FULL", "REDUCED", "OFF"}  # the descent meets every state
    assert {w[1] for w in want} >= {"RISK", "OUTSIDE", "DWELL", "CLEAR"}
    assert stats["poses"] == len(poses) and stats["readings"] == len(readings) and stats["errors"] == 0


BAD_LINES = [
    (b"not json", "invalid JSON"),
    (b"\xff\xfe{}", "not UTF-8"),
    (b"[1, 2]", "JSON object"),
    (b'{"type": "pose", "t": NaN, "tip_mm": [0,0,0], "velocity_mm_s": [0,0,0]}', "non-finite"),
    (b'{"type": "pose", "t": 1e999, "tip_mm": [0,0,0], "velocity_mm_s": [0,0,0]}', "finite"),
    (b'{"type": "pose", "t": 1, "tip_mm": [0,0], "velocity_mm_s": [0,0,0]}', "list of 3"),
    (b'{"type": "pose", "t": "1", "tip_mm": [0,0,0], "velocity_mm_s": [0,0,0]}', "expected a number"),
    (b'{"type": "pose", "t": 1, "tip_mm": [0,0,true], "velocity_mm_s": [0,0,0]}', "expected a number"),
    (b'{"type": "pose", "t": 1, "tip_mm": [0,0,1e300], "velocity_mm_s": [0,0,0]}', "range"),
    (b'{"type": "pose", "t": 1, "tip_mm": [0,0,0]}', "missing"),
    (b'{"type": "pose", "t": 1, "tip_mm": [0,0,0], "velocity": [0,0,0]}', "unknown key"),
    (b'{"type": "pose", "poses": 3}', "list of objects"),
    (b'{"type": "pose", "poses": [1]}', "expected an object"),
    (b'{"type": "reading", "t": 1, "label": "granite", "tip_mm": [0,0,0]}', "not a label"),
    (b'{"type": "reading", "t": 1, "label": "unknown", "tip_mm": [0,0,0]}', "not a label"),
    (b'{"type": "reading", "t": 1, "label": 3, "tip_mm": [0,0,0]}', "not a label"),
    (b'{"type": "teleport"}', "unknown request type"),
    (b'{"kind": "ping"}', "unknown request type"),
    (b"[" * 100_000, "nested too deeply"),
]


@pytest.mark.parametrize(("line", "message"), BAD_LINES, ids=[str(i) for i in range(len(BAD_LINES))])
def test_parse_request_refuses_bad_lines_with_a_message(line: bytes, message: str) -> None:
    _, table = read_plan(PLAN, voxel_mm=VOXEL, margin_mm=10.0)
    with pytest.raises(ProtocolError, match=message):
        parse_request(line, table)


def test_malformed_lines_get_error_replies_and_the_next_valid_line_still_works() -> None:
    with serving(max_line_bytes=200_000) as srv:
        c = srv.client()
        for line, message in BAD_LINES:
            err = c.ask(line + b"\n")
            assert err["type"] == "error" and message in err["message"], (line[:40], err)
            assert c.ask({"type": "ping"}) == {"type": "pong"}
        # times going backwards: an error, the session unchanged
        assert c.ask({"type": "reading", "t": 2.0, "label": "bone", "tip_mm": [0, 0, 10]})["type"] == "ok"
        err = c.ask({"type": "reading", "t": 1.0, "label": "bone", "tip_mm": [0, 0, 10]})
        assert err["type"] == "error" and "backwards" in err["message"]
        assert c.ask({"type": "pose", "t": 5.0, "tip_mm": [0, 0, 10], "velocity_mm_s": [0, 0, 0]})["type"] == "decision"
        err = c.ask({"type": "pose", "t": 4.0, "tip_mm": [0, 0, 10], "velocity_mm_s": [0, 0, 0]})
        assert err["type"] == "error" and "before" in err["message"]
        stats = c.ask({"type": "stats"})
        assert stats["errors"] == len(BAD_LINES) + 2 and stats["readings"] == 1 and stats["poses"] == 1
        c.close()


def test_an_over_long_line_gets_one_error_and_the_rest_of_it_is_discarded() -> None:
    with serving(max_line_bytes=1024) as srv:
        c = srv.client()
        c.send(b'{"type": "ping", "pad": "' + b"x" * 3000)  # too long already, no newline yet
        assert "longer than" in c.reply()["message"]
        c.send(b"y" * 5000)  # still the same line: no further reply
        c.send(b'"}\n{"type": "ping"}\n')
        assert c.reply() == {"type": "pong"}
        c.send(b'{"type": "ping", "pad": "' + b"z" * 2000 + b'"}\n{"type": "ping"}\n')  # too long, whole
        assert "longer than" in c.reply()["message"]
        assert c.reply() == {"type": "pong"}
        c.close()


def test_a_disconnect_mid_line_leaves_the_server_serving_a_new_client_a_new_map() -> None:
    pose = {"type": "pose", "t": 1.0, "tip_mm": [0.0, 0.0, 6.0], "velocity_mm_s": [0.0, 0.0, -5.0]}
    with serving() as srv:
        a = srv.client()
        assert (
            a.ask({"type": "reading", "t": 0.0, "label": "dura", "tip_mm": [0, 0, 3], "direction": [0, 0, -1]})[
                "changed"
            ]
            > 0
        )
        near = a.ask(pose)
        assert near["risk_clearance_mm"] is not None  # this connection's map knows the dura
        a.send(b'{"type": "pose", "t": 2.0, "tip_')
        a.close()
        b = srv.client()
        fresh = b.ask(pose)
        assert fresh["risk_clearance_mm"] is None and fresh["reason"] == "UNKNOWN"  # a new connection: a new map
        b.close()
        srv.stop.set()
    assert srv.result[0].clients == 2 and srv.result[0].errors == 0
    assert any("mid-line" in e for e in srv.events), srv.events


def test_a_client_beyond_max_clients_is_refused_with_one_line() -> None:
    with serving(max_clients=1) as srv:
        a = srv.client()
        assert a.ask({"type": "ping"}) == {"type": "pong"}
        b = srv.client()
        assert "busy" in b.reply()["message"]
        assert b.sock.recv(10) == b""  # then closed
        b.close()
        a.close()
        for _ in range(50):  # the slot frees once the server has seen the close
            c = srv.client()
            first = c.ask({"type": "ping"})
            c.close()
            if first == {"type": "pong"}:
                break
        assert first == {"type": "pong"}
        srv.stop.set()
    assert srv.result[0].refused >= 1


def test_poses_at_the_grids_faces_are_in_or_beyond_it_as_the_voxel_index_says() -> None:
    """decide_raw's in-grid test (no integer indices) against Grid.index_of / contains: tips and
    sweep ends on each face, a hair inside and outside, decided alone and in one batch."""
    _, control, settings = _oracle()
    grid = control.grid
    lo, hi = grid.origin, grid.origin + grid.extent_mm
    mid = (lo + hi) / 2
    eps = 1e-9
    tips, vels = [mid.copy()], [np.zeros(3)]
    for axis in range(3):
        for face in (lo[axis], hi[axis]):
            for x in (face - eps, face, face + eps):
                p = mid.copy()
                p[axis] = x
                tips.append(p)
                vels.append(np.zeros(3))
                tips.append(mid.copy())  # the tip inside, the sweep's end at x
                v = np.zeros(3)
                v[axis] = (x - mid[axis]) / settings.latency_s
                vels.append(v)
    p, v = np.array(tips), np.array(vels)
    end = p + v * settings.latency_s
    inside = grid.contains(grid.index_of(p)) & grid.contains(grid.index_of(end))
    assert 0 < inside.sum() < inside.size
    batch = decide_raw(control, p, v)
    for k in range(p.shape[0]):
        one = decide_raw(control, p[k : k + 1], v[k : k + 1])
        assert (one.reason[0] == Reason.OUTSIDE and one.boundary_clearance_mm[0] == -np.inf) == (not inside[k])
        assert (one.state[0], one.reason[0]) == (batch.state[k], batch.reason[k])
        assert one.boundary_clearance_mm[0] == batch.boundary_clearance_mm[k]
    empty = decide_raw(control, np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(empty) == 0 and empty.state.dtype == np.uint8


def test_line_buffer_splits_and_bounds_lines() -> None:
    buf = LineBuffer(10)
    assert buf.feed(b"abc\n01234") == [b"abc"]
    assert buf.feed(b"56789") == [] and buf.pending == 10
    assert buf.feed(b"X") == [None] and buf.discarding and buf.pending == 0
    assert buf.feed(b"more\r\nok\r\n") == [b"ok"]
    assert buf.feed(b"0123456789\n") == [b"0123456789"]  # exactly the limit
    assert buf.feed(b"0123456789A\nz") == [None] and buf.pending == 1


def test_bad_options_are_one_line_before_listening() -> None:
    r = CliRunner().invoke(app, ["navigate", "serve", "--plan", PLAN, "--port", "70000"])
    assert r.exit_code == 2 and "--port" in r.output
    r = CliRunner().invoke(app, ["navigate", "serve", "--plan", PLAN, "--safety", "-1"])
    assert r.exit_code == 2 and "safety" in r.output


def test_cli_prints_where_it_listens_and_the_json_totals_on_sigint() -> None:
    argv = [
        sys.executable,
        "-c",
        "from lmaps.cli.main import run; run()",
        "navigate",
        "serve",
        "--plan",
        PLAN,
        "--voxel",
        str(VOXEL),
        "--port",
        "0",
        "--json",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env) as proc:
        try:
            assert proc.stderr is not None
            line = proc.stderr.readline().decode()
            assert line.startswith("listening on 127.0.0.1:"), line
            c = Client(("127.0.0.1", int(line.rsplit(":", 1)[1])))
            try:
                assert c.ask({"type": "ping"}) == {"type": "pong"}
            finally:
                c.close()
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=5)
        finally:
            proc.kill()
    assert proc.returncode == 0, err
    totals = json.loads(out)
    assert totals["clients"] == 1 and totals["requests"] == 1 and set(totals["handle_ms"]) == {"p50", "p99"}
