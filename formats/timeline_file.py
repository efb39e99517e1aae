"""The classification timeline file: one result per feature vector, with its label table.

Layout (format ``timeline``, version 1)::

    /                 attrs: lmaps_format="timeline", lmaps_format_version, provenance,
                             sensor ("force" | "audio" | "fused")
    /timeline/t_ns    (N,) int64 ns
    /timeline/label   (N,) int16 codes into names   attrs names: JSON list, names[0]="unknown"
    /timeline/score   (N,) float32 (posterior, vote share; NaN where none)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import check_format, open_h5, read_array, read_attr, read_provenance, stamp_format
from lmaps.formats.provenance import Provenance
from lmaps.sensing.timeline import Timeline

KIND = "timeline"
VERSION = 1
SENSORS = ("force", "audio", "fused")


@dataclass(frozen=True)
class TimelineFile:
    """A timeline with the sensor that made it (force, audio or fused) and its provenance."""

    timeline: Timeline
    sensor: str
    provenance: Provenance


def write_timeline(path: str | Path, tl: Timeline, sensor: str, provenance: Provenance) -> None:
    """Write a timeline file atomically."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs["sensor"] = sensor
        g = f.create_group("timeline")
        kw: dict[str, Any] = {"compression": "gzip", "shuffle": True} if len(tl) > 64 else {}
        g.create_dataset("t_ns", data=tl.t_ns, **kw).attrs["units"] = "ns"
        ds = g.create_dataset("label", data=tl.codes, **kw)
        ds.attrs["units"] = "code"
        ds.attrs["names"] = json.dumps(list(tl.names))
        g.attrs["names"] = json.dumps(list(tl.names))
        g.create_dataset("score", data=tl.score, **kw).attrs["units"] = "1"


def read_timeline(path: str | Path) -> TimelineFile:
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        if "timeline" not in f:
            raise FormatError(f"{path}: timeline file without a /timeline group")
        g = f["timeline"]
        names = read_attr(g, "names", path, "timeline", "json")
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise FormatError(f"{path}: timeline attribute 'names' is not a JSON list of label names")
        t_ns = read_array(g, "t_ns", path, "timeline", "int", (None,), np.int64)
        n = t_ns.size
        try:
            tl = Timeline(t_ns, read_array(g, "label", path, "timeline", "int", (n,), np.int16),
                          read_array(g, "score", path, "timeline", "float", (n,), np.float32), tuple(names))
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
        sensor = read_attr(f, "sensor", path, "timeline", "str")
        if sensor not in SENSORS:
            raise FormatError(f"{path}: timeline of an unknown sensor {sensor!r}; expected one of {SENSORS}")
        return TimelineFile(tl, sensor, read_provenance(f, path))
