"""Ingest speed: rosbags vs mcap-ros2-support decoding, and a full ingest.

    .venv/bin/python benchmarks/bench_ingest.py            # 100k WrenchStamped side by side
    .venv/bin/python benchmarks/bench_ingest.py --full     # + 1e6 wrench, 1e5 pose, 1 h audio

Part 1 decodes the same 100k-message MCAP (written by mcap-ros2-support with the real
WrenchStamped definition) through each path and extracts t, force, torque as arrays.
Part 2 times ``lmaps.formats.ingest.ingest`` on a large recording (messages per second,
seconds per recorded hour) and reports the process's peak memory.
"""

from __future__ import annotations

import argparse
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
    mcap-ros2-support, the rest as copies of its bytes with the numeric fields replaced."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(0)
    with Ros2McapWriter(path, chunk_size=1 << 20) as w:
        raw = w._w._writer
        for topic, typ, n, rate in streams:
            t0 = 1_700_000_000_000_000_000
            if typ == WRENCH:
                w.write_wrench(topic, [t0], [[1.0, 2, 3]], [[4.0, 5, 6]], frame_id="ft")
            else:
                w.write_pose(topic, [t0], [[1.0, 2, 3]], [[0.0, 0, 0, 1]], frame_id="base")
            cid = w._w._channel_ids[topic]
            sample = _first_payload(path, w)
            layout = compute_layout(store, typ, sample, "cdr")
            assert layout is not None
            block = 50_000
            for start in range(1, n, block):
                m = min(block, n - start)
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
            ("lmaps ingest() (rosbags container + fast path)", via_lmaps),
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--full", action="store_true", help="also 1e6 wrench, 1e5 pose, 1 h audio")
    ap.add_argument("--audio-s", type=float, default=3600.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        part1(Path(d), args.n)
        if args.full:
            part2(Path(d), 1_000_000, 100_000, args.audio_s)
        else:
            part2(Path(d), 100_000, 10_000, 60.0)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
