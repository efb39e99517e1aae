"""The block CDR encoder (formats/cdr_encode.py) and the writers built on it, against
mcap-ros2-support's serialiser message by message (the oracle), and a synth recording against
the message-by-message path the writers had before (kept here only: :class:`_OldWriter`)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmaps.errors import InputError
from lmaps.formats import synth_writer
from lmaps.formats.cdr_encode import MessageEncoder, payload_bytes
from lmaps.formats.mcap_batch import add_messages
from lmaps.formats.mcap_writer import Ros2McapWriter, audio_pcm, ros2_msgdef
from lmaps.formats.provenance import Provenance
from lmaps.formats.synth_writer import write_session
from lmaps.synthesis.config import Topics
from lmaps.synthesis.records import SynthSession
from lmaps.synthesis.streaming import T_MAX

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

PROV = Provenance(command_line="test", parameters={})
ODD = ["", "a", "ab", "abc", "base", "sensor", "frame_5", "é", "ünïcode_ß"]
EDGE = [0.0, -0.0, 1.0, -1.5, 1e308, -1e308, 5e-324, math.inf, -math.inf, math.nan, 1 / 3]


def _reference(typename: str) -> Any:
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(typename, ros2_msgdef(typename))[typename]


# -- the messages as nested dicts, written out here independently of the writer ------------
def _stamp(t: int) -> dict[str, int]:
    return {"sec": t // 10**9, "nanosec": t % 10**9}


def _v(a: np.ndarray) -> dict[str, float]:
    return {"x": float(a[0]), "y": float(a[1]), "z": float(a[2])}


def _q(a: np.ndarray) -> dict[str, float]:
    return {"x": float(a[0]), "y": float(a[1]), "z": float(a[2]), "w": float(a[3])}


def _pose_dict(kind: str, t: int, p: np.ndarray, q: np.ndarray, frame: str,
               child: str) -> dict[str, Any]:
    hdr = {"stamp": _stamp(t), "frame_id": frame}
    pose = {"position": _v(p), "orientation": _q(q)}
    cov = [0.0] * 36
    if kind == "PoseStamped":
        return {"header": hdr, "pose": pose}
    if kind == "PoseWithCovarianceStamped":
        return {"header": hdr, "pose": {"pose": pose, "covariance": cov}}
    if kind == "TransformStamped":
        return {"header": hdr, "child_frame_id": child,
                "transform": {"translation": _v(p), "rotation": _q(q)}}
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    return {"header": hdr, "child_frame_id": child, "pose": {"pose": pose, "covariance": cov},
            "twist": {"twist": {"linear": zero, "angular": zero}, "covariance": cov}}


def _wrench_dict(t: int, f: np.ndarray, tq: np.ndarray, frame: str,
                 stamped: bool = True) -> dict[str, Any]:
    w = {"force": _v(f), "torque": _v(tq)}
    return {"header": {"stamp": _stamp(t), "frame_id": frame}, "wrench": w} if stamped else w


def _audio_dicts(pcm: np.ndarray, rate: int, t0: int, first: int, block: int,
                 layout: str, dtype: str) -> list[tuple[int, str, dict[str, Any]]]:
    import array

    out = []
    for start in range(0, pcm.shape[0], block):
        chunk = pcm[start:start + block]
        t = t0 + ((first + start) * 10**9) // rate
        hdr = {"stamp": _stamp(t), "frame_id": "mic"}
        if layout == "bytes":
            out.append((t, "audio_common_msgs/msg/AudioDataStamped",
                        {"header": hdr, "audio": {"data": chunk.tobytes()}}))
        else:
            data: dict[str, Any] = {f"{k}_data": [] for k in
                                    ("float32", "int32", "int16", "int8", "uint8")}
            code = {"float32": "f", "int32": "i", "int16": "h"}[dtype]
            data[f"{dtype}_data"] = array.array(code, chunk.ravel().tolist())
            info = {"format": {"float32": 1, "int32": 2, "int16": 8}[dtype],
                    "channels": pcm.shape[1], "rate": rate, "chunk": int(chunk.shape[0])}
            out.append((t, "audio_common_msgs/msg/AudioStamped",
                        {"header": hdr, "audio": {"audio_data": data, "info": info}}))
    return out


class _Capture(Ros2McapWriter):
    """Collects what the typed helpers hand to write_encoded, one byte string per message
    (and writes nothing: stamps before 1970 are no MCAP log times)."""

    def __init__(self, path: Path, **kwargs: Any) -> None:
        super().__init__(path, **kwargs)
        self.got: list[tuple[str, str, int, bytes]] = []

    def write_encoded(self, topic: str, typename: str, log_times_ns: np.ndarray,
                      payloads: np.ndarray | Sequence[bytes]) -> None:
        self.got += [(topic, typename, int(t), bytes(p)) for t, p in
                     zip(log_times_ns.tolist(), payload_bytes(payloads), strict=True)]


def _check(got: list[tuple[str, str, int, bytes]],
           want: list[tuple[str, int, dict[str, Any]]]) -> None:
    assert len(got) == len(want)
    for (_, typename, t, data), (wtype, wt, msg) in zip(got, want, strict=True):
        assert (typename, t) == (wtype, wt)
        assert data == _reference(typename)(msg)


def _values(rng: np.random.Generator, n: int, cols: int) -> np.ndarray:
    """Random floats with the edge values mixed in."""
    a = rng.normal(scale=1e3, size=(n, cols))
    mask = rng.random((n, cols)) < 0.3
    a[mask] = rng.choice(EDGE, size=int(mask.sum()))
    return a


def _times(rng: np.random.Generator, n: int) -> np.ndarray:
    """ns times of either sign, including whole seconds and the int32 limits."""
    t = rng.integers(-(2**31) * 10**9, (2**31 - 1) * 10**9, size=n)
    t[: min(n, 3)] = [-1, 0, (2**31 - 1) * 10**9 + 999_999_999][: min(n, 3)]
    return t


# -- each message type against the serialiser ----------------------------------------------
@pytest.mark.parametrize("frame", ODD)
@pytest.mark.parametrize("kind", ["PoseStamped", "PoseWithCovarianceStamped",
                                  "TransformStamped", "Odometry"])
def test_pose_rows_equal_the_serialisers_bytes(tmp_path: Path, kind: str, frame: str) -> None:
    rng = np.random.default_rng(len(frame))
    t, p, q = _times(rng, 12), _values(rng, 12, 3), _values(rng, 12, 4)
    with _Capture(tmp_path / "x.mcap") as w:
        w.write_pose("/p", t, p, q, frame_id=frame, child_frame_id=frame + "c", kind=kind)  # type: ignore[arg-type]
    typename = "nav_msgs/msg/Odometry" if kind == "Odometry" else f"geometry_msgs/msg/{kind}"
    _check(w.got, [(typename, int(t[i]), _pose_dict(kind, int(t[i]), p[i] * 1e-3, q[i], frame,
                                                    frame + "c")) for i in range(12)])


@pytest.mark.parametrize("frames", [("base", "flange"), ("", "a"), ("abc", ""),
                                    ("w", "é")])
@pytest.mark.parametrize("edges", [1, 2, 3])
def test_tf_rows_equal_the_serialisers_bytes(tmp_path: Path, frames: tuple[str, str],
                                             edges: int) -> None:
    rng = np.random.default_rng(edges)
    t = _times(rng, 9)
    arrays = [(frames[0] + str(k) * k, frames[1], _values(rng, 9, 3), _values(rng, 9, 4))
              for k in range(edges)]
    with _Capture(tmp_path / "x.mcap", length_unit="m") as w:
        w.write_tf_multi(t, arrays, static=edges == 2)
    want = [("tf2_msgs/msg/TFMessage", int(t[i]),
             {"transforms": [_pose_dict("TransformStamped", int(t[i]), tr[i], rot[i], pa, ch)
                             for pa, ch, tr, rot in arrays]}) for i in range(9)]
    _check(w.got, want)
    assert {g[0] for g in w.got} == {"/tf_static" if edges == 2 else "/tf"}


@pytest.mark.parametrize("frame", ODD)
@pytest.mark.parametrize("stamped", [True, False])
def test_wrench_rows_equal_the_serialisers_bytes(tmp_path: Path, frame: str,
                                                 stamped: bool) -> None:
    rng = np.random.default_rng(3)
    t, f, tq = _times(rng, 10), _values(rng, 10, 3), _values(rng, 10, 3)
    lt = t + 17
    with _Capture(tmp_path / "x.mcap") as w:
        w.write_wrench("/ft", t, f, tq, frame_id=frame, stamped=stamped, log_time_ns=lt)
    typename = "geometry_msgs/msg/WrenchStamped" if stamped else "geometry_msgs/msg/Wrench"
    _check(w.got, [(typename, int(lt[i]), _wrench_dict(int(t[i]), f[i], tq[i], frame, stamped))
                   for i in range(10)])


@pytest.mark.parametrize("n", [0, 1, 1023, 1024, 2048, 2500])
@pytest.mark.parametrize(("layout", "dtype", "channels"),
                         [("bytes", "int16", 1), ("bytes", "int32", 2), ("bytes", "float32", 1),
                          ("typed", "int16", 1), ("typed", "float32", 2), ("typed", "int32", 1)])
def test_audio_rows_equal_the_serialisers_bytes(tmp_path: Path, n: int, layout: str, dtype: str,
                                                channels: int) -> None:
    rng = np.random.default_rng(n)
    samples = rng.uniform(-1.2, 1.2, size=(n, channels))
    pcm = audio_pcm(samples, dtype, channels)  # type: ignore[arg-type]
    with _Capture(tmp_path / "x.mcap") as w:
        w.write_audio_frames("/a", pcm, 44_100, -5_000_000_123, first_frame=3 * 1024,
                             layout=layout, dtype=dtype, channels=channels)  # type: ignore[arg-type]
    _check(w.got, [(tp, t, m) for t, tp, m in
                   _audio_dicts(pcm, 44_100, -5_000_000_123, 3 * 1024, 1024, layout, dtype)])


def test_labels_and_info_equal_the_serialisers_bytes(tmp_path: Path) -> None:
    labels = ["air", "", "bone", "dura_é", "x" * 7]
    t = np.arange(5, dtype=np.int64) * 10**8
    with _Capture(tmp_path / "x.mcap") as w:
        w.write_labels("/label", t, labels)
        w.write_audio_info("/audio_info", 48_000, 5)
    want = [("std_msgs/msg/String", int(ti), {"data": s}) for ti, s in zip(t, labels, strict=True)]
    want.append(("audio_common_msgs/msg/AudioInfo", 5,
                 {"channels": 1, "sample_rate": 48_000, "sample_format": "S16LE", "bitrate": 0,
                  "coding_format": "wave"}))
    _check(w.got, want)


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=60, deadline=None)
@given(frame=st.text(max_size=9), child=st.text(max_size=6),
       rows=st.lists(st.tuples(st.integers(-(2**31) * 10**9, 2**31 * 10**9 - 1),
                               st.lists(finite_or_not, min_size=7, max_size=7)),
                     min_size=0, max_size=6))
def test_any_values_and_lengths_encode_as_the_serialiser_does(
        tmp_path_factory: pytest.TempPathFactory, frame: str, child: str,
        rows: list[tuple[int, list[float]]]) -> None:
    t = np.array([r[0] for r in rows], dtype=np.int64)
    v = np.array([r[1] for r in rows], dtype=np.float64).reshape(len(rows), 7)
    path = tmp_path_factory.mktemp("h") / "x.mcap"
    with _Capture(path, length_unit="m") as w:
        w.write_pose("/p", t, v[:, :3], v[:, 3:], frame_id=frame)
        w.write_tf(t, frame, child, v[:, :3], v[:, 3:])
        w.write_wrench("/f", t, v[:, :3], v[:, 4:], frame_id=child)
    n = len(rows)
    want = [("geometry_msgs/msg/PoseStamped", int(t[i]),
             _pose_dict("PoseStamped", int(t[i]), v[i, :3], v[i, 3:], frame, child))
            for i in range(n)]
    want += [("tf2_msgs/msg/TFMessage", int(t[i]), {"transforms": [
        _pose_dict("TransformStamped", int(t[i]), v[i, :3], v[i, 3:], frame, child)]})
        for i in range(n)]
    want += [("geometry_msgs/msg/WrenchStamped", int(t[i]),
              _wrench_dict(int(t[i]), v[i, :3], v[i, 4:], child)) for i in range(n)]
    _check(w.got, want)


def test_stamps_outside_int32_seconds_are_refused(tmp_path: Path) -> None:
    with Ros2McapWriter(tmp_path / "x.mcap") as w, pytest.raises(InputError, match=r"stamp\.sec"):
        w.write_wrench("/f", [2**31 * 10**9], np.zeros((1, 3)), np.zeros((1, 3)))


def test_block_refuses_a_field_the_layout_lacks() -> None:
    enc = MessageEncoder("std_msgs/msg/Header", ros2_msgdef("std_msgs/msg/Header"))
    sample = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "a"}
    with pytest.raises(InputError, match="no numeric field 'frame_id'"):
        enc.block(sample, {"frame_id": np.zeros(2)}, 2)
    rows = enc.block(sample, {"stamp.sec": np.array([1, -2])}, 2)
    assert rows[1].tobytes() == enc.encode({"stamp": {"sec": -2, "nanosec": 0}, "frame_id": "a"})


def test_written_file_decodes_to_the_values(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rng = np.random.default_rng(5)
    t = np.abs(_times(rng, 40))
    p, q = _values(rng, 40, 3), _values(rng, 40, 4)
    with Ros2McapWriter(tmp_path / "x.mcap", chunk_size=1024) as w:
        w.write_pose("/p", t, p, q, frame_id="odd")
        w.write_labels("/l", t[:2], ["a", "bc"])
    got = []
    with (tmp_path / "x.mcap").open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, ch, msg, ros in reader.iter_decoded_messages(log_time_order=False):
            got.append((ch.topic, msg.log_time, ros))
    poses = [g for g in got if g[0] == "/p"]
    assert [g[1] for g in poses] == t.tolist()
    stamp = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, _, m in poses]
    assert stamp == t.tolist() and {m.header.frame_id for _, _, m in poses} == {"odd"}
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                    for _, _, m in poses])
    quat = np.array([[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                      m.pose.orientation.w] for _, _, m in poses])
    assert np.array_equal(pos, p * 1e-3, equal_nan=True)
    assert np.array_equal(quat, q, equal_nan=True)
    assert [m.data for tp, _, m in got if tp == "/l"] == ["a", "bc"]


# -- a synth recording against the message-by-message path ---------------------------------
class _OldWriter(Ros2McapWriter):
    """The synth writer as it was: nested dicts per message, held, sorted in Python by
    (log time, topic, order of writing), written by mcap-ros2-support's Writer one by one."""

    messages = 0  # written by any instance (the test checks it was used)

    def __init__(self, path: Path, **kwargs: Any) -> None:
        super().__init__(path, **kwargs)
        self.held: list[tuple[int, str, int, str, Mapping[str, Any]]] = []
        self.seq = 0

    def __enter__(self) -> _OldWriter:
        return self

    def hold(self, topic: str, typename: str, message: Mapping[str, Any], t: int) -> None:
        self.held.append((int(t), topic, self.seq, typename, message))
        self.seq += 1

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._w.add_metadata(name, dict(data))

    def write_pose(self, topic: str, t_ns: Any, position: Any, orientation: Any, *,
                   frame_id: str = "base", child_frame_id: str = "flange", kind: str = "PoseStamped",
                   log_time_ns: Any = None) -> None:
        lt = t_ns if log_time_ns is None else log_time_ns
        p = np.asarray(position, np.float64) * 1e-3
        for i in range(len(t_ns)):
            self.hold(topic, "geometry_msgs/msg/PoseStamped",
                      _pose_dict("PoseStamped", int(t_ns[i]), p[i], orientation[i], frame_id,
                                 child_frame_id), int(lt[i]))

    def write_tf(self, t_ns: Any, parent: str, child: str, translation: Any, rotation: Any, *,
                 static: bool = False, topic: str | None = None, log_time_ns: Any = None) -> None:
        lt = t_ns if log_time_ns is None else log_time_ns
        p = np.asarray(translation, np.float64) * 1e-3
        for i in range(len(t_ns)):
            self.hold("/tf", "tf2_msgs/msg/TFMessage", {"transforms": [_pose_dict(
                "TransformStamped", int(t_ns[i]), p[i], rotation[i], parent, child)]}, int(lt[i]))

    def write_wrench(self, topic: str, t_ns: Any, force: Any, torque: Any, *,
                     frame_id: str = "sensor", stamped: bool = True,
                     log_time_ns: Any = None) -> None:
        lt = t_ns if log_time_ns is None else log_time_ns
        for i in range(len(t_ns)):
            self.hold(topic, "geometry_msgs/msg/WrenchStamped",
                      _wrench_dict(int(t_ns[i]), force[i], torque[i], frame_id), int(lt[i]))

    def write_labels(self, topic: str, t_ns: Any, labels: Sequence[str]) -> None:
        for ti, text in zip(t_ns, labels, strict=True):
            self.hold(topic, "std_msgs/msg/String", {"data": str(text)}, int(ti))

    def write_audio_info(self, topic: str, sample_rate: int, t0_ns: int, **_: Any) -> None:
        self.hold(topic, "audio_common_msgs/msg/AudioInfo",
                  {"channels": 1, "sample_rate": int(sample_rate), "sample_format": "S16LE",
                   "bitrate": 0, "coding_format": "wave"}, int(t0_ns))

    def write_audio_frames(self, topic: str, pcm: np.ndarray, sample_rate: int, t0_ns: int, *,
                           first_frame: int = 0, block: int = 1024, **_: Any) -> None:
        for t, typename, msg in _audio_dicts(pcm, sample_rate, t0_ns, first_frame, block,
                                             "bytes", "int16"):
            self.hold(topic, typename, msg, t)

    def flush_before(self, t_ns: int) -> None:
        self.held.sort(key=lambda m: (m[0], m[1], m[2]))
        k = 0
        while k < len(self.held) and self.held[k][0] < t_ns:
            k += 1
        ready, self.held = self.held[:k], self.held[k:]
        for t, topic, _, typename, message in ready:
            self._w.write_message(topic, self._schema(typename), message, log_time=t,
                                  publish_time=t)
            _OldWriter.messages += 1

    def close(self) -> None:
        if not self._fh.closed:
            self.flush_before(T_MAX + 1)
        super().close()


@pytest.fixture(scope="module")
def milling() -> SynthSession:
    from lmaps.synthesis.milling import milling_session
    from tests.synthesis.conftest import small_milling_config

    return milling_session(small_milling_config(), seed=7)


@pytest.mark.parametrize("block_s", [None, 0.7])
def test_synth_recording_is_the_message_by_message_one(
        milling: SynthSession, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        block_s: float | None) -> None:
    write_session(tmp_path / "new", milling, PROV, Topics(), block_s=block_s)
    monkeypatch.setattr(synth_writer, "_TimeOrderedWriter", _OldWriter)
    before = _OldWriter.messages
    write_session(tmp_path / "old", milling, PROV, Topics(), block_s=block_s)
    assert _OldWriter.messages - before > 1000
    new = (tmp_path / "new" / "recording.mcap").read_bytes()
    assert new == (tmp_path / "old" / "recording.mcap").read_bytes()
    assert len(new) > 100_000


# -- many Message records at once (formats/mcap_batch.py) against add_message --------------
def _raw_file(chunk_size: int, chunking: bool, msgs: list[tuple[int, int, bytes]],
              splits: list[int], batched: bool) -> bytes:
    """The messages in runs between the split points, a channel registered after some runs
    (as the writers register one before a topic's first message); each run through
    add_messages or add_message per message."""
    import io

    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size, use_chunking=chunking)
    w.start(profile="ros2", library="test")
    sid = w.register_schema("s", "ros2msg", b"int32 a")
    for topic in ("/a", "/b", "/c"):
        w.register_channel(topic, "cdr", sid)
    for a, b in itertools.pairwise([0, *sorted(splits), len(msgs)]):
        part = msgs[a:b]
        if batched:
            add_messages(w, np.array([m[0] for m in part], dtype=np.int64),
                         np.array([m[1] for m in part], dtype=np.int64), [m[2] for m in part])
        else:
            for c, t, d in part:
                w.add_message(channel_id=c, log_time=t, data=d, publish_time=t, sequence=0)
        if a % 3 == 1:
            w.register_channel(f"/x{a}", "cdr", sid)
    w.finish()
    return buf.getvalue()


@settings(max_examples=80, deadline=None)
@given(msgs=st.lists(st.tuples(st.integers(1, 3), st.integers(0, 2**63 - 1),
                               st.binary(max_size=70)), max_size=60),
       chunk_size=st.sampled_from([0, 40, 100, 333, 4096]), chunking=st.booleans(),
       data=st.data())
def test_add_messages_writes_what_add_message_writes(
        msgs: list[tuple[int, int, bytes]], chunk_size: int, chunking: bool,
        data: st.DataObject) -> None:
    splits = data.draw(st.lists(st.integers(0, len(msgs)), max_size=4))
    assert (_raw_file(chunk_size, chunking, msgs, splits, batched=True)
            == _raw_file(chunk_size, chunking, msgs, splits, batched=False))


def test_add_messages_refuses_negative_log_times() -> None:
    with pytest.raises(InputError, match="unsigned"):
        add_messages(object(), np.array([1]), np.array([-1]), [b""])
