"""Recordings written by other tools (mcap-ros2-support, rosbags, soundfile) for the tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from lmaps.formats.mcap_writer import Ros2McapWriter

T0 = 1_700_000_000_123_456_789  # an epoch stamp that float64 seconds could not hold exactly


def random_stream(n: int, seed: int = 0, dt_ns: int = 1_000_000):
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * dt_ns + rng.integers(0, 1000, n)
    force = rng.normal(0, 5, (n, 3))
    torque = rng.normal(0, 0.2, (n, 3))
    pos_mm = rng.uniform(-300, 300, (n, 3))
    quat = Rotation.random(n, random_state=seed).as_quat()
    return t, force, torque, pos_mm, quat


def write_basic_mcap(path: Path, n: int = 300, seed: int = 0) -> dict:
    """Wrench, PoseStamped and a label topic, through mcap-ros2-support."""
    t, force, torque, pos, quat = random_stream(n, seed)
    with Ros2McapWriter(path) as w:
        w.write_wrench("/ft", t, force, torque, frame_id="ft_sensor",
                       log_time_ns=t + 5_000_000)
        w.write_pose("/tool_pose", t, pos, quat, frame_id="base", log_time_ns=t + 7_000_000)
        w.write_labels("/label", t[[0, n // 2, n - 1]], ["air", "bone", "air"])
    return {"t": t, "force": force, "torque": torque, "pos": pos, "quat": quat}


def ros2_store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def ros1_store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


def _wrench_msg(store, t: int, f, tq, frame: str, ros1: bool):
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    stamp = Time(sec=int(t) // 10**9, nanosec=int(t) % 10**9)
    hdr = (T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame) if ros1
           else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame))
    V = T["geometry_msgs/msg/Vector3"]
    wrench = T["geometry_msgs/msg/Wrench"](force=V(*map(float, f)), torque=V(*map(float, tq)))
    return T["geometry_msgs/msg/WrenchStamped"](header=hdr, wrench=wrench)


def _pose_msg(store, t: int, p_m, q, frame: str, ros1: bool):
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=int(t) // 10**9, nanosec=int(t) % 10**9)
    hdr = (T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame) if ros1
           else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame))
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](*map(float, p_m)),
                                       orientation=T["geometry_msgs/msg/Quaternion"](
                                           *map(float, q)))
    return T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose)


def write_rosbag(path: Path, data: dict, *, ros1: bool, storage: str = "sqlite3") -> None:
    """WrenchStamped on /ft and PoseStamped on /pose via rosbags' own writers."""
    if ros1:
        from rosbags.rosbag1 import Writer

        store = ros1_store()
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        store = ros2_store()
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    with writer as w:
        cf = w.add_connection("/ft", "geometry_msgs/msg/WrenchStamped", typestore=store)
        cp = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        for i, t in enumerate(data["t"]):
            m = _wrench_msg(store, t, data["force"][i], data["torque"][i], "ft", ros1)
            w.write(cf, int(t) + 1000, ser(m, "geometry_msgs/msg/WrenchStamped"))
            m = _pose_msg(store, t, data["pos"][i] / 1000.0, data["quat"][i], "base", ros1)
            w.write(cp, int(t) + 2000, ser(m, "geometry_msgs/msg/PoseStamped"))
