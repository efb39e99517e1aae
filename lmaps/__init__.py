"""lmaps: maps from tool-based local sensors.

The computational core: pure functions and frozen records on numpy arrays, no file I/O.
File formats live in :mod:`lmaps.formats`, the steps users run (ingest, calibrate, build,
score, the pipeline) in :mod:`lmaps.workflow`, the command line in :mod:`lmaps.cli`.

The map core is re-exported here and loaded on first use, so that ``import lmaps`` (and
``lmaps --help``) stays instant::

    from lmaps import Grid, LabelTable, MapSettings, VoxelMap, project, query
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from lmaps._version import __version__
from lmaps.errors import LmapsError

if TYPE_CHECKING:
    from lmaps.mapping.grid import Grid
    from lmaps.mapping.labels import LabelTable
    from lmaps.mapping.query import query, query_many
    from lmaps.mapping.views import project
    from lmaps.mapping.voxel_map import MapSettings, VoxelMap

_LAZY = {
    "Grid": "lmaps.mapping.grid",
    "LabelTable": "lmaps.mapping.labels",
    "MapSettings": "lmaps.mapping.voxel_map",
    "VoxelMap": "lmaps.mapping.voxel_map",
    "query": "lmaps.mapping.query",
    "query_many": "lmaps.mapping.query",
    "project": "lmaps.mapping.views",
}

__all__ = ["Grid", "LabelTable", "LmapsError", "MapSettings", "VoxelMap", "__version__", "project", "query",
           "query_many"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'lmaps' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
