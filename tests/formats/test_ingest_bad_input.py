"""Bad recordings: each gives one clear error naming the file, or a documented warning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lmaps.errors import FormatError, InputError
from lmaps.formats.ingest import IngestOptions, ingest
from lmaps.formats.mcap_writer import Ros2McapWriter
from lmaps.formats.recording import open_recording
from tests.formats.ros_fixtures import random_stream, write_basic_mcap


def small_chunk_mcap(path: Path, n: int = 600) -> np.ndarray:
    t, f, tq, _, _ = random_stream(n)
    with Ros2McapWriter(path, chunk_size=2048) as w:
        w.write_wrench("/ft", t, f, tq)
    return f


def test_truncated_mcap_refused_unless_allow_partial(tmp_path: Path) -> None:
    src = tmp_path / "cut.mcap"
    f = small_chunk_mcap(src)
    data = src.read_bytes()
    src.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(FormatError, match=r"cut\.mcap: truncated.*--allow-partial"):
        ingest([src], IngestOptions())
    res = ingest([src], IngestOptions(allow_partial=True))
    n = res.session.force.t_ns.size
    assert 0 < n < f.shape[0]
    np.testing.assert_array_equal(res.session.force.force, f[:n])  # what was read is right
    assert any("truncated" in w for w in res.warnings)


def test_corrupt_chunk_is_skipped_and_reported(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    src = tmp_path / "bad.mcap"
    t, f, _, _, _ = random_stream(600)
    with Ros2McapWriter(src, chunk_size=2048) as w:
        w.write_wrench("/ft", t, f, f)
    with src.open("rb") as fh:
        ci = make_reader(fh).get_summary().chunk_indexes[2]
    data = bytearray(src.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length - ci.compressed_size // 2
    data[mid:mid + 16] = bytes(16)  # inside the compressed records of the third chunk
    src.write_bytes(bytes(data))
    with pytest.raises(FormatError, match=r"bad\.mcap: chunk 3 is corrupt.*--allow-partial"):
        ingest([src], IngestOptions())
    res = ingest([src], IngestOptions(allow_partial=True))
    got = res.session.force
    assert 0 < got.t_ns.size < 600
    keep = np.isin(t, got.t_ns)
    np.testing.assert_array_equal(got.force, f[keep])  # the other chunks are intact


def _raw_channel(w: Ros2McapWriter, topic: str, schema: str, enc: str, msg_enc: str,
                 data: bytes) -> None:
    raw = w._w._writer
    sid = raw.register_schema(schema, enc, data)
    cid = raw.register_channel(topic, msg_enc, sid)
    raw.add_message(cid, log_time=1, publish_time=1, sequence=0, data=b"\x00\x01\x00\x00xxxx")


def test_undecodable_schema_and_unknown_encoding_are_skipped_with_warning(tmp_path: Path) -> None:
    src = tmp_path / "mixed.mcap"
    t, f, tq, _, _ = random_stream(30)
    with Ros2McapWriter(src) as w:
        w.write_wrench("/ft", t, f, tq)
        _raw_channel(w, "/svc/_service_event", "pkg/srv/Thing_Event", "ros2msg", "cdr",
                     b"this is ! not a message definition [")
        _raw_channel(w, "/proto", "pkg.Thing", "protobuf", "protobuf", b"\x0a\x00")
    res = ingest([src], IngestOptions())
    np.testing.assert_array_equal(res.session.force.force, f)
    text = " ".join(res.warnings)
    assert "skipped topic /svc/_service_event" in text
    assert "skipped topic /proto" in text and "protobuf" in text
    with open_recording(src) as rec:
        notes = {x.topic: x.note for x in rec.summary().topics}
    assert "protobuf" in notes["/proto"]


def test_missing_topic_and_several_candidates(tmp_path: Path) -> None:
    src = tmp_path / "two.mcap"
    t, f, tq, _, _ = random_stream(10)
    with Ros2McapWriter(src) as w:
        w.write_wrench("/ft_a", t, f, tq)
        w.write_wrench("/ft_b", t, f, tq)
    with pytest.raises(InputError, match=r"several force candidates: /ft_a .*/ft_b .*--force-topic"):
        ingest([src], IngestOptions())
    with pytest.raises(InputError, match=r"--force-topic /nope: no such topic.*/ft_a"):
        ingest([src], IngestOptions(force_topic="/nope"))
    res = ingest([src], IngestOptions(force_topic="/ft_b"))
    assert res.chosen["force"].startswith("/ft_b")


def test_backwards_stamps_sorted_with_warning_or_refused(tmp_path: Path) -> None:
    src = tmp_path / "order.mcap"
    t, f, tq, _, _ = random_stream(50)
    order = np.arange(50)
    order[[10, 11]] = [11, 10]
    with Ros2McapWriter(src) as w:
        w.write_wrench("/ft", t[order], f[order], tq[order], log_time_ns=t)  # header stamps swap
    res = ingest([src], IngestOptions(strict_time=False))
    np.testing.assert_array_equal(res.session.force.t_ns, t)
    np.testing.assert_array_equal(res.session.force.force, f)
    assert any("sorted" in w for w in res.warnings)
    with pytest.raises(InputError, match=r"order\.mcap topic /ft: time stamps go backwards"):
        ingest([src], IngestOptions())


def test_nan_refused_or_dropped(tmp_path: Path) -> None:
    src = tmp_path / "nan.mcap"
    t, f, tq, _, _ = random_stream(20)
    f[4, 1] = np.nan
    tq[9, 0] = np.inf
    with Ros2McapWriter(src) as w:
        w.write_wrench("/ft", t, f, tq)
    with pytest.raises(InputError, match=r"nan\.mcap topic /ft: NaN or inf .*--drop-nonfinite"):
        ingest([src], IngestOptions())
    res = ingest([src], IngestOptions(drop_nonfinite=True))
    assert res.session.force.t_ns.size == 18


@pytest.mark.parametrize("name", ["empty.mcap", "empty.bag", "empty.csv", "empty.wav"])
def test_empty_files(tmp_path: Path, name: str) -> None:
    p = tmp_path / name
    p.write_bytes(b"")
    with pytest.raises(FormatError, match=rf"{name}: empty"):
        ingest([p], IngestOptions())


def test_not_mcap_and_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "fake.mcap"
    p.write_bytes(b"hello world, not mcap")
    with pytest.raises(FormatError, match=r"fake\.mcap: not an MCAP file"):
        ingest([p], IngestOptions())
    with pytest.raises(FormatError, match="no such file"):
        ingest([tmp_path / "absent.mcap"], IngestOptions())


def test_bad_quaternion_refused(tmp_path: Path) -> None:
    src = tmp_path / "q.mcap"
    t, _, _, pos, quat = random_stream(5)
    quat[2] *= 3.0
    with Ros2McapWriter(src) as w:
        w.write_pose("/p", t, pos, quat)
    with pytest.raises(InputError, match=r"q\.mcap topic /p: quaternion 2 has norm"):
        ingest([src], IngestOptions())


def test_tf_pair_not_connected_or_unknown(tmp_path: Path) -> None:
    src = tmp_path / "tf.mcap"
    t = np.arange(3, dtype=np.int64) + 10
    eye = np.tile([0.0, 0, 0, 1], (3, 1))
    with Ros2McapWriter(src) as w:
        w.write_tf(t, "a", "b", np.zeros((3, 3)), eye)
        w.write_tf(t, "c", "d", np.zeros((3, 3)), eye)
    with pytest.raises(InputError, match="not connected"):
        ingest([src], IngestOptions(tf=("a", "d")))
    with pytest.raises(InputError, match="no frame 'zz'"):
        ingest([src], IngestOptions(tf=("a", "zz")))


def test_basic_summary_counts_rates_and_frames(tmp_path: Path) -> None:
    src = tmp_path / "rec.mcap"
    write_basic_mcap(src, n=200)
    with open_recording(src) as rec:
        s = rec.summary()
    by = {x.topic: x for x in s.topics}
    assert by["/ft"].count == 200 and by["/ft"].kind == "force"
    assert by["/ft"].frame_ids == ("ft_sensor",)
    lo, med, hi = by["/ft"].rate_hz
    assert lo <= med <= hi and 900 < med < 1100
    assert by["/label"].kind == "label"


def test_pose_topic_and_tf_together_are_refused(tmp_path: Path) -> None:
    src = tmp_path / "x.mcap"
    t, f, tq, _, _ = random_stream(5)
    with Ros2McapWriter(src) as w:
        w.write_wrench("/ft", t, f, tq)
    with pytest.raises(InputError, match="not both"):
        ingest([src], IngestOptions(pose_topic="/pose", tf=("base", "flange")))


def test_a_topic_without_messages_is_a_clear_error(tmp_path: Path) -> None:
    src = tmp_path / "silent.mcap"
    t, f, tq, _, _ = random_stream(5)
    with Ros2McapWriter(src) as w:
        w.write_wrench("/ft", t[:0], f[:0], tq[:0])
    with pytest.raises((InputError, FormatError), match="ft"):
        ingest([src], IngestOptions(force_topic="/ft"))
