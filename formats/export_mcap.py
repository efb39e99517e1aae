"""Foxglove replay of a map's history: one MCAP file (protobuf ``foxglove.*`` schemas).

What the file holds (times on the recordings' clock: ``log_time = publish_time =
t0_ns + t`` in ns, ``t`` the history's seconds; every message's own ``timestamp`` is the same):

- ``/lmaps/map`` ``foxglove.VoxelGrid``, one per history frame: the map *as of* the frame's
  time (:func:`lmaps.mapping.views.frames_as_of`: the entries up to t only, so the replay
  grows with the tool). Each grid is cropped to the box of the voxels known by then (the
  box only grows); its ``pose`` is that box's lower corner in the output frame. Cells are
  5 bytes: ``red, green, blue, alpha`` (uint8, the label colours of the report figures;
  alpha 0 for unknown voxels and for labels not exported, ``EMPTY_ALPHA`` for empty
  space so the milled cavity stays see-through) and ``label`` (uint8, the label code, 0
  where unknown or not exported). Z-Y-X order as the schema asks: columns along x, rows
  along y, slices along z.
- ``/tf`` ``foxglove.FrameTransform`` ``frame_id -> tool`` at each entry of the tool
  timeline (the tip positions that built the map), identity rotation.
- ``/lmaps/tool`` ``foxglove.SceneUpdate``: a sphere of the tool's diameter in the ``tool``
  frame (frame-locked), at the first entry and at every map frame.
- ``/lmaps/label`` JSON (``jsonschema`` ``lmaps.Label``): ``{"timestamp": {"sec", "nsec"},
  "code": int, "label": str}`` per entry, so the Plot panel plots ``.code`` and the State
  Transitions panel shows ``.label``.
- a metadata record ``lmaps``: version, the map's provenance command line, t0_ns, clock,
  frame, units, the label names and colours.

Lengths are **metres** (Foxglove's and ROS's unit: the map overlays other recordings' TF
trees); the map's mm are divided by 1000. Chunked MCAP, zstd-compressed: a frame is mostly
repeated cells (the one-hour benchmark: 3601 grids of up to 10 MB in about 112 MB).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps import __version__
from lmaps.errors import InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats.export_request import ExportRequest, ExportSummary
from lmaps.formats.figures import label_colours
from lmaps.mapping.histories import Histories
from lmaps.mapping.labels import EMPTY, UNKNOWN
from lmaps.mapping.views import change_times, frames_as_of

__all__ = ["CELL_FIELDS", "EMPTY_ALPHA", "TOOL_FRAME", "TOPICS", "write_mcap"]

TOPICS = {"map": "/lmaps/map", "tf": "/tf", "tool": "/lmaps/tool", "label": "/lmaps/label"}
TOOL_FRAME = "tool"
#: (name, byte offset) of the uint8 fields of each 5-byte cell.
CELL_FIELDS = (("red", 0), ("green", 1), ("blue", 2), ("alpha", 3), ("label", 4))
EMPTY_ALPHA = 40  # of 255: empty space drawn faint, occupied labels opaque
_M_PER_MM = 1e-3
_CHUNK_BYTES = 4 << 20
_CELL = np.dtype([("rgba", "<u4"), ("label", "u1")])  # packed: 5 bytes, CELL_FIELDS order
_LABEL_SCHEMA = {
    "title": "lmaps.Label",
    "description": "The classifier label of one entry of the tool timeline",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "code": {"type": "integer", "description": "label code in the map's label table"},
        "label": {"type": "string", "description": "label name"},
    },
}


def _palette(request: ExportRequest) -> tuple[NDArray[np.uint32], NDArray[np.uint8], list[str]]:
    """Per label code: packed little-endian RGBA (uint32), the code written (0 where not
    exported), and the colours as hex."""
    table = request.map.labels
    colours = label_colours(table)
    rgba = np.zeros((256, 4), dtype=np.uint8)
    code = np.zeros(256, dtype=np.uint8)
    for c in request.label_codes():
        if c == UNKNOWN:
            continue
        hx = colours[c].lstrip("#")
        rgba[c, :3] = [int(hx[i : i + 2], 16) for i in (0, 2, 4)]
        rgba[c, 3] = EMPTY_ALPHA if c == EMPTY else 255
        code[c] = c
    packed = np.ascontiguousarray(rgba).view("<u4").ravel()
    return packed, code, colours


def _known_boxes(h: Histories, shape: tuple[int, int, int], times: NDArray[np.float64]) -> NDArray[np.int64]:
    """(K, 2, 3) [lower, upper) voxel index box of the voxels known at each time (a run
    begun by then, as ``frames_as_of``); lower = upper = 0 where none is known."""
    first = h.first_of_voxel()
    t_known = h.t_first[first]
    order = np.argsort(t_known, kind="stable")
    idx = np.stack(np.unravel_index(h.voxel[first][order], shape), axis=-1).astype(np.int64)
    boxes = np.zeros((times.size, 2, 3), dtype=np.int64)
    if idx.size == 0:
        return boxes
    lo = np.minimum.accumulate(idx, axis=0)
    hi = np.maximum.accumulate(idx, axis=0) + 1
    n = np.searchsorted(t_known[order], times, side="right")
    some = n > 0
    boxes[some, 0] = lo[n[some] - 1]
    boxes[some, 1] = hi[n[some] - 1]
    return boxes


def _frame_times(request: ExportRequest, h: Histories) -> NDArray[np.float64]:
    times = request.frame_times_s
    t = change_times(h) if times is None else np.asarray(times, dtype=np.float64).ravel()
    if not np.all(np.isfinite(t)):
        raise InputError("mcap export: frame times must be finite seconds")
    if t.size and np.any(np.diff(t) < 0):
        raise InputError("mcap export: frame times must be increasing")
    return t


def _ns(request: ExportRequest, t_s: NDArray[np.float64]) -> NDArray[np.int64]:
    ns = request.t0_ns + np.rint(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)
    if ns.size and int(ns.min()) < 0:
        raise InputError(
            f"mcap export: a time {float(t_s.min())} s before the clock's zero (t0_ns {request.t0_ns}); "
            "MCAP log times are unsigned"
        )
    return ns


class _Out:
    """The MCAP writer with the channels of this export (protobuf schemas registered with
    mcap_protobuf's descriptor sets)."""

    def __init__(self, stream: Any) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from foxglove_schemas_protobuf.VoxelGrid_pb2 import VoxelGrid
        from mcap.writer import CompressionType, Writer
        from mcap_protobuf.schema import register_schema

        self.w = Writer(stream, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
        self.w.start(profile="", library=f"lmaps {__version__}")
        self.channel: dict[str, int] = {}
        for key, cls in (("map", VoxelGrid), ("tf", FrameTransform), ("tool", SceneUpdate)):
            sid = register_schema(self.w, cls)
            self.channel[key] = self.w.register_channel(TOPICS[key], "protobuf", sid)
        sid = self.w.register_schema("lmaps.Label", "jsonschema", json.dumps(_LABEL_SCHEMA).encode())
        self.channel["label"] = self.w.register_channel(TOPICS["label"], "json", sid)
        self.counts = dict.fromkeys(self.channel, 0)

    def add(self, key: str, ns: int, data: bytes) -> None:
        self.w.add_message(self.channel[key], ns, data, ns, sequence=self.counts[key])
        self.counts[key] += 1


def _stamp(msg: Any, ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(ns, 1_000_000_000)


def _rigid(transform: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(R (3, 3), t (3,) mm, quaternion x y z w) of the request's 4x4 transform."""
    from lmaps.transforms import matrices_to_poses

    m = np.asarray(transform, dtype=np.float64).reshape(4, 4)
    p, q = matrices_to_poses(m[None])
    return m[:3, :3], p[0], q[0]


class _GridFrames:
    """Builds each frame's VoxelGrid bytes with numpy (no loop over voxels)."""

    def __init__(self, request: ExportRequest) -> None:
        from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
        from foxglove_schemas_protobuf.VoxelGrid_pb2 import VoxelGrid

        g = request.map.grid
        self.shape = g.shape
        self.rgba, self.code, self.colours = _palette(request)
        self.rot, self.trans, quat = _rigid(request.transform)
        self.origin = g.origin
        self.voxel = g.voxel_mm
        self.msg = VoxelGrid(frame_id=request.frame_id)
        o = self.msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in quat)
        c = self.msg.cell_size
        c.x = c.y = c.z = g.voxel_mm * _M_PER_MM
        self.msg.cell_stride = _CELL.itemsize
        for name, offset in CELL_FIELDS:
            self.msg.fields.add(name=name, offset=offset, type=PackedElementField.UINT8)
        self.largest = 0

    def encode(self, flat: NDArray[np.uint8], box: NDArray[np.int64], ns: int) -> bytes:
        lo, hi = box[0], box[1]
        if np.any(hi <= lo):  # nothing known yet: one transparent unknown cell at the corner
            lo, hi = np.zeros(3, dtype=np.int64), np.ones(3, dtype=np.int64)
        vol = flat.reshape(self.shape)[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        zyx = np.ascontiguousarray(vol.transpose(2, 1, 0)).ravel()
        cells = np.empty(zyx.size, dtype=_CELL)
        cells["rgba"] = self.rgba[zyx]
        cells["label"] = self.code[zyx]
        nx, ny = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        # A fresh message per frame: protobuf (upb) keeps a reassigned bytes field's old value
        # in the message's arena until the message dies, so reusing one grows by every frame.
        m = type(self.msg)()
        m.CopyFrom(self.msg)
        _stamp(m, ns)
        corner = self.rot @ (self.origin + lo * self.voxel) + self.trans
        p = m.pose.position
        p.x, p.y, p.z = (float(v) * _M_PER_MM for v in corner)
        m.column_count, m.row_count = nx, ny
        m.row_stride = nx * _CELL.itemsize
        m.slice_stride = nx * ny * _CELL.itemsize
        m.data = cells.tobytes()
        self.largest = max(self.largest, cells.nbytes)
        out: bytes = m.SerializeToString()
        return out


def _tool_update(request: ExportRequest, ns: int) -> bytes:
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    upd = SceneUpdate()
    ent = upd.entities.add(id="tool", frame_id=TOOL_FRAME, frame_locked=True)
    _stamp(ent, ns)
    s = ent.spheres.add()
    s.pose.orientation.w = 1.0
    s.size.x = s.size.y = s.size.z = request.tool_diameter_mm * _M_PER_MM
    s.color.r, s.color.g, s.color.b, s.color.a = 0.75, 0.75, 0.78, 0.6
    ent.metadata.add(key="diameter_mm", value=f"{request.tool_diameter_mm:g}")
    out: bytes = upd.SerializeToString()
    return out


class _ToolEntries:
    """The tool timeline's /tf, /lmaps/label messages, written in time order up to a time."""

    def __init__(self, request: ExportRequest, out: _Out) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

        self.out = out
        self.request = request
        t = request.tool_t_s
        if t is None or request.tool_mm is None:
            self.ns = np.zeros(0, dtype=np.int64)
            self.pos_m = np.zeros((0, 3))
        else:
            t = np.asarray(t, dtype=np.float64).ravel()
            p = np.asarray(request.tool_mm, dtype=np.float64).reshape(-1, 3)
            if p.shape[0] != t.size:
                raise InputError(f"mcap export: {t.size} tool times but {p.shape[0]} tool positions")
            rot, trans, _ = _rigid(request.transform)
            self.ns = _ns(request, t)
            self.pos_m = (p @ rot.T + trans) * _M_PER_MM
        labels = request.tool_labels
        table = request.map.labels
        self.codes = None if labels is None else table.check_codes(np.ravel(labels), "tool labels").astype(np.int64)
        if self.codes is not None and self.codes.size != self.ns.size:
            raise InputError(f"mcap export: {self.codes.size} tool labels for {self.ns.size} tool entries")
        self.label_json = [(c, json.dumps(n)) for c, n in enumerate(table.names)]
        self.msg = FrameTransform(parent_frame_id=request.frame_id, child_frame_id=TOOL_FRAME)
        self.msg.rotation.w = 1.0
        self.done = 0

    def until(self, ns: int | None) -> None:
        """Write the entries with log time <= ns (all remaining for None)."""
        stop = self.ns.size if ns is None else int(np.searchsorted(self.ns, ns, side="right"))
        if stop <= self.done:
            return
        if self.done == 0:
            self.out.add("tool", int(self.ns[0]), _tool_update(self.request, int(self.ns[0])))
        m, tr, add = self.msg, self.msg.translation, self.out.add
        codes = self.codes
        for i in range(self.done, stop):  # one message per entry: the timeline, not voxels
            t = int(self.ns[i])
            sec, nsec = divmod(t, 1_000_000_000)
            m.timestamp.seconds, m.timestamp.nanos = sec, nsec
            tr.x, tr.y, tr.z = self.pos_m[i].tolist()
            add("tf", t, m.SerializeToString())
            if codes is not None:
                c, name = self.label_json[codes[i]]
                add("label", t, f'{{"timestamp":{{"sec":{sec},"nsec":{nsec}}},"code":{c},"label":{name}}}'.encode())
        self.done = stop


def _metadata(request: ExportRequest, colours: list[str], frames: int) -> dict[str, str]:
    command = request.map_command_line
    g = request.map.grid
    return {
        "lmaps_version": __version__,
        "map_command_line": command,
        "command_line": request.command_line,
        "source_sha256": request.source_sha256,
        "t0_ns": str(int(request.t0_ns)),
        "clock": request.clock,
        "frame_id": request.frame_id,
        "tool_frame": TOOL_FRAME,
        "length_unit": "m",
        "view": "as_of",
        "frames": str(frames),
        "voxel_mm": f"{g.voxel_mm:g}",
        "grid_shape": json.dumps(list(g.shape)),
        "origin_mm": json.dumps(list(g.origin_mm)),
        "transform": json.dumps(np.asarray(request.transform, dtype=float).reshape(4, 4).tolist()),
        "labels": json.dumps(list(request.map.labels.names)),
        "colours": json.dumps(colours),
        "exported_labels": json.dumps([request.map.labels.names[c] for c in request.label_codes()]),
        "tool_diameter_mm": f"{request.tool_diameter_mm:g}",
    }


def write_mcap(request: ExportRequest) -> ExportSummary:
    """Write the map's history as a Foxglove MCAP replay at ``request.path`` (atomically).

    Frames at ``request.frame_times_s`` (s from ``t0_ns``; default the times of label
    changes); the tool and label topics when the request holds the tool timeline."""
    path = Path(request.path)
    h = request.map.histories()
    times = _frame_times(request, h)
    frame_ns = _ns(request, times)
    boxes = _known_boxes(h, request.map.grid.shape, times)
    grids = _GridFrames(request)
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        out = _Out(fh)
        out.w.add_metadata("lmaps", _metadata(request, grids.colours, int(times.size)))
        tool = _ToolEntries(request, out)
        for k, (_, flat) in enumerate(frames_as_of(h, times)):
            ns = int(frame_ns[k])
            tool.until(ns)
            out.add("map", ns, grids.encode(flat, boxes[k], ns))
            if tool.done:
                out.add("tool", ns, _tool_update(request, ns))
        tool.until(None)
        out.w.finish()  # type: ignore[no-untyped-call]
    size = path.stat().st_size
    notes = [
        f"{times.size} VoxelGrid frames (as_of), largest {grids.largest / 2**20:.1f} MB before compression; "
        f"{size / 2**20:.1f} MB written (zstd chunks)",
        "lengths in metres (Foxglove's unit)",
    ]
    if tool.ns.size == 0:
        notes.append("the map holds no tool timeline: no /tf, /lmaps/tool or /lmaps/label")
    elif tool.codes is None:
        notes.append("the tool timeline has no labels: no /lmaps/label")
    return ExportSummary(frames=int(times.size), bytes=size, files=(str(path),), notes=tuple(notes))
