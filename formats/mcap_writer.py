"""Write ROS 2 MCAP files with the real message definitions (through mcap-ros2-support).

Used to make test fixtures and, by the synthesis commands, to turn simulated streams into
recordings that look like a robot's. Arrays in, one message per row out; positions are given
in millimetres (lmaps' unit) and written in metres (ROS's unit) unless ``length_unit="m"``.

Example::

    with Ros2McapWriter(path) as w:
        w.write_wrench("/ft", t_ns, force, torque, frame_id="sensor")
        w.write_pose("/tool_pose", t_ns, position_mm, quat_xyzw, frame_id="base")
        w.write_tf(t_ns, "base", "flange", position_mm, quat_xyzw)
        w.write_audio("/audio", samples, 44_100, t0_ns)
        w.write_labels("/label", t_ns, ["air", "bone"])

Message definitions of the standard packages come from rosbags' ROS 2 type store (which
holds the upstream ``.msg`` files); ``audio_common_msgs`` is not in it and is defined here,
in both known layouts: the classic ``AudioData {uint8[] data}`` with an ``AudioInfo`` topic,
and the ROS 2 fork's ``AudioStamped {header, Audio {AudioData typed arrays, AudioInfo}}``.
"""

from __future__ import annotations

import array
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from lmaps.errors import InputError
from lmaps.formats.cdr_encode import MessageEncoder, payload_bytes, stamp_fields, xyz_fields
from lmaps.formats.mcap_batch import add_messages

SEP = "=" * 80 + "\n"

# audio_common (ROS 1 and its ROS 2 port): raw bytes plus an AudioInfo topic.
AUDIO_DATA_BYTES = "uint8[] data\n"
AUDIO_INFO_CLASSIC = (
    "uint8 channels\nuint32 sample_rate\nstring sample_format\nuint32 bitrate\n"
    "string coding_format\n"
)
AUDIO_DATA_STAMPED_BYTES = "std_msgs/Header header\naudio_common_msgs/AudioData audio\n"
# The ROS 2 fork (typed arrays; the info travels inside every message).
AUDIO_DATA_TYPED = (
    "float32[] float32_data\nint32[] int32_data\nint16[] int16_data\nint8[] int8_data\n"
    "uint8[] uint8_data\n"
)
AUDIO_INFO_TYPED = "int32 format\nint32 channels\nint32 rate\nint32 chunk\n"
AUDIO_TYPED = "audio_common_msgs/AudioData audio_data\naudio_common_msgs/AudioInfo info\n"
AUDIO_STAMPED_TYPED = "std_msgs/Header header\naudio_common_msgs/Audio audio\n"
#: PortAudio sample-format codes used by the fork's AudioInfo.format.
PA_FORMATS = {"float32": 1, "int32": 2, "int16": 8, "int8": 16, "uint8": 32}

_HEADER_DEPS = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
}

#: Full definitions (main text plus dependencies) of the audio types, keyed by ROS 2 name.
AUDIO_MSGDEFS: dict[str, str] = {
    "audio_common_msgs/msg/AudioData": AUDIO_DATA_BYTES,
    "audio_common_msgs/msg/AudioInfo": AUDIO_INFO_CLASSIC,
    "audio_common_msgs/msg/AudioDataStamped": AUDIO_DATA_STAMPED_BYTES
    + "".join(f"{SEP}MSG: {k}\n{v}" for k, v in _HEADER_DEPS.items())
    + f"{SEP}MSG: audio_common_msgs/AudioData\n{AUDIO_DATA_BYTES}",
    "audio_common_msgs/msg/AudioStamped": AUDIO_STAMPED_TYPED
    + "".join(f"{SEP}MSG: {k}\n{v}" for k, v in _HEADER_DEPS.items())
    + f"{SEP}MSG: audio_common_msgs/Audio\n{AUDIO_TYPED}"
    + f"{SEP}MSG: audio_common_msgs/AudioData\n{AUDIO_DATA_TYPED}"
    + f"{SEP}MSG: audio_common_msgs/AudioInfo\n{AUDIO_INFO_TYPED}",
}


def ros2_msgdef(typename: str) -> str:
    """The ROS 2 message definition text (with dependencies) of ``pkg/msg/Type``."""
    if typename in AUDIO_MSGDEFS:
        return AUDIO_MSGDEFS[typename]
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    if typename not in store.fielddefs:
        raise InputError(f"unknown ROS 2 message type {typename!r}")
    return str(store.generate_msgdef(typename, ros_version=2)[0])


def _stamp(t: int) -> dict[str, int]:
    return {"sec": int(t) // 1_000_000_000, "nanosec": int(t) % 1_000_000_000}


def _header(t: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": _stamp(t), "frame_id": frame_id}


def _vec(v: np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q: np.ndarray) -> dict[str, float]:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def _rows(a: ArrayLike, n: int, cols: int, what: str) -> np.ndarray:
    out = np.asarray(a, dtype=np.float64)
    if out.shape != (n, cols):
        raise InputError(f"{what}: expected shape ({n}, {cols}), got {out.shape}")
    return out


PoseKind = Literal["PoseStamped", "PoseWithCovarianceStamped", "TransformStamped", "Odometry"]


class Ros2McapWriter:
    """A ROS 2 MCAP file being written; use as a context manager.

    Log times default to the header stamps; pass ``log_time_ns`` to make them differ.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
        chunk_size: int = 1 << 20,
        length_unit: Literal["mm", "m"] = "mm",
    ) -> None:
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer

        self.path = Path(path)
        self._scale = 1e-3 if length_unit == "mm" else 1.0
        self._fh = self.path.open("wb")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=comp)
        self._schemas: dict[str, Any] = {}
        self._encoders: dict[str, MessageEncoder] = {}
        self._json_channels: dict[str, int] = {}

    # -- plumbing -------------------------------------------------------------------------
    def __enter__(self) -> Ros2McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if not self._fh.closed:
            self._w.finish()  # type: ignore[no-untyped-call]
            self._fh.close()

    def _schema(self, typename: str) -> Any:
        if typename not in self._schemas:
            self._schemas[typename] = self._w.register_msgdef(typename, ros2_msgdef(typename))
        return self._schemas[typename]

    def encoder(self, typename: str) -> MessageEncoder:
        """The CDR encoder of ``typename`` (one per type and writer)."""
        if typename not in self._encoders:
            self._encoders[typename] = MessageEncoder(typename, ros2_msgdef(typename))
        return self._encoders[typename]

    def _channel(self, topic: str, typename: str) -> int:
        """The channel id of ``topic``, registering the schema and the channel on first use
        as mcap-ros2-support's ``Writer.write_message`` does (same records, same ids)."""
        schema = self._schema(typename)
        ids: dict[str, int] = self._w._channel_ids
        if topic not in ids:
            ids[topic] = self._w._writer.register_channel(topic=topic, message_encoding="cdr",
                                                          schema_id=schema.id)
        return ids[topic]

    def write(
        self, topic: str, typename: str, message: Mapping[str, Any], log_time_ns: int
    ) -> None:
        """Write one message given as nested dicts of the type's fields."""
        data = self.encoder(typename).encode(message)
        self.write_encoded(topic, typename, np.array([int(log_time_ns)], np.int64), [data])

    def write_encoded(self, topic: str, typename: str, log_times_ns: np.ndarray,
                      payloads: np.ndarray | Sequence[bytes]) -> None:
        """Messages already in CDR, in this order: an (N, size) uint8 matrix (one message per
        row, :meth:`MessageEncoder.block`) or N byte strings; (N,) int64 log times (which are
        also the publish times)."""
        cid = self._channel(topic, typename)
        t = np.asarray(log_times_ns, dtype=np.int64)
        add_messages(self._w._writer, np.full(t.size, cid), t, payload_bytes(payloads))

    def write_many(
        self,
        topic: str,
        typename: str,
        messages: Iterable[Mapping[str, Any]],
        log_times_ns: Iterable[int],
    ) -> None:
        for msg, t in zip(messages, log_times_ns, strict=True):
            self.write(topic, typename, msg, t)

    def write_json(
        self,
        topic: str,
        schema_name: str,
        messages: Iterable[Mapping[str, Any]],
        log_times_ns: Iterable[int],
    ) -> None:
        """Write a JSON-encoded channel (schema encoding ``jsonschema``) with the given fields."""
        raw = self._w._writer  # the underlying mcap writer
        if topic not in self._json_channels:
            sid = raw.register_schema(schema_name, "jsonschema", b'{"type": "object"}')
            self._json_channels[topic] = raw.register_channel(topic, "json", sid)
        cid = self._json_channels[topic]
        for msg, t in zip(messages, log_times_ns, strict=True):
            raw.add_message(cid, log_time=int(t), publish_time=int(t), sequence=0,
                            data=json.dumps(msg).encode())

    def _log_times(self, t_ns: np.ndarray, log_time_ns: ArrayLike | None) -> np.ndarray:
        if log_time_ns is None:
            return t_ns
        lt = np.asarray(log_time_ns, dtype=np.int64)
        if lt.shape != t_ns.shape:
            raise InputError(f"log_time_ns: expected shape {t_ns.shape}, got {lt.shape}")
        return lt

    # -- typed helpers (each a block of messages encoded at once, see cdr_encode) ----------
    def write_wrench(
        self,
        topic: str,
        t_ns: ArrayLike,
        force: ArrayLike,
        torque: ArrayLike,
        *,
        frame_id: str = "sensor",
        stamped: bool = True,
        log_time_ns: ArrayLike | None = None,
    ) -> None:
        """``geometry_msgs/msg/WrenchStamped`` (or ``Wrench``): N and N*m, (N, 3) each."""
        t = np.asarray(t_ns, dtype=np.int64)
        f = _rows(force, t.size, 3, "force")
        tq = _rows(torque, t.size, 3, "torque")
        lt = self._log_times(t, log_time_ns)
        typename = "geometry_msgs/msg/WrenchStamped" if stamped else "geometry_msgs/msg/Wrench"
        zero = np.zeros(3)
        wrench = {"force": _vec(zero), "torque": _vec(zero)}
        w = "wrench." if stamped else ""
        sample = {"header": _header(0, frame_id), "wrench": wrench} if stamped else wrench
        cols = {**xyz_fields(f"{w}force", f), **xyz_fields(f"{w}torque", tq)}
        if stamped:
            cols.update(stamp_fields("header.", t))
        self.write_encoded(topic, typename, lt, self.encoder(typename).block(sample, cols, t.size))

    def write_pose(
        self,
        topic: str,
        t_ns: ArrayLike,
        position: ArrayLike,
        orientation: ArrayLike,
        *,
        frame_id: str = "base",
        child_frame_id: str = "flange",
        kind: PoseKind = "PoseStamped",
        log_time_ns: ArrayLike | None = None,
    ) -> None:
        """Poses as PoseStamped, PoseWithCovarianceStamped, TransformStamped or Odometry.

        position : (N, 3) in the writer's ``length_unit``; orientation : (N, 4) x, y, z, w.
        """
        if kind not in _POSE_FIELDS:
            raise InputError(f"unknown pose message kind {kind!r}")
        t = np.asarray(t_ns, dtype=np.int64)
        p = _rows(position, t.size, 3, "position") * self._scale
        q = _rows(orientation, t.size, 4, "orientation")
        lt = self._log_times(t, log_time_ns)
        typename = "nav_msgs/msg/Odometry" if kind == "Odometry" else f"geometry_msgs/msg/{kind}"
        sample = _pose_message(kind, 0, np.zeros(3), np.zeros(4), frame_id, child_frame_id)
        pos, rot = _POSE_FIELDS[kind]
        cols = {**stamp_fields("header.", t), **xyz_fields(pos, p), **xyz_fields(rot, q, "xyzw")}
        self.write_encoded(topic, typename, lt, self.encoder(typename).block(sample, cols, t.size))

    def write_tf(
        self,
        t_ns: ArrayLike,
        parent: str,
        child: str,
        translation: ArrayLike,
        rotation: ArrayLike,
        *,
        static: bool = False,
        topic: str | None = None,
        log_time_ns: ArrayLike | None = None,
    ) -> None:
        """One ``tf2_msgs/msg/TFMessage`` per row, each holding one parent -> child transform."""
        self.write_tf_multi(
            t_ns, [(parent, child, translation, rotation)], static=static, topic=topic,
            log_time_ns=log_time_ns,
        )

    def write_tf_multi(
        self,
        t_ns: ArrayLike,
        edges: Sequence[tuple[str, str, ArrayLike, ArrayLike]],
        *,
        static: bool = False,
        topic: str | None = None,
        log_time_ns: ArrayLike | None = None,
    ) -> None:
        """TFMessages carrying several transforms each: ``edges`` = (parent, child, (N,3), (N,4))."""
        t = np.asarray(t_ns, dtype=np.int64)
        lt = self._log_times(t, log_time_ns)
        arrays = [(pa, ch, _rows(tr, t.size, 3, "translation") * self._scale,
                   _rows(rot, t.size, 4, "rotation")) for pa, ch, tr, rot in edges]
        name = topic or ("/tf_static" if static else "/tf")
        typename = "tf2_msgs/msg/TFMessage"
        sample = {"transforms": [_pose_message("TransformStamped", 0, np.zeros(3), np.zeros(4),
                                               pa, ch) for pa, ch, _, _ in arrays]}
        cols: dict[str, np.ndarray] = {}
        for i, (_, _, tr, rot) in enumerate(arrays):
            e = f"transforms.{i}."
            cols.update(stamp_fields(f"{e}header.", t))
            cols.update(xyz_fields(f"{e}transform.translation", tr))
            cols.update(xyz_fields(f"{e}transform.rotation", rot, "xyzw"))
        mat = self.encoder(typename).block(sample, cols, t.size, {"transforms": len(arrays)})
        self.write_encoded(name, typename, lt, mat)

    def write_labels(
        self, topic: str, t_ns: ArrayLike, labels: Sequence[str]
    ) -> None:
        """``std_msgs/msg/String`` per label event (log time = event time)."""
        t = np.asarray(t_ns, dtype=np.int64)
        if t.size != len(labels):
            raise InputError(f"labels: {len(labels)} labels for {t.size} times")
        encode = self.encoder("std_msgs/msg/String").encode
        self.write_encoded(topic, "std_msgs/msg/String", t,
                           [encode({"data": str(text)}) for text in labels])

    def write_audio(
        self,
        topic: str,
        samples: ArrayLike,
        sample_rate: int,
        t0_ns: int,
        *,
        block: int = 1024,
        layout: Literal["bytes", "typed"] = "bytes",
        dtype: Literal["int16", "float32", "int32"] = "int16",
        channels: int = 1,
        info_topic: str | None = None,
    ) -> None:
        """Audio in blocks of ``block`` frames, stamped with the time of each block's first sample.

        samples : (N,) or (N, channels), floats in [-1, 1] (converted to ``dtype``): integers
        are ``round(x * 2^(bits-1))`` clipped to the int range (+1.0 gives 32767), the
        inverse of the readers' ``int / 2^(bits-1)``.
        ``layout="bytes"``: AudioDataStamped with interleaved little-endian bytes plus one
        AudioInfo message on ``info_topic`` (default ``topic + "_info"``);
        ``layout="typed"``: the ROS 2 fork's AudioStamped with a typed array and inline info.
        """
        pcm = audio_pcm(samples, dtype, channels)
        if layout == "bytes":
            self.write_audio_info(info_topic or f"{topic}_info", sample_rate, t0_ns, dtype=dtype,
                                  channels=channels)
        self.write_audio_frames(topic, pcm, sample_rate, t0_ns, block=block, layout=layout,
                                dtype=dtype, channels=channels)

    def write_audio_info(self, topic: str, sample_rate: int, t0_ns: int, *,
                         dtype: Literal["int16", "float32", "int32"] = "int16",
                         channels: int = 1) -> None:
        """The one ``audio_common_msgs/msg/AudioInfo`` message of the ``bytes`` layout."""
        info = {"channels": channels, "sample_rate": int(sample_rate),
                "sample_format": {"int16": "S16LE", "int32": "S32LE", "float32": "F32LE"}[dtype],
                "bitrate": 0, "coding_format": "wave"}
        self.write(topic, "audio_common_msgs/msg/AudioInfo", info, int(t0_ns))

    def write_audio_frames(
        self,
        topic: str,
        pcm: np.ndarray,
        sample_rate: int,
        t0_ns: int,
        *,
        first_frame: int = 0,
        block: int = 1024,
        layout: Literal["bytes", "typed"] = "bytes",
        dtype: Literal["int16", "float32", "int32"] = "int16",
        channels: int = 1,
    ) -> None:
        """Messages of ``block`` frames of ``pcm`` (from :func:`audio_pcm`), whose first frame
        is frame ``first_frame`` of the track that starts at ``t0_ns``: a track written in
        pieces (each but the last a multiple of ``block`` frames) gives the same messages."""
        n_full = pcm.shape[0] // block
        # the full blocks as one matrix, then the shorter last one
        for start, count, frames in ((0, n_full, block),
                                     (n_full * block, 1, pcm.shape[0] - n_full * block)):
            if count == 0 or frames == 0:
                continue
            chunks = pcm[start:start + count * frames].reshape(count, frames * pcm.shape[1])
            t = np.array([int(t0_ns) + ((first_frame + start + i * frames) * 1_000_000_000)
                          // int(sample_rate) for i in range(count)], dtype=np.int64)
            typename, mat = self._audio_block(chunks, t, frames, int(sample_rate), layout, dtype,
                                              channels)
            self.write_encoded(topic, typename, t, mat)

    def _audio_block(self, chunks: np.ndarray, t: np.ndarray, frames: int, sample_rate: int,
                     layout: str, dtype: str, channels: int) -> tuple[str, np.ndarray]:
        """The messages of (n, frames * channels) samples stamped ``t``: type and rows."""
        header = _header(0, "mic")
        cols = stamp_fields("header.", t)
        if layout == "bytes":
            typename = "audio_common_msgs/msg/AudioDataStamped"
            raw = np.ascontiguousarray(chunks).view(np.uint8)
            sample: dict[str, Any] = {"header": header, "audio": {"data": bytes(raw.shape[1])}}
            cols["audio.data"] = raw
            counts = {"audio.data": raw.shape[1]}
        else:
            typename = "audio_common_msgs/msg/AudioStamped"
            code = {"float32": "f", "int32": "i", "int16": "h"}[dtype]
            data: dict[str, Any] = {f"{k}_data": [] for k in
                                    ("float32", "int32", "int16", "int8", "uint8")}
            data[f"{dtype}_data"] = array.array(code, bytes(chunks.shape[1] * chunks.itemsize))
            info2 = {"format": PA_FORMATS[dtype], "channels": channels, "rate": sample_rate,
                     "chunk": frames}
            sample = {"header": header, "audio": {"audio_data": data, "info": info2}}
            counts = {f"audio.audio_data.{k}": len(v) for k, v in data.items()}
            cols[f"audio.audio_data.{dtype}_data"] = chunks
        return typename, self.encoder(typename).block(sample, cols, t.size, counts)


_POSE_FIELDS: dict[str, tuple[str, str]] = {
    "PoseStamped": ("pose.position", "pose.orientation"),
    "PoseWithCovarianceStamped": ("pose.pose.position", "pose.pose.orientation"),
    "TransformStamped": ("transform.translation", "transform.rotation"),
    "Odometry": ("pose.pose.position", "pose.pose.orientation"),
}


def _pose_message(kind: str, t: int, p: np.ndarray, q: np.ndarray, frame_id: str,
                  child_frame_id: str) -> dict[str, Any]:
    """One pose message of ``kind`` as nested dicts (position p, orientation q x, y, z, w)."""
    hdr = _header(t, frame_id)
    pose = {"position": _vec(p), "orientation": _quat(q)}
    cov = [0.0] * 36
    if kind == "PoseStamped":
        return {"header": hdr, "pose": pose}
    if kind == "PoseWithCovarianceStamped":
        return {"header": hdr, "pose": {"pose": pose, "covariance": cov}}
    if kind == "TransformStamped":
        return {"header": hdr, "child_frame_id": child_frame_id,
                "transform": {"translation": _vec(p), "rotation": _quat(q)}}
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    return {"header": hdr, "child_frame_id": child_frame_id,
            "pose": {"pose": pose, "covariance": cov},
            "twist": {"twist": {"linear": zero, "angular": zero}, "covariance": cov}}


def audio_pcm(samples: ArrayLike, dtype: Literal["int16", "float32", "int32"] = "int16",
              channels: int = 1) -> np.ndarray:
    """(N, channels) samples of ``dtype`` for floats in [-1, 1]: integers are
    ``round(x * 2^(bits-1))`` clipped to the int range (the readers' ``int / 2^(bits-1)``)."""
    x = np.asarray(samples, dtype=np.float64)
    x = x.reshape(-1, channels)
    if dtype == "float32":
        return x.astype("<f4")
    # the readers' convention: int / 2^(bits-1), so scale by 32768 (2^31) and clip
    # +1.0 to the largest code; a float that is k / 32768 comes back exactly
    full = {"int16": 2**15, "int32": 2**31}[dtype]
    return np.clip(np.round(np.clip(x, -1, 1) * full), -full, full - 1).astype(
        f"<{dtype[0]}{int(dtype[-2:]) // 8}")
