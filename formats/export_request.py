"""What an exporter is given and what it reports: one record for every export format.

Each writer is ``write(request: ExportRequest) -> ExportSummary`` and writes
``request.path`` atomically (``lmaps.formats._atomic.atomic_path``); nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.mapping.voxel_map import VoxelMap

__all__ = ["ExportRequest", "ExportSummary", "voxel_to_world"]


@dataclass(frozen=True)
class ExportRequest:
    """path : the output file. map : the map. view : a projection name (``ptm``, ``tfm``,
    ``first``, ``at``, ``as_of``) for single volumes. time_s : the time of ``at``/``as_of``
    (s from ``t0_ns``). frame_times_s : (K,) increasing times (s from ``t0_ns``) of the
    history frames for sequence formats (``as_of`` frames: the map as it stood at each).
    labels : label names to export (default every known label but unknown). transform :
    (4, 4) rigid transform from the map's base frame to the output frame (mm). frame_id :
    the name of the map's frame. t0_ns : the time origin on the recordings' clock (ns).
    clock : the name of that clock. tool : (N,) entry times (s from t0), (N, 3) tip
    positions (mm, base frame) and (N,) label codes of the entries that built the map, when
    the map file holds them, for formats that show the tool. tool_diameter_mm : the tool
    sphere's diameter. command_line, source_sha256, map_command_line : the provenance every
    exported file records (the export's command, the map file's hash, the map's own command)."""

    path: Path
    map: VoxelMap
    view: str = "tfm"
    time_s: float | None = None
    frame_times_s: NDArray[np.float64] | None = None
    labels: tuple[str, ...] = ()
    transform: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    frame_id: str = "base"
    t0_ns: int = 0
    clock: str = "unknown"
    tool_t_s: NDArray[np.float64] | None = None
    tool_mm: NDArray[np.float64] | None = None
    tool_labels: NDArray[np.uint8] | None = None
    tool_diameter_mm: float = 4.5
    command_line: str = ""  # the export's own command line (provenance)
    source_sha256: str = ""  # SHA-256 of the map file exported
    map_command_line: str = ""  # the command line that made the map

    def label_codes(self) -> tuple[int, ...]:
        """The codes of ``labels`` (default: every label but unknown, in table order)."""
        table = self.map.labels
        names = self.labels or table.names[1:]
        return tuple(table.code(n) for n in names)


@dataclass(frozen=True)
class ExportSummary:
    """frames : volumes written (1 for a single view). bytes : size of what was written
    (every file). files : every file written (a .pvd writes one .vti per frame)."""

    frames: int
    bytes: int
    files: tuple[str, ...]
    notes: tuple[str, ...] = ()


def voxel_to_world(request: ExportRequest) -> NDArray[np.float64]:
    """(4, 4) homogeneous matrix from voxel indices (i, j, k) to the output frame's mm: the
    centre of voxel 0 at ``origin + voxel/2`` in the base frame, then ``transform``."""
    g = request.map.grid
    m = np.eye(4)
    m[:3, :3] *= g.voxel_mm
    m[:3, 3] = np.asarray(g.origin_mm) + g.voxel_mm / 2
    return np.asarray(request.transform @ m, dtype=np.float64)
