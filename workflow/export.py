"""The export step: ``lmaps map export MAP -o FILE``: a map (or its history) in a format
other tools read (3D Slicer, ParaView, Foxglove, mesh viewers).

Every format is one writer ``write_X(request: ExportRequest) -> ExportSummary`` named in
:data:`EXPORTERS`; the step checks everything before any writer runs, so a refused export
writes nothing.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from lmaps.errors import InputError

if TYPE_CHECKING:
    from lmaps.formats.export_request import ExportRequest, ExportSummary

__all__ = ["EXPORTERS", "format_of", "writer_for"]

# format (the file suffix without its dot) -> "module:function" of its writer, imported
# only when used (each exporter pulls in its own libraries: pynrrd, vtk-free XML, mcap, ...).
EXPORTERS: dict[str, str] = {
    "seg.nrrd": "lmaps.formats.export_nrrd:write_seg_nrrd",
    "seq.nrrd": "lmaps.formats.export_nrrd:write_seq_nrrd",
    "nrrd": "lmaps.formats.export_nrrd:write_nrrd",
    "vti": "lmaps.formats.export_vtk:write_vti",
    "pvd": "lmaps.formats.export_vtk:write_pvd",
    "ply": "lmaps.formats.export_ply:write_ply",
    "mcap": "lmaps.formats.export_mcap:write_mcap",
}


def _suffixes() -> str:
    return ", ".join("." + k for k in EXPORTERS)


def format_of(path: Path, fmt: str | None = None) -> str:
    """The export format of ``path``: ``fmt`` when given (with or without a leading dot),
    else the longest suffix in :data:`EXPORTERS` that the name ends with (``.seg.nrrd``
    before ``.nrrd``). An unknown one is an InputError listing the known suffixes."""
    if fmt is not None:
        key = fmt.lower().removeprefix(".")
        if key not in EXPORTERS:
            raise InputError(f"--format {fmt}: unknown export format; use one of {_suffixes()}")
        return key
    name = path.name.lower()
    for key in sorted(EXPORTERS, key=len, reverse=True):
        if name.endswith("." + key):
            return key
    raise InputError(f"-o {path}: unknown export suffix; name it one of {_suffixes()} (or give --format)")


def writer_for(fmt: str) -> Callable[[ExportRequest], ExportSummary]:
    """The writer function of a format of :data:`EXPORTERS`, imported by name."""
    module, _, func = EXPORTERS[fmt].partition(":")
    writer: Callable[[ExportRequest], ExportSummary] = getattr(importlib.import_module(module), func)
    return writer
