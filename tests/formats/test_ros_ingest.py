"""ROS recordings written by real writers, ingested and compared with what was written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lmaps.formats import ros_streams
from lmaps.formats.ingest import IngestOptions, ingest
from lmaps.formats.mcap_writer import Ros2McapWriter
from lmaps.formats.provenance import Provenance
from lmaps.formats.recording import RosRecording, open_recording
from lmaps.formats.session import read_session, write_session
from tests.formats.ros_fixtures import random_stream, write_basic_mcap, write_rosbag


def same_rotation(q1: np.ndarray, q2: np.ndarray) -> bool:
    return bool(np.allclose(np.abs(np.sum(q1 * q2, axis=1)), 1.0, atol=1e-12))


def test_mcap_wrench_pose_labels_round_trip_through_session(tmp_path: Path) -> None:
    src = tmp_path / "rec.mcap"
    truth = write_basic_mcap(src)
    res = ingest([src], IngestOptions())
    out = tmp_path / "s.h5"
    write_session(out, res.session, Provenance.capture(command_line="test"))
    s = read_session(out)
    assert s.force is not None and s.pose is not None and s.labels is not None
    np.testing.assert_array_equal(s.force.t_ns, truth["t"])  # header stamps, exact ns
    np.testing.assert_array_equal(s.force.force, truth["force"])
    np.testing.assert_array_equal(s.force.torque, truth["torque"])
    assert s.force.frame_id == "ft_sensor"
    # ROS metres -> lmaps millimetres, recorded in the source description
    np.testing.assert_allclose(s.pose.position, truth["pos"], rtol=0, atol=1e-9)
    assert "m -> mm" in dict(s.sources)["pose"]
    assert same_rotation(s.pose.orientation, truth["quat"])
    assert [s.labels.names[c] for c in s.labels.codes] == ["air", "bone", "air"]


def test_log_time_option_uses_log_times(tmp_path: Path) -> None:
    src = tmp_path / "rec.mcap"
    truth = write_basic_mcap(src, n=50)
    res = ingest([src], IngestOptions(time="log"))
    assert res.session.force is not None
    np.testing.assert_array_equal(res.session.force.t_ns, truth["t"] + 5_000_000)


def test_fast_path_matches_rosbags_deserialiser_and_falls_back(tmp_path: Path, monkeypatch) -> None:
    src = tmp_path / "rec.mcap"
    t, f, tq, _, _ = random_stream(400)
    with Ros2McapWriter(src) as w:
        w.write_wrench("/ft", t[:200], f[:200], tq[:200], frame_id="a")
        w.write_wrench("/ft", t[200:], f[200:], tq[200:], frame_id="longer_frame")
    monkeypatch.setattr(ros_streams, "BLOCK", 100)
    res = ingest([src], IngestOptions())
    stats = res.stats["/ft"]
    assert stats["fast_blocks"] == 4  # each block has one frame id: all fast
    np.testing.assert_array_equal(res.session.force.force, f)
    monkeypatch.setattr(ros_streams, "BLOCK", 150)  # a block straddles the frame-id change
    res = ingest([src], IngestOptions())
    assert res.stats["/ft"]["slow_messages"] > 0
    np.testing.assert_array_equal(res.session.force.force, f)
    np.testing.assert_array_equal(res.session.force.torque, tq)


@pytest.mark.parametrize("kind", ["PoseWithCovarianceStamped", "TransformStamped", "Odometry"])
def test_other_pose_types_are_found_by_their_fields(tmp_path: Path, kind: str) -> None:
    src = tmp_path / "rec.mcap"
    t, _, _, pos, quat = random_stream(60, seed=3)
    with Ros2McapWriter(src) as w:
        w.write_pose("/p", t, pos, quat, frame_id="world", child_frame_id="tcp", kind=kind)
    pose = ingest([src], IngestOptions()).session.pose
    assert pose is not None
    np.testing.assert_allclose(pose.position, pos, atol=1e-9)
    assert same_rotation(pose.orientation, quat)
    assert pose.frame_id == "world"
    if kind != "PoseWithCovarianceStamped":
        assert pose.child_frame_id == "tcp"


def test_json_channel_with_the_same_fields(tmp_path: Path) -> None:
    src = tmp_path / "rec.mcap"
    t, f, tq, _, _ = random_stream(20)
    msgs = [{"header": {"stamp": {"sec": int(x) // 10**9, "nsec": int(x) % 10**9},
                        "frame_id": "s"},
             "wrench": {"force": dict(zip("xyz", map(float, a), strict=True)),
                        "torque": dict(zip("xyz", map(float, b), strict=True))}}
            for x, a, b in zip(t, f, tq, strict=True)]
    with Ros2McapWriter(src) as w:
        w.write_json("/ft_json", "geometry_msgs/msg/WrenchStamped", msgs, t)
    force = ingest([src], IngestOptions()).session.force
    np.testing.assert_array_equal(force.t_ns, t)
    np.testing.assert_array_equal(force.force, f)


@pytest.mark.parametrize("layout", ["bytes", "typed"])
def test_audio_topics_in_both_layouts(tmp_path: Path, layout: str) -> None:
    src = tmp_path / "rec.mcap"
    rng = np.random.default_rng(1)
    x = np.round(rng.uniform(-0.5, 0.5, 5000) * 32767) / 32767
    with Ros2McapWriter(src) as w:
        w.write_audio("/mic", x, 48_000, 1_000_000_000, layout=layout, block=512)
    audio = ingest([src], IngestOptions()).session.audio
    assert audio is not None
    assert audio.sample_rate == 48_000 and audio.t0_ns == 1_000_000_000
    np.testing.assert_allclose(audio.samples, x * 32767 / 32768, atol=1e-6)


@pytest.mark.parametrize(("ros1", "storage"), [(True, ""), (False, "sqlite3"), (False, "mcap")])
def test_rosbags_written_bags(tmp_path: Path, ros1: bool, storage: str) -> None:
    t, f, tq, pos, quat = random_stream(120, seed=5)
    data = {"t": t, "force": f, "torque": tq, "pos": pos, "quat": quat}
    path = tmp_path / ("rec.bag" if ros1 else "rec2")
    write_rosbag(path, data, ros1=ros1, storage=storage)
    with open_recording(path) as rec:
        assert isinstance(rec, RosRecording)
        summary = rec.summary()
    assert {x.topic: x.count for x in summary.topics} == {"/ft": 120, "/pose": 120}
    s = ingest([path], IngestOptions()).session
    np.testing.assert_array_equal(s.force.t_ns, t)
    np.testing.assert_array_equal(s.force.force, f)
    np.testing.assert_allclose(s.pose.position, pos, atol=1e-9)
    assert same_rotation(s.pose.orientation, quat)


def test_tf_pose_composed_through_static_and_intermediate_frames(tmp_path: Path) -> None:
    src = tmp_path / "tf.mcap"
    n = 80
    t = 2_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    rng = np.random.default_rng(7)
    r_bf = Rotation.random(n, random_state=1)
    p_bf = rng.uniform(-500, 500, (n, 3))
    r_ft = Rotation.random(random_state=2)
    p_ft = np.array([[10.0, -20.0, 150.0]])
    r_wb = Rotation.random(random_state=3)
    p_wb = np.array([[1000.0, 0.0, 5.0]])
    with Ros2McapWriter(src) as w:
        w.write_tf(t[:1], "world", "base", p_wb, r_wb.as_quat()[None], static=True)
        w.write_tf(t[:1], "flange", "tool", p_ft, r_ft.as_quat()[None], static=True)
        w.write_tf(t, "base", "flange", p_bf, r_bf.as_quat())
    pose = ingest([src], IngestOptions(tf=("world", "tool"))).session.pose
    # truth: 4x4 matrices multiplied in the written order
    def mat(r: Rotation, p: np.ndarray) -> np.ndarray:
        m = np.zeros((len(p), 4, 4))
        m[:, :3, :3] = r.as_matrix().reshape(-1, 3, 3)
        m[:, :3, 3], m[:, 3, 3] = p, 1
        return m
    m = mat(r_wb, p_wb) @ mat(r_bf, p_bf) @ mat(r_ft, p_ft)
    np.testing.assert_array_equal(pose.t_ns, t)
    np.testing.assert_allclose(pose.position, m[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(Rotation.from_quat(pose.orientation).as_matrix(), m[:, :3, :3],
                               atol=1e-9)
    assert (pose.frame_id, pose.child_frame_id) == ("world", "tool")
    # upwards: base in tool = inverse chain
    inv = ingest([src], IngestOptions(tf=("tool", "base"))).session.pose
    mi = np.linalg.inv(mat(r_bf, p_bf) @ mat(r_ft, p_ft))
    np.testing.assert_allclose(inv.position, mi[:, :3, 3], atol=1e-6)


def test_tf_published_once_on_dynamic_topic_is_used_as_fixed() -> None:
    from lmaps.formats.tf_tree import TfTree

    tree = TfTree()
    ident = (0.0, 0.0, 0.0, 1.0)
    tree.add("base", "mount", 5, (1.0, 0.0, 0.0), ident, False)  # once, on /tf
    for i in range(100):
        tree.add("mount", "tool", 10 * i, (0.0, float(i), 0.0), ident, False)
    t, p, _ = tree.lookup("base", "tool")
    assert t.size == 100
    np.testing.assert_allclose(p[:, 0], 1.0)
    np.testing.assert_allclose(p[:, 1], np.arange(100.0))
    assert any("published once" in c for c in tree.conflicts)
