"""Decoding ROS messages by the schema found in the file, with a numpy fast path.

The type store is built from the message definitions the recording carries (rosbags parses
``.msg`` and ``.idl`` text), so a field is found by its place in *that* definition, not by an
assumed layout: a channel is a force stream if its type holds a ``geometry_msgs/Wrench``
somewhere, a pose stream if it holds a ``Pose`` or ``Transform``, and the header is whatever
field is a ``std_msgs/Header``.

Fast path: for messages whose fields sit at fixed offsets (everything except sequences;
strings allowed when their bytes are the same in every message, as a constant ``frame_id``
is), a block of messages of equal length is viewed as one numpy structured array. The layout
is computed from the definition and a sample message, checked against rosbags' own
deserialiser on that sample, and each block is checked (equal lengths, identical string
bytes, same CDR header) before use; anything else goes through rosbags message by message.
"""

from __future__ import annotations

import json
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lmaps.formats.ros_reader import Channel

FORCE, POSE, TF, AUDIO, AUDIO_INFO, LABEL = "force", "pose", "tf", "audio", "audio_info", "label"
KINDS = (FORCE, POSE, TF, AUDIO, LABEL)

_HEADER = "std_msgs/msg/Header"
_WRENCH = {"geometry_msgs/msg/Wrench"}
_POSE = {"geometry_msgs/msg/Pose", "geometry_msgs/msg/Transform"}
_SIZES = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
          "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8}
_DTYPES = {"bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1",
           "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4", "float32": "<f4",
           "int64": "<i8", "uint64": "<u8", "float64": "<f8"}


def build_stores(channels: Sequence[Channel]) -> tuple[dict[str, Any], dict[str, str]]:
    """A rosbags type store per topic from the file's definitions; and why topics failed.

    Topics share one store unless their definitions of a type differ (two layouts of
    ``audio_common_msgs/AudioData`` in one file, say): such a topic gets a store of its own.
    """
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    shared = get_typestore(Stores.EMPTY)
    stores: dict[str, Any] = {}
    failed: dict[str, str] = {}
    fallback = None
    for ch in channels:
        if ch.encoding not in ("cdr", "ros1") or not ch.msgtype:
            continue  # JSON needs no definition; unknown encodings are reported by the caller
        try:
            if ch.msgdef_format == "msg":
                typs = get_types_from_msg(ch.msgdef, ch.msgtype)
            elif ch.msgdef_format == "idl":
                typs = {}
                sep = "=" * 80 + "\n"
                parts = ch.msgdef.split(sep)[1:] if ch.msgdef.startswith(sep + "IDL: ") else [
                    "\n" + ch.msgdef]
                for part in parts:
                    typs.update(get_types_from_idl(part.split("\n", 1)[1]))
            else:
                if fallback is None:
                    fallback = get_typestore(Stores.LATEST)
                if ch.msgtype not in fallback.fielddefs:
                    raise ValueError("no message definition in the file")
                typs = {k: v for k, v in fallback.fielddefs.items()
                        if k.split("/")[0] == ch.msgtype.split("/")[0] or k == _HEADER}
                typs.update({k: v for k, v in fallback.fielddefs.items()
                             if k.startswith(("std_msgs/", "geometry_msgs/"))})
            if ch.msgtype not in typs:
                raise ValueError(f"definition does not define {ch.msgtype}")
            clash = any(k in shared.fielddefs and shared.fielddefs[k] != v
                        for k, v in typs.items())
            store = get_typestore(Stores.EMPTY) if clash else shared
            store.register({k: v for k, v in typs.items() if k not in store.fielddefs})
            stores[ch.topic] = store
        except Exception as err:  # rosbags' parsers raise several kinds of errors
            failed[ch.topic] = f"{type(err).__name__}: {err}".splitlines()[0][:200]
    for ch in channels:
        stores.setdefault(ch.topic, shared)
    return stores, failed


def find_field(store: Any, typename: str, targets: set[str]) -> str | None:
    """Dotted path of the first (breadth-first) field whose type is in ``targets``."""
    if typename in targets:
        return ""
    queue: list[tuple[str, str]] = [("", typename)]
    seen = set()
    while queue:
        prefix, typ = queue.pop(0)
        if typ in seen or typ not in store.fielddefs:
            continue
        seen.add(typ)
        for name, (node, detail) in store.fielddefs[typ][1]:
            if node.value == 2:  # NAME
                path = f"{prefix}{name}"
                if detail in targets:
                    return path
                queue.append((f"{path}.", detail))
    return None


def classify(ch: Channel, store: Any) -> str | None:
    """The stream kind a channel can feed, judged from its type's fields."""
    short = ch.msgtype.rsplit("/", 1)[-1]
    if ch.encoding == "json" and ch.msgtype not in store.fielddefs:
        return _classify_name(short)
    if ch.msgtype not in store.fielddefs:
        return None
    if short.lower() == "tfmessage":
        return TF
    if find_field(store, ch.msgtype, _WRENCH) is not None:
        return FORCE
    if find_field(store, ch.msgtype, _POSE) is not None:
        return POSE
    if short == "AudioInfo":
        return AUDIO_INFO
    if "audio" in ch.msgtype.lower():
        return AUDIO
    fields = store.fielddefs[ch.msgtype][1]
    if len(fields) == 1 and fields[0][0] == "data" and fields[0][1][0].value == 1 \
            and fields[0][1][1][0] == "string":
        return LABEL  # std_msgs/String or any one-string message
    return None


def _classify_name(short: str) -> str | None:
    return {"WrenchStamped": FORCE, "Wrench": FORCE, "PoseStamped": POSE,
            "PoseWithCovarianceStamped": POSE, "TransformStamped": POSE, "Odometry": POSE,
            "TFMessage": TF, "String": LABEL, "AudioInfo": AUDIO_INFO, "AudioData": AUDIO,
            "AudioDataStamped": AUDIO, "AudioStamped": AUDIO}.get(short)


@dataclass(frozen=True)
class Layout:
    """Fixed offsets of the primitive fields of one message type, for one sample's strings."""

    dtype: np.dtype[Any]
    size: int
    constant: tuple[tuple[int, int], ...]  # byte ranges that must equal the sample's
    sample: bytes


def compute_layout(store: Any, typename: str, sample: bytes, encoding: str) -> Layout | None:
    """The structured layout of ``typename`` given one serialised sample, or None."""
    cdr = encoding == "cdr"
    if cdr and (len(sample) < 4 or sample[:2] != b"\x00\x01"):
        return None  # big-endian or not plain CDR: leave it to rosbags
    base = 4 if cdr else 0
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    constant: list[tuple[int, int]] = []
    pos = 0

    def align(n: int) -> None:
        nonlocal pos
        if cdr and pos % n:
            pos += n - pos % n

    def walk(typ: str, prefix: str) -> bool:
        nonlocal pos
        for name, (node, detail) in store.fielddefs[typ][1]:
            kind = node.value
            if kind == 1:  # BASE
                basename = detail[0]
                if basename == "string":
                    align(4)
                    start = base + pos
                    if start + 4 > len(sample):
                        return False
                    n = int.from_bytes(sample[start:start + 4], "little")
                    pos += 4 + n
                    constant.append((start, base + pos))
                elif basename in _SIZES:
                    size = _SIZES[basename]
                    align(size)
                    names.append(prefix + name)
                    formats.append(_DTYPES[basename])
                    offsets.append(base + pos)
                    pos += size
                else:
                    return False
            elif kind == 2:  # NAME
                if not walk(detail, f"{prefix}{name}."):
                    return False
            elif kind == 3:  # fixed ARRAY of primitives
                (sub, subdetail), count = detail
                if sub.value != 1 or subdetail[0] not in _SIZES:
                    return False
                size = _SIZES[subdetail[0]]
                align(size)
                names.append(prefix + name)
                formats.append((_DTYPES[subdetail[0]], (count,)))
                offsets.append(base + pos)
                pos += size * count
            else:  # SEQUENCE: variable layout
                return False
        return True

    if typename not in store.fielddefs or not walk(typename, ""):
        return None
    end = base + pos
    if not (end == len(sample) if not cdr else 0 <= len(sample) - end < 4):
        return None
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                      "itemsize": len(sample)})
    const = ((0, 4), *constant) if cdr else tuple(constant)
    return Layout(dtype, len(sample), const, bytes(sample))


def fast_block(layout: Layout, raws: Sequence[bytes | memoryview]) -> np.ndarray | None:
    """A block of messages as a structured array, or None if the block breaks the layout."""
    if any(len(r) != layout.size for r in raws):
        return None
    buf = b"".join(raws)
    mat = np.frombuffer(buf, dtype=np.uint8).reshape(len(raws), layout.size)
    ref = np.frombuffer(layout.sample, dtype=np.uint8)
    for s, e in layout.constant:
        if not np.array_equal(mat[:, s:e], np.broadcast_to(ref[s:e], (len(raws), e - s))):
            return None
    return np.frombuffer(buf, dtype=layout.dtype)


def _get(obj: Any, path: str) -> Any:
    """Attribute or key access along a dotted path (rosbags objects and JSON dicts)."""
    for part in path.split(".") if path else ():
        if isinstance(obj, dict):
            if part not in obj and part == "nanosec" and "nsec" in obj:
                part = "nsec"
            obj = obj[part]
        else:
            obj = getattr(obj, part)
    return obj


class ChannelDecoder:
    """Decodes one channel's payloads, to objects or straight to named numeric columns."""

    def __init__(self, channel: Channel, store: Any) -> None:
        self.channel = channel
        self.store = store
        self.json = channel.encoding == "json"
        self._layout: Layout | bool | None = False  # False: not computed yet
        self.fast_blocks = 0
        self.slow_messages = 0

    def decode(self, raw: bytes | memoryview) -> Any:
        if self.json:
            return json.loads(bytes(raw))
        if self.channel.encoding == "ros1":
            return self.store.deserialize_ros1(raw, self.channel.msgtype)
        if self.channel.encoding == "cdr":
            return self.store.deserialize_cdr(raw, self.channel.msgtype)
        raise ValueError(f"unknown message encoding {self.channel.encoding!r}")

    def resolve(self, sample: Any, targets: set[str], keys: tuple[str, str]) -> str | None:
        """Path to the sub-message of a type in ``targets`` (JSON: holding ``keys``)."""
        if not self.json:
            return find_field(self.store, self.channel.msgtype, targets)
        queue: list[tuple[str, Any]] = [("", sample)]
        while queue:
            prefix, obj = queue.pop(0)
            if isinstance(obj, dict):
                if all(k in obj for k in keys):
                    return prefix.rstrip(".")
                queue.extend((f"{prefix}{k}.", v) for k, v in obj.items())
        return None

    def header_path(self, sample: Any) -> str | None:
        if self.json:
            return "header" if isinstance(sample, dict) and "header" in sample else None
        return find_field(self.store, self.channel.msgtype, {_HEADER})

    def columns(self, raws: Sequence[bytes | memoryview], names: Sequence[str]) -> np.ndarray:
        """(N, len(names)) float64 of the named fields of every message."""
        if not self.json and self._layout is False:
            self._layout = self._checked_layout(raws[0], names)
        if isinstance(self._layout, Layout):
            block = fast_block(self._layout, raws)
            if block is None:  # strings changed (another frame id)? re-derive once per block
                layout = self._checked_layout(raws[0], names)
                block = fast_block(layout, raws) if layout is not None else None
                if block is not None:
                    self._layout = layout
            if block is not None:
                self.fast_blocks += 1
                out = np.empty((len(raws), len(names)), dtype=np.float64)
                for j, name in enumerate(names):
                    out[:, j] = block[name]
                return out
        self.slow_messages += len(raws)
        getter = _getter(names, self.json)
        return np.array([getter(self.decode(r)) for r in raws], dtype=np.float64).reshape(
            len(raws), len(names))

    def _checked_layout(self, sample: bytes | memoryview, names: Sequence[str]) -> Layout | None:
        layout = compute_layout(self.store, self.channel.msgtype, bytes(sample),
                                self.channel.encoding)
        if layout is None or any(n not in (layout.dtype.names or ()) for n in names):
            return None
        block = np.frombuffer(layout.sample, dtype=layout.dtype)
        truth = _getter(names, False)(self.decode(sample))
        fast = tuple(float(block[n][0]) for n in names)
        if not np.array_equal(np.asarray(fast), np.asarray(truth, dtype=np.float64),
                              equal_nan=True):
            return None  # the layout disagrees with rosbags: trust rosbags
        return layout


def _getter(names: Sequence[str], is_json: bool) -> Callable[[Any], tuple[Any, ...]]:
    if not is_json:
        get = operator.attrgetter(*names)
        if len(names) == 1:
            return lambda m: (get(m),)
        return get
    return lambda m: tuple(_get(m, n) for n in names)


def stamp_columns(header: str | None) -> list[str]:
    if header is None:
        return []
    h = f"{header}." if header else ""
    return [f"{h}stamp.sec", f"{h}stamp.nanosec"]


def stamps_ns(cols: np.ndarray) -> np.ndarray:
    """int64 ns from (N, 2) float64 sec, nanosec columns (exact below 2**53 per part)."""
    return cols[:, 0].astype(np.int64) * 1_000_000_000 + cols[:, 1].astype(np.int64)
