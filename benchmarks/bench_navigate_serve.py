"""`lmaps navigate serve` round trip on 127.0.0.1 at 1 kHz (issue 15): p50 ... p99.9 latency.

    python benchmarks/bench_navigate_serve.py                  # 60 s at 1 kHz (the layered plan)
    python benchmarks/bench_navigate_serve.py --seconds 300    # longer
    python benchmarks/bench_navigate_serve.py --plan box       # a box plan: the unknown rule is live

The server is the real command, started as a subprocess: ``lmaps navigate serve --port 0
--voxel 0.25 ...`` (its stderr's ``listening on HOST:PORT`` says where), on the plan of
``bench_navigate.py``: a layered block 40 x 40 x 30 mm at 0.25 mm voxels, 4.2 M voxels with a
2 mm margin (air above z = 24 mm, bone 18-24, dura below), ``truth``: written to a volume file
and read as ``--plan FILE --working bone,empty`` (the plan knows the dura), or ``box``:
``--plan box:0,0,0,40,40,30 --grid-margin 2`` (it knows nothing, so the map's unknown voxels
are checked at every pose). Risk label dura, the default margins (2 / 3 mm), latency 20 ms.

One client, as a controller would be: one TCP connection (TCP_NODELAY), one request at a time,
each waiting for its reply. A pose line every millisecond, paced by a clock (send k is due at
start + k ms; sleep until then; a late send goes at once, nothing is skipped), and a classifier
reading every 10 ms (100 Hz) half a millisecond after its slot's pose. The tool circles
(radius 10 mm about the block's centre) at 15 mm/s while going down and up between z = 28 mm
(the sphere of radius 2.25 mm in air) and 19.5 mm (0.75 mm into the dura) every 20 s, so the
decisions go FULL -> REDUCED -> OFF and back; each reading is the layer the sphere meets with
the highest rank (bone > dura > empty) at the tool, its direction the motion's (no removal:
a reading for timing, not a simulation of the cut). The lines are encoded before the run.

Printed: the round trip (time.perf_counter_ns from just before the send to the reply's
newline received) p50 / p90 / p99 / p99.9 / max in ms, for the poses and the readings; the
pace (sends more than 0.5 ms after their due time, slots missed: sent 1 ms or more late); the
server's own handling time per request from a ``stats`` request at the end (p50 / p99 over
its last 65,536 requests), its risk-field rebuilds; the decisions' states; the server's peak
resident memory (``/proc/PID/status`` VmHWM, after the build and before SIGINT stops it).
Wall-clock on a shared machine: whatever else runs on it shows in the tail.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lmaps.formats.map_file import write_volume
from lmaps.formats.provenance import Provenance
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable

RATE, READ_EVERY = 1000, 10
SIZE, VOXEL, MARGIN = (40.0, 40.0, 30.0), 0.25, 2.0
BONE_TOP, DURA_TOP = 24.0, 18.0  # air above 24 mm, bone 18-24, dura below
R = 2.25  # the tool sphere (4.5 mm, the server's default --tool-diameter)
SPEED, RADIUS, CENTRE = 15.0, 10.0, (20.0, 20.0)  # mm/s along a circle of 10 mm about the centre
Z_HIGH, Z_LOW, Z_PERIOD = 28.0, 19.5, 20.0  # down and up between these (mm) every 20 s
PERIOD_NS = 1_000_000_000 // RATE


def path(t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tips (N, 3) mm and velocities (N, 3) mm/s at times t (s)."""
    w = SPEED / RADIUS
    tc = t % Z_PERIOD
    down = tc < Z_PERIOD / 2  # the first half of each period down, the second up
    vz = (Z_HIGH - Z_LOW) / (Z_PERIOD / 2)
    z = np.where(down, Z_HIGH - vz * tc, Z_LOW + vz * (tc - Z_PERIOD / 2))
    tips = np.stack([CENTRE[0] + RADIUS * np.cos(w * t), CENTRE[1] + RADIUS * np.sin(w * t), z], axis=1)
    vel = np.stack([-SPEED * np.sin(w * t), SPEED * np.cos(w * t), np.where(down, -vz, vz)], axis=1)
    return tips, vel


def layer_at(z: NDArray[np.float64]) -> list[str]:
    """The layer the sphere at tip height z meets with the highest rank (bone > dura > empty)."""
    bottom, top = z - R, z + R
    return [
        "bone" if b < BONE_TOP and u > DURA_TOP else ("dura" if b < DURA_TOP else "empty")
        for b, u in zip(bottom.tolist(), top.tolist(), strict=True)
    ]


def _json_line(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode() + b"\n"


def workload(seconds: float) -> tuple[list[bytes], list[bytes]]:
    """The pose lines (one per ms) and the reading lines (one per 10 ms, at +0.5 ms)."""
    n = int(seconds * RATE)
    t = np.arange(n) / RATE
    tips, vel = path(t)
    poses = [
        _json_line({"type": "pose", "t": a, "tip_mm": p, "velocity_mm_s": v})
        for a, p, v in zip(t.tolist(), np.round(tips, 4).tolist(), np.round(vel, 4).tolist(), strict=True)
    ]
    tr = t[::READ_EVERY] + 0.5 / RATE
    rt, rv = path(tr)
    d = rv / np.linalg.norm(rv, axis=1, keepdims=True)
    labels = layer_at(rt[:, 2])
    readings = [
        _json_line({"type": "reading", "t": a, "label": lab, "tip_mm": p, "direction": q})
        for a, lab, p, q in zip(tr.tolist(), labels, np.round(rt, 4).tolist(), np.round(d, 5).tolist(), strict=True)
    ]
    return poses, readings


def write_truth_plan(where: Path) -> Path:
    """bench_navigate.py's layered block as a volume file (its ``initial`` volume)."""
    table = LabelTable.default()
    grid = Grid.from_bounds(np.full(3, -MARGIN), np.asarray(SIZE) + MARGIN, VOXEL)
    z = grid.all_centres()[:, 2].reshape(grid.shape)
    lab = np.full(grid.shape, table.code("empty"), np.uint8)
    lab[z < BONE_TOP] = table.code("bone")
    lab[z < DURA_TOP] = table.code("dura")
    out = where / "layered_plan.h5"
    write_volume(out, grid, table, {"initial": lab}, Provenance(command_line="bench_navigate_serve.py"))
    return out


def server_argv(plan: str, plan_file: Path | None) -> list[str]:
    exe = Path(sys.executable).with_name("lmaps")
    head = [str(exe)] if exe.exists() else [sys.executable, "-c", "from lmaps.cli.main import run; run()"]
    if plan_file is not None:
        where = ["--plan", str(plan_file), "--working", "bone,empty"]
    else:
        box = ",".join(f"{x:g}" for x in (0.0, 0.0, 0.0, *SIZE))
        where = ["--plan", f"box:{box}", "--grid-margin", f"{MARGIN:g}"]
    return [*head, "navigate", "serve", *where, "--voxel", f"{VOXEL:g}", "--port", "0", "--json"]


def status_mb(pid: int, key: str) -> float:
    """A memory figure of /proc/PID/status (VmHWM: peak resident, VmRSS: now) in MB (2**20 bytes)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    return math.nan


class Connection:
    """One request at a time: send a line, read its reply line."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.create_connection((host, port), timeout=30)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.rest = b""

    def ask(self, line: bytes) -> bytes:
        self.sock.sendall(line)
        while (nl := self.rest.find(b"\n")) < 0:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise SystemExit("the server closed the connection")
            self.rest += chunk
        reply, self.rest = self.rest[:nl], self.rest[nl + 1 :]
        return reply


def ms(x: NDArray[np.int64]) -> str:
    q = np.percentile(x, [50, 90, 99, 99.9]) / 1e6
    return " ".join(f"{v:8.3f}" for v in (*q.tolist(), float(x.max()) / 1e6))


def run(conn: Connection, poses: list[bytes], readings: list[bytes]) -> dict[str, Any]:
    """The paced loop: pose slot k is due at start + k ms; a slot that has passed before its
    pose could go (the previous round trip ran over it) is missed, not sent late; readings are
    never skipped (each goes at its due time, or at once after the pose when overdue). Round
    trips and send delays in ns, the decisions' states."""
    n, n_read = len(poses), len(readings)
    rtt_pose = np.zeros(n, np.int64)
    delay_pose = np.zeros(n, np.int64)
    rtt_read = np.zeros(n_read, np.int64)
    delay_read = np.zeros(n_read, np.int64)
    states: Counter[str] = Counter()
    changes = 0
    last = ""
    start = time.perf_counter_ns() + 10 * PERIOD_NS
    k = m = r = 0
    while k < n:
        due = start + k * PERIOD_NS
        now = time.perf_counter_ns()
        if now >= due + PERIOD_NS:
            k = (now - start) // PERIOD_NS  # the slots passed are missed
            continue
        if due > now:
            time.sleep((due - now) / 1e9)
        sent = time.perf_counter_ns()
        reply = conn.ask(poses[k])
        rtt_pose[m], delay_pose[m] = time.perf_counter_ns() - sent, sent - due
        m += 1
        state = json.loads(reply)["state"]
        states[state] += 1
        changes += state != last
        last = state
        # the readings due before the next slot (each half a slot after its pose's)
        while r < n_read and (read_due := start + r * READ_EVERY * PERIOD_NS + PERIOD_NS // 2) < due + PERIOD_NS:
            if (wait := read_due - time.perf_counter_ns()) > 0:
                time.sleep(wait / 1e9)
            sent = time.perf_counter_ns()
            reply = conn.ask(readings[r])
            rtt_read[r], delay_read[r] = time.perf_counter_ns() - sent, sent - read_due
            r += 1
            if not reply.startswith(b'{"type":"ok"'):
                raise SystemExit(f"a reading was refused: {reply.decode()}")
        k += 1
    wall = (time.perf_counter_ns() - start) / 1e9
    return {
        "pose": rtt_pose[:m],
        "pose_delay": delay_pose[:m],
        "reading": rtt_read[:r],
        "reading_delay": delay_read[:r],
        "missed": n - m,
        "states": states,
        "changes": changes,
        "wall": wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--plan", choices=("truth", "box"), default="truth")
    a = ap.parse_args()
    poses, readings = workload(a.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        plan_file = write_truth_plan(Path(tmp)) if a.plan == "truth" else None
        argv = server_argv(a.plan, plan_file)
        print("server: " + " ".join(["lmaps", *argv[argv.index("navigate") :]]))
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stderr is not None and proc.stdout is not None
            first = proc.stderr.readline()
            if not first.startswith("listening on "):
                raise SystemExit(f"the server did not start: {first}{proc.stderr.read()}")
            host, port = first.split()[-1].rsplit(":", 1)
            ready_s = time.perf_counter() - t0
            events: list[str] = []
            drain = threading.Thread(target=_drain, args=(proc.stderr, events), daemon=True)
            drain.start()
            idle_hwm, idle_rss = status_mb(proc.pid, "VmHWM"), status_mb(proc.pid, "VmRSS")
            conn = Connection(host, int(port))
            t1 = time.perf_counter()
            conn.ask(b'{"type":"ping"}\n')  # the new connection's session (an empty map): not timed below
            session_ms = (time.perf_counter() - t1) * 1e3
            print(
                f"{a.seconds:g} s: {len(poses):,} poses at {RATE} Hz, {len(readings):,} readings at "
                f"{RATE // READ_EVERY} Hz, plan {a.plan}, grid {_grid_shape()} at {VOXEL} mm; server ready "
                f"in {ready_s:.1f} s, first reply on a new connection {session_ms:.1f} ms"
            )
            r = run(conn, poses, readings)
            stats = json.loads(conn.ask(b'{"type":"stats"}\n'))
            peak_hwm, rss = status_mb(proc.pid, "VmHWM"), status_mb(proc.pid, "VmRSS")
            conn.sock.close()
            proc.send_signal(signal.SIGINT)
            out, _ = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    totals = json.loads(out)
    requests = r["pose"].size + r["reading"].size
    print(f"{requests:,} requests in {r['wall']:.2f} s ({len(poses) / RATE:.2f} s of slots)")
    print(f"{'round trip (ms)':<16} {'n':>7} {'p50':>8} {'p90':>8} {'p99':>8} {'p99.9':>8} {'max':>8}")
    print(f"{'pose':<16} {r['pose'].size:>7} {ms(r['pose'])}")
    print(f"{'reading':<16} {r['reading'].size:>7} {ms(r['reading'])}")
    slots, missed = len(poses), r["missed"]
    pd, rd = r["pose_delay"], r["reading_delay"]
    late = int((pd > PERIOD_NS // 2).sum())
    print(
        f"pace: {slots - missed:,} of {slots:,} pose slots sent, {missed:,} missed ({missed / slots:.2%}; a round "
        f"trip ran over them); 1 kHz kept: {'yes' if missed == 0 else 'NO'}"
    )
    print(
        f"      poses sent > 0.5 ms after due {late:,}, send delay p99 {np.percentile(pd, 99) / 1e6:.3f} ms; "
        f"readings sent >= 1 ms late {int((rd >= PERIOD_NS).sum()):,} of {rd.size:,}, latest {rd.max() / 1e6:.2f} ms"
    )
    h = stats["handle_ms"]
    print(
        f"server handling (stats, last {h['n']:,} requests): p50 {h['p50']:.3f} ms, p99 {h['p99']:.3f} ms; "
        f"{stats['rebuilds']} risk-field rebuilds, {stats['changed']:,} voxels changed, {stats['errors']} errors"
    )
    print(f"decisions: {dict(sorted(r['states'].items()))}, {r['changes']} state changes")
    print(
        f"server memory: peak RSS (VmHWM) {peak_hwm:.0f} MB ({idle_hwm:.0f} MB after the build, RSS then "
        f"{idle_rss:.0f} MB, {rss:.0f} MB at the end); totals on SIGINT: {totals['requests']:,} requests, "
        f"{totals['errors']} errors"
    )
    if events:
        print("server events: " + "; ".join(events))


def _drain(stream: IO[str], into: list[str]) -> None:
    into.extend(line.rstrip() for line in stream)


def _grid_shape() -> tuple[int, ...]:
    return Grid.from_bounds(np.full(3, -MARGIN), np.asarray(SIZE) + MARGIN, VOXEL).shape


if __name__ == "__main__":
    main()
