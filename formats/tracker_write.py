"""Writing tracker files (for synthetic tracked recordings): the NDI CSV export layout and the
PLUS sequence metafile header that :mod:`~lmaps.formats.tracker_ndi` and
:mod:`~lmaps.formats.tracker_plus` read. Tools share one time base; invalid frames are
written as the trackers write them (state ``Missing`` with empty values; status ``INVALID``
with an identity matrix). Quaternions with 6 decimals, millimetres with 4."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats.tracker import ToolTrack

__all__ = ["write_ndi_csv", "write_plus"]


def _same_frames(tools: Sequence[ToolTrack]) -> NDArray[np.int64]:
    if not tools:
        raise InputError("a tracker file needs at least one tool")
    t = tools[0].t_ns
    if any(not np.array_equal(x.t_ns, t) for x in tools[1:]):
        raise InputError("the tools of one tracker file share its frames (one time base)")
    return t


def _fmt(values: NDArray[np.float64], spec: str, valid: NDArray[np.bool_]) -> NDArray[np.str_]:
    return np.where(valid, np.char.mod(spec, np.nan_to_num(values)), "")


def write_ndi_csv(path: str | Path, tools: Sequence[ToolTrack], rate_hz: float) -> Path:
    """An NDI Track style CSV: one block per tool titled by its name (``Port 1: NDI ...``);
    frame numbers are the times at ``rate_hz`` (the reader needs the same ``--rate``)."""
    t = _same_frames(tools)
    frames = np.round((t - t[0]) * (rate_hz / 1e9)).astype(np.int64)
    head = ["Tools"]
    cols: list[NDArray[np.str_]] = [np.full(t.size, str(len(tools)))]
    for tool in tools:
        head += [tool.name, "Frame", "Face", "State", "Q0", "Qx", "Qy", "Qz", "Tx", "Ty", "Tz", "Error", "Markers"]
        v = tool.valid
        q, p = tool.orientation, tool.position
        cols += [np.full(t.size, ""), frames.astype(str), np.full(t.size, "1"), np.where(v, "OK", "Missing")]
        cols += [_fmt(q[:, k], "%.6f", v) for k in (3, 0, 1, 2)]
        cols += [_fmt(p[:, k], "%.4f", v) for k in range(3)]
        cols += [np.where(v, "0.1000", ""), np.where(v, "4", "0")]
    table = np.column_stack(cols)
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(",".join(head) + "\n" + "\n".join(",".join(row) for row in table) + "\n")
    return Path(path)


def write_plus(path: str | Path, tools: Sequence[ToolTrack], t0_s: float = 0.0) -> Path:
    """A PLUS sequence metafile header (no images: DimSize 0 0 N) with each tool's
    ``<name>To<frame_id>Transform`` and status; timestamps ``t0_s`` + t (s, 6 decimals)."""
    t = _same_frames(tools)
    n = t.size
    lines = ["ObjectType = Image", "NDims = 3", "AnatomicalOrientation = RAI", "BinaryData = True",
             "CompressedData = False", f"DimSize = 0 0 {n}", "ElementSpacing = 1 1 1", "Offset = 0 0 0",
             "TransformMatrix = 1 0 0 0 1 0 0 0 1", "ElementType = MET_UCHAR"]
    stamps = np.char.mod("%.6f", t0_s + t / 1e9)
    mats = []
    for tool in tools:
        m = np.tile(np.eye(4), (n, 1, 1))
        v = tool.valid
        m[v, :3, :3] = Rotation.from_quat(tool.orientation[v]).as_matrix()
        m[v, :3, 3] = tool.position[v]
        text = np.char.mod("%.9g", m.reshape(n, 16))
        mats.append((f"{tool.name}To{tool.frame_id}Transform", [" ".join(r) for r in text],
                     np.where(v, "OK", "INVALID")))
    for i in range(n):
        lines.append(f"Seq_Frame{i:04d}_FrameNumber = {i}")
        for name, values, status in mats:
            lines.append(f"Seq_Frame{i:04d}_{name} = {values[i]}")
            lines.append(f"Seq_Frame{i:04d}_{name}Status = {status[i]}")
        lines.append(f"Seq_Frame{i:04d}_Timestamp = {stamps[i]}")
    lines.append("ElementDataFile = LOCAL")
    with atomic_path(Path(path)) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return Path(path)
