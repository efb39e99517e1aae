"""Ingest speed: rosbags vs mcap-ros2-support decoding, and a full ingest.

    .venv/bin/python benchmarks/bench_ingest.py            # 100k WrenchStamped side by side
    .venv/bin/python benchmarks/bench_ingest.py --full     # + 1e6 wrench, 1e5 pose, 1 h audio
    .venv/bin/python benchmarks/bench_ingest.py --fast-only --slow   # part 3 alone

Part 1 decodes the same 100k-message MCAP (written by mcap-ros2-support with the real
WrenchStamped definition) through each path and extracts t, force, torque as arrays.
Part 2 times ``lmaps.formats.ingest.ingest`` on a large recording (messages per second,
seconds per recorded hour) and reports the process's peak memory.
Part 3 (``--full`` or ``--fast-only``) decodes 10^6 WrenchStamped + 10^5 PoseStamped
(interleaved, 1 MB zstd chunks) through mcap-ros2-support (with ``--slow`` or ``--full``),
rosbags' deserialiser, rosbags + the numpy fast path, ``lmaps.formats.mcap_fast`` and
``ingest()`` with and without it: seconds, messages per second and peak memory, as the
peak RSS during each call above the RSS before it (Linux ``VmHWM``, reset before each row
through ``/proc/self/clear_refs``), all checked to give the same arrays.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import gc
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lmaps.formats.mcap_writer import Ros2McapWriter
from lmaps.formats.ros_messages import compute_layout

WRENCH = "geometry_msgs/msg/WrenchStamped"
POSE = "geometry_msgs/msg/PoseStamped"


def fast_write(path: Path, streams: list[tuple[str, str, int, float]]) -> None:
    """Write n messages per (topic, type, n, rate) quickly: the first through
    mcap-ros2-support, the rest as copies of its bytes with the numeric fields replaced.
    Streams are interleaved one recorded second at a time, so chunks hold every topic."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(0)
    t0 = 1_700_000_000_000_000_000
    with Ros2McapWriter(path, chunk_size=1 << 20) as w:
        raw = w._w._writer
        plans = []
        for topic, typ, n, rate in streams:
            if typ == WRENCH:
                w.write_wrench(topic, [t0], [[1.0, 2, 3]], [[4.0, 5, 6]], frame_id="ft")
            else:
                w.write_pose(topic, [t0], [[1.0, 2, 3]], [[0.0, 0, 0, 1]], frame_id="base")
            sample = _first_payload(path, w)
            layout = compute_layout(store, typ, sample, "cdr")
            assert layout is not None
            plans.append((w._w._channel_ids[topic], sample, layout, n, rate))
        second = 0
        while any(second * rate + 1 < n for *_, n, rate in plans):
            for cid, sample, layout, n, rate in plans:
                start = 1 + int(second * rate)
                m = min(int(rate), n - start)
                if m <= 0:
                    continue
                buf = bytearray(sample * m)  # field assignment keeps the bytes between fields
                arr = np.frombuffer(buf, dtype=layout.dtype)
                t = t0 + (np.arange(start, start + m) * (1e9 / rate)).astype(np.int64)
                arr["header.stamp.sec"] = t // 1_000_000_000
                arr["header.stamp.nanosec"] = t % 1_000_000_000
                for name in layout.dtype.names or ():
                    if name.startswith(("wrench.", "pose.position")):
                        arr[name] = rng.normal(size=m)
                size = layout.size
                for i in range(m):
                    raw.add_message(cid, log_time=int(t[i]), publish_time=int(t[i]), sequence=0,
                                    data=buf[i * size:(i + 1) * size])
            second += 1


def _first_payload(path: Path, w: Ros2McapWriter) -> bytes:
    """The first message re-encoded by mcap-ros2-support from the schema just registered."""
    from mcap_ros2._dynamic import serialize_dynamic

    name = next(reversed(w._schemas))
    enc = serialize_dynamic(name, w._schemas[name].data.decode())[name]
    t0 = 1_700_000_000_000_000_000
    hdr = {"stamp": {"sec": t0 // 10**9, "nanosec": t0 % 10**9}}
    if name == WRENCH:
        msg = {"header": {**hdr, "frame_id": "ft"},
               "wrench": {"force": {"x": 1.0, "y": 2.0, "z": 3.0},
                          "torque": {"x": 4.0, "y": 5.0, "z": 6.0}}}
    else:
        msg = {"header": {**hdr, "frame_id": "base"},
               "pose": {"position": {"x": 1.0, "y": 2.0, "z": 3.0},
                        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
    return bytes(enc(msg))


def timed(fn):  # type: ignore[no-untyped-def]
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def via_mcap_ros2(path: Path) -> np.ndarray:
    from mcap_ros2.reader import read_ros2_messages

    rows = []
    for m in read_ros2_messages(str(path)):
        r = m.ros_msg
        st, w = r.header.stamp, r.wrench
        rows.append((st.sec * 1_000_000_000 + st.nanosec, w.force.x, w.force.y, w.force.z,
                     w.torque.x, w.torque.y, w.torque.z))
    return np.array(rows)


def via_rosbags(path: Path) -> np.ndarray:
    from rosbags.highlevel import AnyReader

    rows = []
    with AnyReader([path]) as r:
        for conn, _, raw in r.messages():
            m = r.deserialize(raw, conn.msgtype)
            st, w = m.header.stamp, m.wrench
            rows.append((st.sec * 1_000_000_000 + st.nanosec, w.force.x, w.force.y, w.force.z,
                         w.torque.x, w.torque.y, w.torque.z))
    return np.array(rows)


def via_rosbags_fast(path: Path) -> np.ndarray:
    from rosbags.highlevel import AnyReader

    from lmaps.formats.ros_messages import fast_block

    with AnyReader([path]) as r:
        raws = [raw for _, _, raw in r.messages()]
        layout = compute_layout(r.typestore, WRENCH, raws[0], "cdr")
        assert layout is not None
        blocks = [fast_block(layout, raws[i:i + 65536]) for i in range(0, len(raws), 65536)]
    a = np.concatenate(blocks)  # type: ignore[arg-type]
    t = a["header.stamp.sec"].astype(np.int64) * 1_000_000_000 + a["header.stamp.nanosec"]
    cols = [a[f"wrench.{k}.{c}"] for k in ("force", "torque") for c in "xyz"]
    return np.column_stack([t, *cols])


def via_lmaps(path: Path) -> np.ndarray:
    from lmaps.formats.ingest import IngestOptions, ingest

    f = ingest([path], IngestOptions()).session.force
    assert f is not None
    return np.column_stack([f.t_ns, f.force, f.torque])


def raw_mcap(path: Path) -> int:
    from lmaps.formats.ros_reader import McapSource

    src = McapSource([path])
    return sum(1 for _ in src.messages([c.topic for c in src.channels]))


def raw_rosbags(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as r:
        return sum(1 for _ in r.messages())


def part1(tmp: Path, n: int) -> None:
    import lmaps.formats.ingest
    import lmaps.transforms  # noqa: F401

    path = tmp / "wrench.mcap"
    fast_write(path, [("/ft", WRENCH, n, 1000.0)])
    print(f"\n{n} WrenchStamped (one MCAP, zstd chunks), decode to (N, 7) arrays; "
          "shared machine: expect noise")
    print(f"{'path':<52} {'s':>7} {'msg/s':>11} {'vs mcap-ros2':>12}")
    ref = None
    rows = [("mcap-ros2-support read_ros2_messages", via_mcap_ros2),
            ("rosbags AnyReader + deserialize_cdr", via_rosbags),
            ("rosbags AnyReader + lmaps numpy fast path", via_rosbags_fast),
            ("lmaps ingest() (mcap_fast; first call: numba import)", via_lmaps),
            ("container only: lmaps McapSource raw bytes", raw_mcap),
            ("container only: rosbags AnyReader raw bytes", raw_rosbags)]
    truth = None
    for name, fn in rows:
        dt, out = timed(lambda fn=fn: fn(path))
        if isinstance(out, np.ndarray):
            if truth is None:
                truth = out
            assert np.array_equal(out, truth), name  # every path decodes the same numbers
        ref = ref or dt
        print(f"{name:<52} {dt:7.3f} {n / dt:11.0f} {ref / dt:11.1f}x")


def part2(tmp: Path, n_wrench: int, n_pose: int, audio_s: float) -> None:
    import soundfile as sf

    from lmaps.formats.ingest import IngestOptions, ingest

    path = tmp / "big.mcap"
    t = time.perf_counter()
    fast_write(path, [("/ft", WRENCH, n_wrench, 1000.0), ("/pose", POSE, n_pose, 100.0)])
    wav = tmp / "mic.wav"
    rate = 44_100
    with sf.SoundFile(wav, "w", rate, 1, subtype="PCM_16") as f:
        left = int(audio_s * rate)
        rng = np.random.default_rng(1)
        while left:
            m = min(left, 1 << 20)
            f.write((rng.uniform(-0.3, 0.3, m)).astype(np.float32))
            left -= m
    print(f"\nfixtures written in {time.perf_counter() - t:.1f} s "
          f"(mcap {path.stat().st_size / 1e6:.0f} MB, wav {wav.stat().st_size / 1e6:.0f} MB)")
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    dt_ros, res = timed(lambda: ingest([path], IngestOptions()))
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    dt_wav, res2 = timed(lambda: ingest([wav], IngestOptions(start_ns=0)))
    rss2 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    n = n_wrench + n_pose
    rec_h = n_wrench / 1000.0 / 3600.0
    print(f"{'stream':<40} {'s':>8} {'rate':>16} {'s per rec. hour':>16}")
    print(f"{f'{n_wrench} wrench + {n_pose} pose (MCAP)':<40} {dt_ros:8.2f} "
          f"{n / dt_ros:12.0f} msg/s {dt_ros / rec_h:16.1f}")
    print(f"{f'{audio_s:.0f} s of 44.1 kHz PCM_16 WAV':<40} {dt_wav:8.2f} "
          f"{audio_s / dt_wav:10.0f} x real {dt_wav / (audio_s / 3600):16.1f}")
    print(f"peak RSS: {rss0:.0f} MB before, {rss1:.0f} MB after MCAP, {rss2:.0f} MB after WAV "
          f"(decoded arrays: {res.session.force.force.nbytes * 2 / 1e6:.0f} MB force+torque, "
          f"{res2.session.audio.samples.nbytes / 1e6:.0f} MB audio)")
    print(f"fast path: {res.stats}")


# -- part 3: the numba MCAP chunk reader against the other paths --------------------------

_COLS = {WRENCH: [f"wrench.{k}.{c}" for k in ("force", "torque") for c in "xyz"],
         POSE: [f"pose.position.{c}" for c in "xyz"] + [f"pose.orientation.{c}" for c in "xyzw"]}
Decoded = dict[str, tuple[np.ndarray, np.ndarray]]  # topic -> (t_ns int64, values float64)


def _values(msgtype: str, m) -> tuple[int, list[float]]:  # type: ignore[no-untyped-def]
    st = m.header.stamp
    if msgtype.endswith("WrenchStamped"):
        w = m.wrench
        v = [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z]
    else:
        p, q = m.pose.position, m.pose.orientation
        v = [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
    return st.sec * 1_000_000_000 + st.nanosec, v


def _pack(rows: dict[str, tuple[list[int], list[list[float]]]]) -> Decoded:
    return {k: (np.array(t, dtype=np.int64), np.array(v, dtype=np.float64))
            for k, (t, v) in rows.items()}


def dec_mcap_ros2(path: Path) -> Decoded:
    from mcap_ros2.reader import read_ros2_messages

    rows: dict[str, tuple[list[int], list[list[float]]]] = {}
    for m in read_ros2_messages(str(path)):
        t, v = _values(m.schema.name, m.ros_msg)
        r = rows.setdefault(m.channel.topic, ([], []))
        r[0].append(t)
        r[1].append(v)
    return _pack(rows)


def dec_rosbags(path: Path) -> Decoded:
    from rosbags.highlevel import AnyReader

    rows: dict[str, tuple[list[int], list[list[float]]]] = {}
    with AnyReader([path]) as r:
        for conn, _, raw in r.messages():
            t, v = _values(conn.msgtype, r.deserialize(raw, conn.msgtype))
            x = rows.setdefault(conn.topic, ([], []))
            x[0].append(t)
            x[1].append(v)
    return _pack(rows)


def _columns(block: np.ndarray, msgtype: str) -> tuple[np.ndarray, np.ndarray]:
    t = block["header.stamp.sec"].astype(np.int64) * 1_000_000_000 + block["header.stamp.nanosec"]
    return t, np.column_stack([block[c] for c in _COLS[msgtype]]).astype(np.float64)


def dec_rosbags_fast(path: Path) -> Decoded:
    from rosbags.highlevel import AnyReader

    from lmaps.formats.ros_messages import fast_block

    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    pending: dict[str, list[bytes]] = {}
    types: dict[str, str] = {}
    with AnyReader([path]) as r:
        layouts: dict[str, object] = {}

        def flush(topic: str) -> None:
            raws = pending.pop(topic, [])
            if raws:
                block = fast_block(layouts[topic], raws)  # type: ignore[arg-type]
                assert block is not None
                parts.setdefault(topic, []).append(_columns(block, types[topic]))

        for conn, _, raw in r.messages():
            if conn.topic not in layouts:
                layouts[conn.topic] = compute_layout(r.typestore, conn.msgtype, raw, "cdr")
                types[conn.topic] = conn.msgtype
            b = pending.setdefault(conn.topic, [])
            b.append(raw)
            if len(b) >= 65536:
                flush(conn.topic)
        for topic in list(pending):
            flush(topic)
    return {k: (np.concatenate([p[0] for p in v]), np.concatenate([p[1] for p in v]))
            for k, v in parts.items()}


@functools.cache
def _store():  # type: ignore[no-untyped-def]
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def dec_mcap_fast(path: Path) -> Decoded:
    from lmaps.formats.mcap_fast import FastMcap

    store = _store()
    fm = FastMcap(path)
    types = {ch.topic: fm.summary.schemas[ch.schema_id].name for ch in fm.summary.channels.values()}

    def spec(msgtype: str):  # type: ignore[no-untyped-def]
        names = ["header.stamp.sec", "header.stamp.nanosec", *_COLS[msgtype]]
        return lambda sample: (compute_layout(store, msgtype, sample, "cdr"), names)

    res = fm.read_fixed({k: spec(v) for k, v in types.items()}, order="log")
    assert not res.skipped, res.skipped
    return {k: (c.cols[:, 0].astype(np.int64) * 1_000_000_000 + c.cols[:, 1].astype(np.int64),
                c.cols[:, 2:]) for k, c in res.topics.items()}


def _ingest(path: Path, fast: bool) -> Decoded:
    from lmaps.formats import mcap_fast
    from lmaps.formats.ingest import IngestOptions, ingest

    mcap_fast.ENABLED = fast
    try:
        s = ingest([path], IngestOptions()).session
    finally:
        mcap_fast.ENABLED = True
    assert s.force is not None and s.pose is not None
    return {"/ft": (s.force.t_ns, np.hstack([s.force.force, s.force.torque])),
            "/pose": (s.pose.t_ns, np.hstack([s.pose.position, s.pose.orientation]))}


def _status_mb(key: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def measured(fn, path: Path) -> tuple[float, float, Decoded]:  # type: ignore[no-untyped-def]
    """Seconds, peak RSS above the RSS before the call (MB; Linux VmHWM after resetting it
    through /proc/self/clear_refs), and the result."""
    gc.collect()
    base = _status_mb("VmRSS")
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")  # reset the high-water mark
    t = time.perf_counter()
    out = fn(path)
    dt = time.perf_counter() - t
    peak = _status_mb("VmHWM") - base
    return dt, peak, out


def part3(tmp: Path, n_wrench: int, n_pose: int, slow: bool) -> None:
    from lmaps.formats.mcap_fast import FastMcap

    path = tmp / "fast.mcap"
    fast_write(path, [("/ft", WRENCH, n_wrench, 1000.0), ("/pose", POSE, n_pose, 100.0)])
    n = n_wrench + n_pose
    size_mb = path.stat().st_size / 1e6
    chunks = len(FastMcap(path).summary.chunk_indexes)
    FastMcap(path).read_fixed({})  # numba: load the cached kernels outside the timings
    _store()
    print(f"\n{n_wrench} WrenchStamped + {n_pose} PoseStamped, interleaved, {chunks} zstd chunks "
          f"of 1 MB, {size_mb:.0f} MB file; decode to t_ns + value arrays. Memory: peak RSS "
          "during the call above RSS before it (VmHWM, reset per row)")
    print(f"{'path':<50} {'s':>7} {'msg/s':>10} {'vs rosbags':>10} {'peak MB':>8}")
    rows = [("mcap-ros2-support read_ros2_messages", dec_mcap_ros2, slow),
            ("rosbags AnyReader + deserialize_cdr", dec_rosbags, True),
            ("rosbags AnyReader + lmaps numpy fast path", dec_rosbags_fast, True),
            ("lmaps mcap_fast (numba chunk scan + numpy)", dec_mcap_fast, True),
            ("lmaps ingest(), existing path (rosbags + numpy)", lambda p: _ingest(p, False), True),
            ("lmaps ingest(), mcap_fast path", lambda p: _ingest(p, True), True)]
    truth: Decoded | None = None
    ref = None
    for name, fn, run in rows:
        if not run:
            print(f"{name:<50} {'(skipped: --slow to include)':>38}")
            continue
        dt, peak, out = measured(fn, path)
        if name.startswith("lmaps ingest"):
            key = "ingest"
            out = {k: (t, v) for k, (t, v) in out.items()}
        else:
            key = "decode"
        if key == "decode":
            if truth is None:
                truth = out
            for topic, (t, v) in truth.items():  # every decoder gives the same numbers
                assert np.array_equal(out[topic][0], t), (name, topic)
                assert np.array_equal(out[topic][1], v), (name, topic)
        if name.startswith("rosbags AnyReader + deserialize"):
            ref = dt
        speed = f"{(ref / dt):9.1f}x" if ref else f"{'':>10}"
        print(f"{name:<50} {dt:7.2f} {n / dt:10.0f} {speed} {peak:8.0f}")
        if name.endswith("existing path (rosbags + numpy)"):
            existing = out
        if name.endswith("mcap_fast path"):
            for topic, (t, v) in existing.items():  # the ingest paths agree exactly
                assert np.array_equal(out[topic][0], t) and np.array_equal(out[topic][1], v)
    out_mb = (n_wrench * 7 + n_pose * 8) * 8 / 1e6
    print(f"(output arrays: {out_mb:.0f} MB of t_ns + float64 values; one chunk: 1 MB "
          "uncompressed)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--full", action="store_true", help="also 1e6 wrench, 1e5 pose, 1 h audio")
    ap.add_argument("--audio-s", type=float, default=3600.0)
    ap.add_argument("--fast-only", action="store_true",
                    help="only part 3: 10 n WrenchStamped + n PoseStamped through the MCAP "
                         "fast path and the other readers")
    ap.add_argument("--slow", action="store_true",
                    help="part 3 also times mcap-ros2-support (about 15 s per 10^6 messages)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        if args.fast_only or args.full:
            part3(Path(d), 10 * args.n, args.n, args.slow or args.full)
            if args.fast_only:
                return
        part1(Path(d), args.n)
        if args.full:
            part2(Path(d), 1_000_000, 100_000, args.audio_s)
        else:
            part2(Path(d), 100_000, 10_000, 60.0)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
