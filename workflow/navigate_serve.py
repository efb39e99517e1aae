"""The navigate serve step: power control as a TCP service of JSON lines (``lmaps navigate serve``).

``navigate_serve(ServeOptions(plan=...), on_listen=..., stop=...)`` reads the plan as
``navigate replay`` does (:func:`lmaps.formats.plan_file.read_plan`), builds the control
fields once, compiles the kernels, then listens on ``host:port`` (127.0.0.1 by default;
port 0: any free port) and calls ``on_listen(host, port)`` (the CLI prints ``listening on
HOST:PORT``). The protocol is :mod:`lmaps.navigation.service`'s: one reply line per request line.

Clients: one thread each, at most ``max_clients`` at once (a client beyond that gets one
error line and is closed); each connection has its own map, control and hysteresis
(:class:`~lmaps.navigation.service.ServiceSession`), so a new connection starts from an
empty map. Memory per connection: the map (about 25 bytes per voxel plus its closed runs) and
at most ``max_line_bytes`` of an unfinished line; a client that does not read its replies
stops being read (TCP back-pressure), nothing queues. The threads share the interpreter:
two busy clients slow each other.

The server runs until ``stop`` is set (the CLI sets it on SIGINT), checked every 0.1 s; it
then closes every connection and returns the totals (:class:`ServeResult`).
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.workflow._step import StepOptions, StepResult, arg, step_scope
from lmaps.workflow.navigate_common import check_latency_ms, plan_and_settings

if TYPE_CHECKING:
    from lmaps.navigation.service import ControlService

__all__ = ["ServeOptions", "ServeResult", "navigate_serve"]

#: how often the accept loop looks at ``stop`` (s)
POLL_S = 0.1
#: bytes read from a connection at a time
RECV_BYTES = 65536


@dataclass(frozen=True)
class ServeOptions(StepOptions):
    """Options of :func:`navigate_serve`: the plan and control settings as for ``navigate
    replay`` (lengths in mm, times in s, latency in ms), then where to listen and the limits."""

    command: ClassVar[tuple[str, ...]] = ("navigate", "serve")

    plan: str = arg()
    risk: tuple[str, ...] = arg(("dura",))
    working: tuple[str, ...] = arg(("bone",))
    plan_volume: str | None = arg(None)
    plan_in_base_frame: bool = arg(False)
    plan_registration: Path | None = arg(None)
    allow_unpinned: bool = arg(False)
    voxel: float = arg(0.25)
    grid_margin: float = arg(10.0)
    safety: float = arg(2.0)
    warning: float = arg(3.0)
    latency_ms: float = arg(20.0)
    dwell: float = arg(0.1)
    opt: str = arg("1+2")
    tool_diameter: float = arg(4.5)
    active_diameter: float = arg(5.5)
    host: str = arg("127.0.0.1")
    port: int = arg(5006)
    max_clients: int = arg(4)
    max_line_bytes: int = arg(65536)

    def check(self) -> None:
        """Refuse bad options before listening (the control settings are checked where they
        are built, by :class:`~lmaps.navigation.plan.ControlSettings`)."""
        if not (np.isfinite(self.voxel) and self.voxel > 0):
            raise InputError(f"--voxel must be a positive number of mm, got {self.voxel}")
        check_latency_ms(self.latency_ms)
        if not self.risk:
            raise InputError("--risk needs at least one label (default: dura)")
        if not 0 <= self.port <= 65535:
            raise InputError(f"--port must be 0 to 65535 (0: any free port), got {self.port}")
        if self.max_clients < 1:
            raise InputError(f"--max-clients must be at least 1, got {self.max_clients}")
        if self.max_line_bytes < 64:
            raise InputError(f"--max-line-bytes must be at least 64, got {self.max_line_bytes}")


@dataclass(frozen=True)
class ServeResult(StepResult):
    """Totals over every connection when the server stopped: clients served and refused
    (--max-clients), requests, readings and poses handled, error replies, and the handling
    time per request in the server (p50/p99 ms over the last 65,536 requests of the
    connections that ended)."""

    host: str
    port: int
    clients: int
    refused: int
    requests: int
    readings: int
    poses: int
    errors: int
    handle_ms: dict[str, float] = field(default_factory=dict)
    uptime_s: float = 0.0


class _Totals:
    """The server's counts, added to by each connection when it ends."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.counts = {"clients": 0, "refused": 0, "requests": 0, "readings": 0, "poses": 0, "errors": 0}
        self.times: NDArray[np.float64] = np.zeros(0)  # the latest handling times (ms) of the connections that ended

    def add(self, key: str, n: int = 1) -> None:
        with self.lock:
            self.counts[key] += n


def navigate_serve(
    options: ServeOptions,
    on_listen: Callable[[str, int], None] | None = None,
    *,
    stop: threading.Event | None = None,
    on_event: Callable[[str], None] | None = None,
) -> ServeResult:
    """Serve power control until ``stop`` is set (see the module notes). ``on_event`` gets
    one line per connection event (connected, disconnected, refused, internal errors)."""
    from lmaps.navigation.plan import Tool
    from lmaps.navigation.service import ControlService

    o = options
    o.check()
    stop = stop or threading.Event()
    say = on_event or (lambda _: None)
    with step_scope():
        plan, table, settings, map_settings = plan_and_settings(o)
        service = ControlService(plan, table, Tool(o.tool_diameter), settings, map_settings)
        service.warm_up()
    totals = _Totals()
    clients: dict[threading.Thread, socket.socket] = {}
    started = time.monotonic()
    with socket.create_server((o.host, o.port)) as srv:
        srv.settimeout(POLL_S)
        host, port = srv.getsockname()[:2]
        if on_listen is not None:
            on_listen(host, port)
        while not stop.is_set():
            try:
                conn, peer = srv.accept()
            except TimeoutError:
                continue
            except OSError as err:  # e.g. too many open files: wait, do not die
                say(f"accept failed: {err}")
                time.sleep(POLL_S)
                continue
            for th in [t for t in clients if not t.is_alive()]:
                del clients[th]
            who = f"{peer[0]}:{peer[1]}"
            if len(clients) >= o.max_clients:
                totals.add("refused")
                say(f"{who}: refused, {len(clients)} clients connected (--max-clients {o.max_clients})")
                _refuse(conn, o.max_clients)
                continue
            th = threading.Thread(
                target=_client, args=(conn, who, service, o.max_line_bytes, totals, say), name=f"client {who}"
            )
            th.daemon = True
            clients[th] = conn
            totals.add("clients")
            th.start()
        for conn in clients.values():  # wake the readers; each closes its own socket
            with contextlib.suppress(OSError):  # it has closed already
                conn.shutdown(socket.SHUT_RDWR)
        for th in clients:
            th.join(2.0)
    with totals.lock:
        times, c = totals.times, dict(totals.counts)
    pct = (
        {"p50": round(float(np.percentile(times, 50)), 4), "p99": round(float(np.percentile(times, 99)), 4)}
        if times.size
        else {"p50": 0.0, "p99": 0.0}
    )
    return ServeResult(
        host=host,
        port=port,
        clients=c["clients"],
        refused=c["refused"],
        requests=c["requests"],
        readings=c["readings"],
        poses=c["poses"],
        errors=c["errors"],
        handle_ms=pct,
        uptime_s=round(time.monotonic() - started, 3),
    )


def _refuse(conn: socket.socket, limit: int) -> None:
    from lmaps.navigation.service import error_reply

    with conn:
        try:
            conn.settimeout(1.0)
            conn.sendall(error_reply(f"server busy: {limit} clients connected (--max-clients); try again later"))
        except OSError:
            pass


def _client(
    conn: socket.socket,
    who: str,
    service: ControlService,
    max_line_bytes: int,
    totals: _Totals,
    say: Callable[[str], None],
) -> None:
    """One connection: read lines, answer each, until the client goes or the server stops."""
    from lmaps.navigation.service import TIMES_KEPT, LineBuffer, error_reply

    with conn:
        session = service.session()
        buf = LineBuffer(max_line_bytes)
        say(f"{who}: connected (a new map)")
        why = "disconnected"
        try:
            conn.settimeout(None)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            while data := conn.recv(RECV_BYTES):
                out: list[bytes] = []
                for line in buf.feed(data):
                    if line is not None and not line.strip():
                        continue  # a blank line is no request
                    try:
                        out.append(session.handle(line))
                    except Exception as err:  # a bug must not take the server down: one line, then close
                        why = f"closed after an internal error ({type(err).__name__}: {err})"
                        out.append(
                            error_reply(f"internal error: {type(err).__name__}: {err}; the connection is closed")
                        )
                        conn.sendall(b"".join(out))
                        return
                if out:
                    conn.sendall(b"".join(out))
        except OSError as err:
            why = f"connection lost ({err})"
        finally:
            c = session.counts
            if buf.pending:
                why += f" mid-line ({buf.pending} bytes discarded)"
            say(f"{who}: {why} after {c['requests']} requests ({c['errors']} errors)")
            with totals.lock:
                for key in ("requests", "readings", "poses", "errors"):
                    totals.counts[key] += c[key]
                totals.times = np.concatenate([totals.times, session.handle_times()])[-TIMES_KEPT:]
