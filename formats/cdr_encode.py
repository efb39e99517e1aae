"""Vectorised CDR encoding of ROS 2 messages: a block of messages of one layout as one byte matrix.

The writer's inverse of the reader's fast path (:mod:`lmaps.formats.ros_messages`): one sample
message (its strings as in the block, its numbers anything) is encoded by mcap-ros2-support's
serialiser, the reference; :func:`~lmaps.formats.ros_messages.compute_layout` gives the
offsets of its primitive fields in that sample; the block is the sample repeated, one row per
message, with each named field overwritten column-wise through the layout's structured dtype.
The strings, their length prefixes and NULs, the CDR header and every alignment pad are the
sample's bytes, so a block holds exactly what the serialiser writes message by message.

Sequences of one length throughout a block (the transforms of a ``TFMessage``, the bytes of
an audio message) are fixed for the layout: in CDR a sequence of ``k`` elements is, byte for
byte, a ``uint32`` ``k`` followed by the ``k`` elements, which is the layout of the fields
``NAME#count`` (``uint32``) and ``NAME.0`` ... ``NAME.{k-1}`` (messages, strings) or the fixed
array ``NAME`` (primitives). Give the lengths as ``counts={"transforms": 1}`` (dotted paths
for nested fields: ``{"audio.data": 2048}``).

Example::

    enc = MessageEncoder("geometry_msgs/msg/WrenchStamped", ros2_msgdef(...))
    sample = {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "sensor"}}
    rows = enc.block(sample, {**stamp_fields("header.", t_ns), "wrench.force.x": fx}, len(t_ns))
    # rows : (N, size) uint8, rows[i].tobytes() == enc.encode(message i)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lmaps.errors import InputError
from lmaps.formats.ros_messages import Layout, compute_layout

#: A rosbags field list: (name, (node type, detail)) per field.
Fields = list[tuple[str, tuple[Any, Any]]]


def stamp_fields(header: str, t_ns: ArrayLike) -> dict[str, np.ndarray]:
    """The ``builtin_interfaces/Time`` columns of int64 ns times under ``header``
    (``"header."``; ``""`` for a bare Header): whole seconds (floor) and nanoseconds in
    [0, 10^9), as the serialiser gets them from ``t // 10**9`` and ``t % 10**9``."""
    t = np.asarray(t_ns, dtype=np.int64)
    return {f"{header}stamp.sec": t // 1_000_000_000, f"{header}stamp.nanosec": t % 1_000_000_000}


def xyz_fields(prefix: str, a: np.ndarray, names: str = "xyz") -> dict[str, np.ndarray]:
    """Columns ``prefix.x``, ``prefix.y``, ... of an (N, len(names)) array."""
    return {f"{prefix}.{c}": a[:, j] for j, c in enumerate(names)}


class MessageEncoder:
    """CDR encoding of one ROS 2 message type (definition text as in the MCAP schema).

    :meth:`encode` is the reference: mcap-ros2-support's serialiser of one message given as
    nested dicts (the one its ``Writer`` uses); :meth:`block` encodes many messages at once.
    """

    def __init__(self, typename: str, msgdef: str) -> None:
        from mcap_ros2._dynamic import serialize_dynamic
        from rosbags.typesys import get_types_from_msg

        self.typename = typename
        self.encode: Callable[[Any], bytes] = serialize_dynamic(typename, msgdef)[typename]
        self._defs: dict[str, tuple[Any, Fields]] = dict(get_types_from_msg(msgdef, typename))
        self._layouts: dict[tuple[bytes, tuple[tuple[str, int], ...]], Layout] = {}

    def layout(self, sample: Mapping[str, Any], counts: Mapping[str, int] | None = None) -> Layout:
        """The layout of the messages whose strings and sequence lengths are the sample's."""
        raw = self.encode(sample)
        fixed = tuple(sorted((counts or {}).items()))
        key = (raw, fixed)
        if key not in self._layouts:
            defs = dict(self._defs)
            name = _fix_sequences(defs, self.typename, dict(fixed), "")
            layout = compute_layout(SimpleNamespace(fielddefs=defs), name, raw, "cdr")
            if layout is None or layout.size != len(raw):
                raise InputError(f"{self.typename}: no fixed layout for sample {dict(sample)!r}"
                                 f" with sequence lengths {dict(fixed)!r}")
            self._layouts[key] = layout
        return self._layouts[key]

    def block(self, sample: Mapping[str, Any], columns: Mapping[str, ArrayLike], n: int,
              counts: Mapping[str, int] | None = None) -> np.ndarray:
        """(n, size) uint8: row i is message i, the sample with ``columns[name][i]`` in each
        named field (dotted path, as in the layout; (n,) or (n, count) for fixed arrays).
        Integer values outside their field's range are refused (the serialiser refuses them)."""
        layout = self.layout(sample, counts)
        mat = np.empty((n, layout.size), dtype=np.uint8)
        mat[:] = np.frombuffer(layout.sample, dtype=np.uint8)
        rec = mat.view(layout.dtype)[:, 0]
        fields: Mapping[str, Any] = layout.dtype.fields or {}
        for name, values in columns.items():
            if name not in fields:
                raise InputError(f"{self.typename}: no numeric field {name!r} "
                                 f"(fields: {', '.join(fields)})")
            base = fields[name][0].base
            v = np.asarray(values)
            if base.kind in "iu" and v.size:
                info = np.iinfo(base)
                if v.dtype.kind not in "iub" or v.min() < info.min or v.max() > info.max:
                    raise InputError(f"{self.typename}.{name}: values must be integers in "
                                     f"[{info.min}, {info.max}], got {v.min()} .. {v.max()}")
            rec[name] = v
        return mat


def payload_bytes(payloads: np.ndarray | Sequence[bytes]) -> Sequence[bytes]:
    """The messages as byte strings: the rows of an (N, size) uint8 matrix, or the strings."""
    if not isinstance(payloads, np.ndarray):
        return payloads
    size = payloads.shape[1]
    buf = payloads.tobytes()
    return [buf[i:i + size] for i in range(0, len(buf), size)] if size else [b""] * len(payloads)


def _fix_sequences(defs: dict[str, tuple[Any, Fields]], typename: str, counts: dict[str, int],
                   prefix: str) -> str:
    """The name of a copy of ``typename`` (added to ``defs``) whose sequences under ``prefix``
    have the lengths ``counts`` (see the module docstring); ``typename`` if none is fixed."""
    if not any(p.startswith(prefix) for p in counts):
        return typename
    from rosbags.interfaces import Nodetype

    fields: Fields = []
    for fname, (node, detail) in defs[typename][1]:
        path = f"{prefix}{fname}"
        if node.value == Nodetype.NAME:
            fields.append((fname, (node, _fix_sequences(defs, detail, counts, f"{path}."))))
        elif node.value == Nodetype.SEQUENCE and path in counts:
            (sub, subdetail), _bound = detail
            k = counts[path]
            fields.append((f"{fname}#count", (Nodetype.BASE, ("uint32", 0))))
            if sub.value == Nodetype.BASE and subdetail[0] != "string":
                if k:
                    fields.append((fname, (Nodetype.ARRAY, ((sub, subdetail), k))))
            else:
                for i in range(k):
                    elem = (_fix_sequences(defs, subdetail, counts, f"{path}.{i}.")
                            if sub.value == Nodetype.NAME else subdetail)
                    fields.append((f"{fname}.{i}", (sub, elem)))
        else:
            fields.append((fname, (node, detail)))
    name = f"{typename}@{prefix}"
    defs[name] = (defs[typename][0], fields)
    return name
