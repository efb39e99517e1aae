"""ParaView exports: VTK XML ImageData (``.vti``) and a collection (``.pvd``) of one ``.vti``
per history frame, written with numpy and plain XML (VTK is not needed to write them).

Geometry: the image's points are the voxel corners, so each voxel is one VTK cell and the
labels are CELL data. ``Origin`` is the grid's minimum corner (``grid.origin_mm``, then
``request.transform``), ``Spacing`` the voxel size (mm) on each axis, ``WholeExtent``
``0 nx 0 ny 0 nz`` (points), and ``Direction`` the transform's rotation (row-major; VTK
>= 9 reads it). A point of index (i, j, k) lies at ``Origin + Direction @ (spacing * (i, j, k))``.

Cell order: VTK's cells run x fastest, the map's flat order is C order over (nx, ny, nz)
(z fastest), so the volume is written in Fortran order.

Data: the ``label`` cell array (UInt8, codes of the map's label table; labels left out of
``request.labels`` are written as 0 = unknown) is appended raw (``<AppendedData
encoding="raw">``, the ``_`` marker, each block preceded by its byte count as UInt64,
little-endian). Field data (ascii, small): ``label_names`` (string per code),
``label_colors`` (UInt8 RGB per code), ``exported_codes``, ``frame_id``, ``clock``, ``t0_ns``
(Int64, ns), ``view``, ``transform`` (16 Float64, row-major, base frame -> output frame, mm),
``voxel_mm`` and, for a timed view or a history frame, ``TimeValue`` (s from ``t0_ns``,
which VTK's XML readers report as the data's time).

ParaView shows no names from field data, so beside the export a colour-map preset
``<stem>_labels.json`` (categorical: one annotation per code with its name and colour) is
written; import it in the Color Map Editor (Choose Preset > Import).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import NDArray

from lmaps import __version__
from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats.export_request import ExportRequest, ExportSummary
from lmaps.formats.figures import label_colours
from lmaps.mapping.labels import UNKNOWN, LabelTable
from lmaps.mapping.views import change_times, frames_as_of, project

__all__ = [
    "exported_labels",
    "frames_folder",
    "label_rgb",
    "preset_path",
    "rigid_parts",
    "selected_volume",
    "write_pvd",
    "write_vti",
]

_HEADER = np.dtype("<u8")  # the appended blocks' byte counts (header_type="UInt64")


def rigid_parts(transform: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(3, 3) rotation and (3,) translation (mm) of a rigid 4x4 transform; InputError otherwise."""
    m = np.asarray(transform, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise InputError(f"transform must be a finite 4x4 matrix, got shape {m.shape}")
    r = m[:3, :3]
    if (
        not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9)
        or not np.allclose(r.T @ r, np.eye(3), atol=1e-6)
        or np.linalg.det(r) < 0
    ):
        raise InputError("transform is not rigid (rotation and translation only, in mm)")
    return r.copy(), m[:3, 3].copy()


def exported_labels(request: ExportRequest, flat: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """``flat`` with every code not among ``request.label_codes()`` set to unknown (a copy)."""
    keep = np.zeros(len(request.map.labels), dtype=bool)
    keep[list(request.label_codes())] = True
    return np.where(keep[flat], flat, np.uint8(UNKNOWN)).astype(np.uint8)


def selected_volume(request: ExportRequest) -> NDArray[np.uint8]:
    """(nx, ny, nz) label codes of ``request.view`` (at ``request.time_s``), other labels unknown."""
    flat = project(request.map.histories(), request.view, request.time_s)
    return exported_labels(request, flat).reshape(request.map.grid.shape)


def label_rgb(labels: LabelTable) -> NDArray[np.uint8]:
    """(n_labels, 3) uint8 RGB of each code (the colours of the figures and reports)."""
    hexes = label_colours(labels)
    return np.array([[int(h[i : i + 2], 16) for i in (1, 3, 5)] for h in hexes], dtype=np.uint8)


def preset_path(path: Path) -> Path:
    """The ParaView colour-map preset written beside an export: ``<stem>_labels.json``."""
    return path.with_name(f"{_stem(path)}_labels.json")


def _stem(path: Path) -> str:
    return path.name[: -len(path.suffix)] if path.suffix else path.name


def _ascii_numbers(values: Iterable[float | int]) -> str:
    return " ".join(repr(v) if isinstance(v, float) else str(v) for v in values)


def _string_array(name: str, values: Iterable[str]) -> str:
    # VTK's ascii string arrays: each string's bytes as numbers, each followed by 0.
    strings = list(values)
    codes = [b for v in strings for b in (*v.encode("utf-8"), 0)]
    return (
        f'      <Array type="String" Name={quoteattr(name)} NumberOfTuples="{len(strings)}" format="ascii">\n'
        f"        {_ascii_numbers(codes)}\n      </Array>\n"
    )


def _number_array(name: str, vtk_type: str, values: Iterable[float | int], components: int = 1) -> str:
    vals = list(values)
    return (
        f'      <DataArray type="{vtk_type}" Name={quoteattr(name)} NumberOfComponents="{components}" '
        f'NumberOfTuples="{len(vals) // components}" format="ascii">\n'
        f"        {_ascii_numbers(vals)}\n      </DataArray>\n"
    )


def _field_data(request: ExportRequest, time_s: float | None, view: str) -> str:
    table = request.map.labels
    parts = [
        _string_array("label_names", table.names),
        _number_array("label_colors", "UInt8", label_rgb(table).ravel().tolist(), 3),
        _number_array("exported_codes", "UInt8", request.label_codes()),
        _string_array("frame_id", [request.frame_id]),
        _string_array("clock", [request.clock]),
        _number_array("t0_ns", "Int64", [int(request.t0_ns)]),
        _string_array("view", [view]),
        _number_array("transform", "Float64", np.asarray(request.transform, dtype=float).ravel().tolist(), 16),
        _number_array("voxel_mm", "Float64", [float(request.map.grid.voxel_mm)]),
        _string_array("lmaps_provenance", [__version__, request.command_line, request.source_sha256,
                                           request.map_command_line]),
    ]
    if time_s is not None:
        parts.append(_number_array("TimeValue", "Float64", [float(time_s)]))
    return "    <FieldData>\n" + "".join(parts) + "    </FieldData>\n"


def _vti_bytes_header(request: ExportRequest, volume: NDArray[np.uint8], time_s: float | None, view: str) -> str:
    g = request.map.grid
    rot, shift = rigid_parts(request.transform)
    origin = rot @ g.origin + shift
    nx, ny, nz = volume.shape
    extent = f"0 {nx} 0 {ny} 0 {nz}"
    v = repr(float(g.voxel_mm))
    lo, hi = (int(volume.min()), int(volume.max())) if volume.size else (0, 0)
    return (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
        f'  <ImageData WholeExtent="{extent}" Origin="{_ascii_numbers(origin.tolist())}" '
        f'Spacing="{v} {v} {v}" Direction="{_ascii_numbers(rot.ravel().tolist())}">\n'
        + _field_data(request, time_s, view)
        + f'    <Piece Extent="{extent}">\n'
        "      <PointData>\n      </PointData>\n"
        '      <CellData Scalars="label">\n'
        f'        <DataArray type="UInt8" Name="label" format="appended" RangeMin="{lo}" RangeMax="{hi}" offset="0"/>\n'
        "      </CellData>\n"
        "    </Piece>\n"
        "  </ImageData>\n"
        '  <AppendedData encoding="raw">\n   _'
    )


def _write_vti_file(
    out: BinaryIO, request: ExportRequest, volume: NDArray[np.uint8], time_s: float | None, view: str
) -> None:
    out.write(_vti_bytes_header(request, volume, time_s, view).encode("utf-8"))
    out.write(np.array([volume.size], dtype=_HEADER).tobytes())
    out.write(volume.tobytes(order="F"))  # x fastest, as VTK orders cells
    out.write(b"\n  </AppendedData>\n</VTKFile>\n")


def _write_preset(path: Path, labels: LabelTable, codes: tuple[int, ...]) -> Path:
    rgb = label_rgb(labels) / 255.0
    shown = [UNKNOWN, *[c for c in codes if c != UNKNOWN]]
    preset = [
        {
            "Name": f"lmaps labels ({_stem(path).removesuffix('_labels')})",
            "Annotations": [x for c in shown for x in (str(c), labels.names[c])],
            "IndexedColors": [float(x) for c in shown for x in rgb[c]],
            "IndexedOpacities": [0.0 if c == UNKNOWN else 1.0 for c in shown],
            "NanColor": [1.0, 1.0, 1.0],
        }
    ]
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(preset, indent=1) + "\n", encoding="utf-8")
    return path


def _one_vti(path: Path, request: ExportRequest, volume: NDArray[np.uint8], time_s: float | None, view: str) -> int:
    with atomic_path(path) as tmp, tmp.open("wb") as f:
        _write_vti_file(f, request, volume, time_s, view)
    return path.stat().st_size


def write_vti(request: ExportRequest) -> ExportSummary:
    """One label volume (``request.view`` at ``request.time_s``) as ``.vti``, and its preset."""
    rigid_parts(request.transform)  # refuse before writing anything
    volume = selected_volume(request)
    size = _one_vti(request.path, request, volume, request.time_s, request.view)
    preset = _write_preset(preset_path(request.path), request.map.labels, request.label_codes())
    return ExportSummary(
        frames=1,
        bytes=size + preset.stat().st_size,
        files=(str(request.path), str(preset)),
        notes=(f"colour map preset for ParaView: {preset.name} (Color Map Editor > Choose Preset > Import)",),
    )


def frames_folder(path: Path) -> Path:
    """The folder of a ``.pvd``'s frames: ``<stem>/`` beside it (ParaView's own layout)."""
    return path.with_name(_stem(path))


def write_pvd(request: ExportRequest) -> ExportSummary:
    """The map's history as a ParaView collection: ``<stem>/<stem>_<k>.vti`` per ``as_of``
    frame at ``request.frame_times_s`` (default: the times of label changes), each written
    atomically, then the preset and the ``.pvd`` last, whose ``timestep`` is each frame's
    time in s from ``t0_ns``. Frames of an earlier export beyond the new last k are removed."""
    rigid_parts(request.transform)
    h = request.map.histories()
    times = change_times(h) if request.frame_times_s is None else np.asarray(request.frame_times_s, dtype=float)
    if times.size == 0:
        raise InputError(f"{request.path}: the map has no entries, so its history has no frames")
    if not np.all(np.isfinite(times)):
        raise InputError("frame times must be finite seconds")
    folder = frames_folder(request.path)
    if not request.path.parent.is_dir():
        raise FormatError(f"{request.path}: folder {request.path.parent} does not exist")
    if folder.exists() and not folder.is_dir():
        raise FormatError(f"{request.path}: {folder} (the frames' folder) is a file; remove it or choose another name")
    folder.mkdir(exist_ok=True)
    stem = _stem(request.path)
    shape = request.map.grid.shape
    files: list[str] = []
    entries: list[str] = []
    total = 0
    for k, (t, flat) in enumerate(frames_as_of(h, times)):
        frame = folder / f"{stem}_{k}.vti"
        volume = exported_labels(request, flat).reshape(shape)
        total += _one_vti(frame, request, volume, t, "as_of")
        files.append(str(frame))
        rel = f"{folder.name}/{frame.name}"
        entries.append(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(rel)}/>\n')
    preset = _write_preset(preset_path(request.path), request.map.labels, request.label_codes())
    pvd = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
        "  <Collection>\n" + "".join(entries) + "  </Collection>\n</VTKFile>\n"
    )
    with atomic_path(request.path) as tmp:
        tmp.write_text(pvd, encoding="utf-8")
    _remove_stale_frames(folder, stem, len(entries))
    files += [str(preset), str(request.path)]
    total += preset.stat().st_size + request.path.stat().st_size
    return ExportSummary(
        frames=len(entries),
        bytes=total,
        files=tuple(files),
        notes=(
            f"{len(entries)} frames in {folder}/; timestep = s from the time origin (t0_ns {request.t0_ns})",
            f"colour map preset for ParaView: {preset.name} (Color Map Editor > Choose Preset > Import)",
        ),
    )


def _remove_stale_frames(folder: Path, stem: str, n: int) -> None:
    pattern = re.compile(re.escape(stem) + r"_(\d+)\.vti")
    for p in folder.iterdir():
        m = pattern.fullmatch(p.name)
        if m and int(m.group(1)) >= n and p.is_file():
            p.unlink()
