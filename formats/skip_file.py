"""Region skipping of a milling plan: ``skip.h5`` (format ``skip``, version 1).

Layout (lengths mm, times s, speeds mm/s)::

    /           attrs: lmaps_format="skip", lmaps_format_version=1, provenance,
                summary (JSON: what ``navigate skip --json`` prints), and the summary as
                plain attributes: segments, skippable_segments, milled_length_mm,
                skipped_length_mm, milling_time_s (the whole plan at the feed speed),
                time_with_skipping_s, time_saved_s, feed_mm_s, rapid_mm_s,
                active_diameter_mm, view
    /segments   start_mm (S, 3), end_mm (S, 3), length_mm (S,) float64, skippable (S,) bool;
                segment i runs from point i to point i + 1 of the plan
    /runs       first (K,), stop (K,) int64: the maximal runs of skippable segments,
                segments [first, stop)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import check_format, open_h5, read_array, read_attr, read_provenance, stamp_format
from lmaps.formats.provenance import Provenance

KIND, VERSION = "skip", 1
_GZ: dict[str, Any] = {"compression": "gzip", "shuffle": True, "track_times": False}

#: the plain root attributes (a number each, ``view`` a string)
SUMMARY_ATTRS = (
    "segments",
    "skippable_segments",
    "milled_length_mm",
    "skipped_length_mm",
    "milling_time_s",
    "time_with_skipping_s",
    "time_saved_s",
    "feed_mm_s",
    "rapid_mm_s",
    "active_diameter_mm",
    "view",
)


@dataclass(frozen=True, eq=False)
class SkipSegments:
    """The arrays of ``/segments`` and ``/runs`` (see the module notes)."""

    start_mm: NDArray[np.float64]
    end_mm: NDArray[np.float64]
    length_mm: NDArray[np.float64]
    skippable: NDArray[np.bool_]
    runs: NDArray[np.int64]  # (K, 2) [first, stop)


def write_skip(
    path: str | Path, s: SkipSegments, attrs: dict[str, Any], summary: dict[str, Any], provenance: Provenance
) -> None:
    """Write a skip file atomically; ``attrs`` holds the :data:`SUMMARY_ATTRS`."""
    missing = [k for k in SUMMARY_ATTRS if k not in attrs]
    if missing:
        raise ValueError(f"skip file attributes missing: {missing}")
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs["summary"] = json.dumps(summary)
        f.attrs.update(length_units="mm", time_units="s")
        for k in SUMMARY_ATTRS:
            f.attrs[k] = attrs[k]
        g = f.create_group("segments", track_order=True)
        for name in ("start_mm", "end_mm", "length_mm", "skippable"):
            data = getattr(s, name)
            g.create_dataset(name, data=data, **(_GZ if data.size else {}))
        r = f.create_group("runs")
        runs = np.asarray(s.runs, dtype=np.int64).reshape(-1, 2)
        r.create_dataset("first", data=runs[:, 0])
        r.create_dataset("stop", data=runs[:, 1])


def read_skip(path: str | Path) -> tuple[SkipSegments, dict[str, Any], Provenance]:
    """The segments, the summary (the ``--json`` document) and the provenance of a skip file."""
    import h5py

    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        for group in ("segments", "runs"):
            if not isinstance(f.get(group), h5py.Group):
                raise FormatError(f"{path}: damaged skip file (no group '/{group}')")
        g, r = f["segments"], f["runs"]
        length = read_array(g, "length_mm", path, "segments", "float", (None,), np.float64)
        n = length.shape[0]
        first = read_array(r, "first", path, "runs", "int", (None,), np.int64)
        seg = SkipSegments(
            start_mm=read_array(g, "start_mm", path, "segments", "float", (n, 3), np.float64),
            end_mm=read_array(g, "end_mm", path, "segments", "float", (n, 3), np.float64),
            length_mm=length,
            skippable=read_array(g, "skippable", path, "segments", "bool", (n,), np.bool_),
            runs=np.stack([first, read_array(r, "stop", path, "runs", "int", first.shape, np.int64)], axis=1),
        )
        summary = read_attr(f, "summary", path, "skip file", "json")
        prov = read_provenance(f, path)
    return seg, summary, prov
