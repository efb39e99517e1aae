"""PLUS toolkit sequence metafiles (``.igs.mha``, ``.seq.mha``, ``.mha``, ``.mhd``): the tracked
transforms of every frame, read from the header alone.

The header is ``Key = Value`` lines up to ``ElementDataFile``; after it come the images, never
read (however large the file). Per frame ``Seq_FrameNNNN_``: ``XToYTransform`` (16 numbers, a
row-major 4x4 matrix, mm), ``XToYTransformStatus`` (``OK``; anything else, ``INVALID`` or
``MISSING``, is an invalid frame, counted) and ``Timestamp`` (s). ``DimSize``'s last number is
the frame count: a header that ends before its last frame is refused.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats.tracker import ToolTrack, TrackerFile, from_matrices

__all__ = ["is_plus_header", "read_plus"]

_KEY = re.compile(rb"^(\w+)[ \t]*=[ \t]*(.*?)[ \t\r]*$", re.MULTILINE)
_TRANSFORM = re.compile(rb"^Seq_Frame\d+_(\w+?)To(\w+?)Transform[ \t]*=", re.MULTILINE)
_END = b"ElementDataFile"
CHUNK = 1 << 20


def is_plus_header(head: bytes) -> bool:
    """Whether the file's first bytes are a MetaImage header (``ObjectType = Image``, ``NDims``)."""
    return head.lstrip().startswith((b"ObjectType", b"NDims")) and b"=" in head[:64]


def _header(path: Path) -> bytes:
    """The header's bytes, up to and including the ElementDataFile line; the images after it are
    never read."""
    buf = bytearray()
    with path.open("rb") as fh:
        while True:
            chunk = fh.read(CHUNK)
            at = bytes(buf[-len(_END):] + chunk).find(_END) if chunk else -1
            buf += chunk
            if at >= 0:
                end = buf.find(b"\n", buf.find(_END))
                return bytes(buf if end < 0 else buf[:end + 1])
            if not chunk:
                lines = buf.count(b"\n")
                raise FormatError(f"{path}: the header ends at line {lines} without ElementDataFile "
                                  "(truncated, or not a sequence metafile)")


def _field(header: bytes, name: bytes, count: int) -> list[str | None]:
    """Seq_FrameNNNN_<name> of every frame (None where a frame has none)."""
    out: list[str | None] = [None] * count
    for frame, value in re.findall(rb"^Seq_Frame(\d+)_" + name + rb"[ \t]*=[ \t]*(.*?)[ \t\r]*$", header,
                                   re.MULTILINE):
        i = int(frame)
        if i < count:
            out[i] = value.decode("utf-8", "replace")
    return out


def read_plus(path: str | Path) -> TrackerFile:
    """Every tracked transform of a PLUS sequence metafile (see the module)."""
    path = Path(path)
    header = _header(path)
    keys = {k.decode("ascii"): v.decode("utf-8", "replace") for k, v in _KEY.findall(header)
            if not k.startswith(b"Seq_Frame")}
    dims = keys.get("DimSize", "").split()
    try:
        count = int(dims[-1])
    except (IndexError, ValueError):
        raise FormatError(f"{path}: DimSize = {keys.get('DimSize')!r} gives no frame count") from None
    if count < 0:
        raise FormatError(f"{path}: DimSize gives {count} frames")
    frames = [int(f) for f in re.findall(rb"^Seq_Frame(\d+)_", header, re.MULTILINE)]
    last = max(frames, default=-1)
    if last < count - 1:
        raise FormatError(f"{path}: the header ends before its frame count: DimSize says {count} frames, the "
                          f"header has fields up to frame {last if last >= 0 else 'none'} (truncated?)")
    stamps_text = _field(header, b"Timestamp", count)
    missing = [i for i, x in enumerate(stamps_text) if x is None]
    if missing:
        raise FormatError(f"{path}: frame {missing[0]} has no Seq_Frame{missing[0]:04d}_Timestamp")
    try:
        stamps = np.array(stamps_text, dtype=np.float64)
    except ValueError:
        bad = next(i for i, x in enumerate(stamps_text) if not _is_number(x))
        raise InputError(f"{path}: frame {bad}: Timestamp = {stamps_text[bad]!r} is not a number (s)") from None
    t_ns = np.round(stamps * 1e9).astype(np.int64)
    back = np.flatnonzero(np.diff(t_ns) < 0)
    if back.size:
        raise InputError(f"{path}: frame {int(back[0]) + 1}: the timestamp goes backwards "
                         f"({stamps[back[0]]:.6f} s -> {stamps[back[0] + 1]:.6f} s)")
    pairs = sorted({(a.decode(), b.decode()) for a, b in _TRANSFORM.findall(header)})
    froms = Counter(a for a, _ in pairs)
    idx = np.arange(count, dtype=np.int64)
    tools = []
    for src, dst in pairs:
        name = f"{src}To{dst}Transform"
        values = _field(header, name.encode(), count)
        status = [s if s is not None else ("OK" if v is not None else "absent")
                  for s, v in zip(_field(header, (name + "Status").encode(), count), values, strict=True)]
        ok = np.array([s.upper() == "OK" and v is not None for s, v in zip(status, values, strict=True)])
        mats = np.full((count, 16), np.nan)
        if ok.any():
            rows = np.flatnonzero(ok)
            mats[rows] = _matrices([values[i] or "" for i in rows], rows, f"{path}: {name}")
        p, q = from_matrices(mats.reshape(count, 4, 4), f"{path}: {name}", idx)
        dropped = Counter(s for s, v in zip(status, ok, strict=True) if not v)
        tool = src if froms[src] == 1 else f"{src}To{dst}"
        tools.append(ToolTrack(tool, dst, t_ns, p, q, ok, tuple(sorted(dropped.items())),
                               aliases=(name, f"{src}To{dst}")))
    return TrackerFile(path, "plus-mha", tuple(tools))


def _is_number(text: str | None) -> bool:
    try:
        float(text or "")
    except ValueError:
        return False
    return True


def _matrices(texts: list[str], frames: np.ndarray, where: str) -> np.ndarray:
    """Rows of 16 numbers from the frames' texts (one parse of the joined text)."""
    counts = np.array([len(t.split()) for t in texts])
    bad = np.flatnonzero(counts != 16)
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{where}: frame {int(frames[i])}: {counts[i]} numbers, not 16 (a 4x4 matrix)")
    try:
        return np.array(" ".join(texts).split(), dtype=np.float64).reshape(-1, 16)
    except ValueError:
        i = next(k for k, t in enumerate(texts) if not all(_is_number(x) for x in t.split()))
        raise InputError(f"{where}: frame {int(frames[i])}: {texts[i][:60]!r} is not 16 numbers") from None
