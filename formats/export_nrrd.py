"""3D Slicer exports: a label volume (``.nrrd``), a segmentation (``.seg.nrrd``) and the
map's history as a volume sequence (``.seq.nrrd``), all gzip-compressed NRRD.

Geometry (every file): ``space: left-posterior-superior``, ``space origin`` the centre of
voxel 0 and ``space directions`` the voxel size along each grid axis, both through
``request.transform`` (:func:`lmaps.formats.export_request.voxel_to_world`): voxel
(i, j, k) lies at ``origin + directions^T (i, j, k)``. The map is in its own frame (the
robot base of a recording, ``lmaps_frame``), not a patient's: without a transform the
base frame's millimetres are written unchanged as Slicer's LPS coordinates (Slicer shows
them as RAS, x and y negated); a registration given as ``--transform`` places the map in a
CT's (LPS) frame. Axis order: NRRD axis 0 (fastest) is the grid's x.

Data: uint8 codes of the map's label table (0 = unknown = background); labels not among
``request.labels`` are written as 0.

Custom fields (``key:=value``, ignored by Slicer): ``lmaps_frame`` (the map's frame),
``lmaps_space`` (what LPS holds here), ``lmaps_transform`` (16 numbers, row-major, map frame
-> output frame, mm), ``lmaps_t0_ns`` and ``lmaps_clock`` (the time origin: absolute time
of second s is ``t0_ns + s * 1e9`` ns on that clock), ``lmaps_labels`` (names by code,
``|``-separated), ``lmaps_view`` / ``lmaps_time_s`` (single volumes), ``lmaps_version``.

``.seg.nrrd``: one segment per exported label present in the volume, as 3D Slicer writes
segmentations (``SegmentN_ID/Name/Color/LabelValue/Layer/Extent``, one shared layer, the
extent the whole grid; read by ``slicerio``).

``.seq.nrrd``: a Slicer volume sequence as Slicer's Sequences module writes it today: 4-D,
``sizes: nx ny nz K``, ``kinds: domain domain domain list``, the frame axis last (axis 3),
``axis 3 index type:=numeric``, ``axis 3 index values:=`` the frame times (s from
``lmaps_t0_ns``), ``labels`` / ``units`` ``time`` / ``s`` on that axis,
``DataNodeClassName:=vtkMRMLLabelMapVolumeNode``. Frames are ``as_of`` projections
(:func:`lmaps.mapping.views.frames_as_of`) streamed into the gzip stream one at a time, so
memory stays one volume whatever the number of frames.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from lmaps.formats._atomic import atomic_path
from lmaps.formats.export_request import ExportRequest, ExportSummary, voxel_to_world
from lmaps.formats.figures import label_colours
from lmaps.mapping.labels import UNKNOWN
from lmaps.mapping.views import frames_as_of, project

__all__ = ["nrrd_geometry", "write_nrrd", "write_seg_nrrd", "write_seq_nrrd"]

SINGLE_LEVEL = 6  # gzip level of single volumes
SEQUENCE_LEVEL = 1  # of sequences: label volumes compress well even at level 1, and much faster
_CHUNK = 1 << 24  # bytes handed to zlib at a time


def _ascii(text: str) -> str:
    """A header value: one ASCII line."""
    return " ".join(str(text).split()).encode("ascii", "replace").decode("ascii")


def _num(x: float) -> str:
    return repr(float(x)) if x != 0 else "0"


def nrrd_geometry(request: ExportRequest) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """((3,) space origin, (3, 3) space directions, row i = axis i's step) in mm."""
    m = voxel_to_world(request)
    return m[:3, 3].copy(), m[:3, :3].T.copy()


def _selected(request: ExportRequest, flat: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """``flat`` with the labels left out of the export set to unknown."""
    lut = np.zeros(len(request.map.labels), dtype=np.uint8)
    codes = list(request.label_codes())
    lut[codes] = codes
    if np.array_equal(lut, np.arange(lut.size)):  # every label kept (the default): no copy
        return flat
    return np.asarray(lut[flat], dtype=np.uint8)


def _custom(request: ExportRequest, single: bool) -> dict[str, str]:
    from lmaps import __version__

    identity = bool(np.allclose(request.transform, np.eye(4)))
    fields = {
        "lmaps_frame": request.frame_id,
        "lmaps_space": (
            f"mm of the map's frame {request.frame_id} unchanged (not a patient LPS frame)"
            if identity
            else f"mm of the output frame of the transform from {request.frame_id}"
        ),
        "lmaps_transform": " ".join(_num(x) for x in np.asarray(request.transform).ravel()),
        "lmaps_t0_ns": str(int(request.t0_ns)),
        "lmaps_clock": request.clock,
        "lmaps_labels": "|".join(request.map.labels.names),
        "lmaps_version": __version__,
        "lmaps_command_line": request.command_line,
        "lmaps_source_sha256": request.source_sha256,
        "lmaps_map_command_line": request.map_command_line,
    }
    if single:
        fields["lmaps_view"] = request.view
        if request.time_s is not None:
            fields["lmaps_time_s"] = repr(float(request.time_s))
    return {k: _ascii(v) for k, v in fields.items()}


def _header(request: ExportRequest, sizes: tuple[int, ...], extra: dict[str, str], single: bool) -> bytes:
    """The NRRD header (text up to and including the blank line) of a uint8 gzip volume
    (3-D) or sequence (4-D, frames last)."""
    origin, directions = nrrd_geometry(request)
    vec = ["(" + ",".join(_num(x) for x in row) + ")" for row in directions]
    lines = [
        "NRRD0004",
        "# Complete NRRD file format specification at:",
        "# http://teem.sourceforge.net/nrrd/format.html",
        "# written by lmaps map export",
        "type: uint8",
        f"dimension: {len(sizes)}",
        "space: left-posterior-superior",
        "sizes: " + " ".join(str(n) for n in sizes),
        "space directions: " + " ".join(vec + ["none"] * (len(sizes) - 3)),
        "kinds: " + " ".join(["domain"] * 3 + ["list"] * (len(sizes) - 3)),
    ]
    if len(sizes) == 4:
        lines += ['labels: "" "" "" "time"', 'units: "" "" "" "s"']
    lines += [
        "encoding: gzip",
        "space origin: (" + ",".join(_num(x) for x in origin) + ")",
    ]
    fields = {**extra, **_custom(request, single)}
    lines += [f"{k}:={v}" for k, v in fields.items()]
    return ("\n".join(lines) + "\n\n").encode("ascii")


def _write_gzip(f: BinaryIO, blocks: Iterable[bytes], level: int) -> int:
    """Write ``blocks`` as one gzip stream; returns the raw bytes written."""
    z = zlib.compressobj(level, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    raw = 0
    for block in blocks:
        view = memoryview(block)
        for lo in range(0, len(view), _CHUNK):
            f.write(z.compress(view[lo : lo + _CHUNK]))
        raw += len(view)
    f.write(z.flush())
    return raw


def _fortran_bytes(request: ExportRequest, flat: NDArray[np.uint8]) -> bytes:
    """A flat (C order over nx, ny, nz) volume as NRRD data: x fastest."""
    return flat.reshape(request.map.grid.shape).tobytes(order="F")


def _single(request: ExportRequest) -> NDArray[np.uint8]:
    return _selected(request, project(request.map.histories(), request.view, request.time_s))


def _lps_note(request: ExportRequest) -> tuple[str, ...]:
    if np.allclose(request.transform, np.eye(4)):
        return (
            f"space: left-posterior-superior holds the map's {request.frame_id!r} frame mm unchanged "
            "(Slicer shows them as RAS, x and y negated); give --transform to register it to a CT",
        )
    return ()


def _write_volume(request: ExportRequest, flat: NDArray[np.uint8], extra: dict[str, str]) -> ExportSummary:
    shape = request.map.grid.shape
    with atomic_path(request.path) as tmp, tmp.open("wb") as f:
        f.write(_header(request, shape, extra, single=True))
        _write_gzip(f, [_fortran_bytes(request, flat)], SINGLE_LEVEL)
    size = Path(request.path).stat().st_size
    return ExportSummary(frames=1, bytes=size, files=(str(request.path),), notes=_lps_note(request))


def write_nrrd(request: ExportRequest) -> ExportSummary:
    """A plain label volume (uint8 codes; names in ``lmaps_labels``) of ``request.view``."""
    return _write_volume(request, _single(request), {})


def _rgb(colour: str) -> str:
    c = colour.lstrip("#")
    return " ".join(f"{int(c[i : i + 2], 16) / 255:.6g}" for i in (0, 2, 4))


def _segment_id(name: str, taken: set[str]) -> str:
    base = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in name) or "segment"
    sid, n = base, 1
    while sid in taken:
        n += 1
        sid = f"{base}_{n}"
    taken.add(sid)
    return sid


def write_seg_nrrd(request: ExportRequest) -> ExportSummary:
    """A 3D Slicer segmentation of ``request.view``: one segment per exported label present
    (its LabelValue the map's label code, layer 0, the label's colour)."""
    flat = _single(request)
    table = request.map.labels
    present = np.bincount(flat, minlength=len(table)) > 0
    colours = label_colours(table)
    nx, ny, nz = request.map.grid.shape
    extent = f"0 {nx - 1} 0 {ny - 1} 0 {nz - 1}"  # a shared layer: every segment on the whole grid
    extra = {
        "Segmentation_MasterRepresentation": "Binary labelmap",
        "Segmentation_ContainedRepresentationNames": "Binary labelmap|",
        "Segmentation_ReferenceImageExtentOffset": "0 0 0",
    }
    taken: set[str] = set()
    index = 0
    absent = []
    for code in request.label_codes():
        name = table.names[code]
        if code == UNKNOWN:
            continue
        if not present[code]:
            absent.append(name)
            continue
        s = f"Segment{index}_"
        extra |= {
            s + "Color": _rgb(colours[code]),
            s + "ColorAutoGenerated": "0",
            s + "Extent": extent,
            s + "ID": _segment_id(name, taken),
            s + "LabelValue": str(code),
            s + "Layer": "0",
            s + "Name": _ascii(name),
            s + "NameAutoGenerated": "0",
            s + "Tags": "Segmentation.Status:inprogress|",
        }
        index += 1
    summary = _write_volume(request, flat, extra)
    notes = summary.notes
    if absent:
        notes += (f"no segment for {', '.join(absent)}: no voxel has that label in this view",)
    return ExportSummary(summary.frames, summary.bytes, summary.files, notes)


def write_seq_nrrd(request: ExportRequest) -> ExportSummary:
    """The map's history as a Slicer volume sequence: one ``as_of`` label volume at each of
    ``request.frame_times_s`` (default: the times of label changes)."""
    from lmaps.mapping.views import change_times

    h = request.map.histories()
    times = change_times(h) if request.frame_times_s is None else np.asarray(request.frame_times_s, dtype=float)
    nx, ny, nz = request.map.grid.shape
    extra = {
        "DataNodeClassName": "vtkMRMLLabelMapVolumeNode",
        "axis 3 index type": "numeric",
        "axis 3 index values": " ".join(repr(float(t)) for t in times),
    }

    def blocks() -> Iterable[bytes]:
        for _, flat in frames_as_of(h, times):
            yield _fortran_bytes(request, _selected(request, flat))

    with atomic_path(request.path) as tmp, tmp.open("wb") as f:
        f.write(_header(request, (nx, ny, nz, int(times.size)), extra, single=False))
        _write_gzip(f, blocks(), SEQUENCE_LEVEL)
    size = Path(request.path).stat().st_size
    frames_note = (
        f"{times.size} as_of frames (the map as it stood at each time, from the entries up to it); "
        f"index values are s from t0 {request.t0_ns} ns ({request.clock} clock)"
    )
    notes = (*_lps_note(request), frames_note)
    return ExportSummary(frames=int(times.size), bytes=size, files=(str(request.path),), notes=notes)
