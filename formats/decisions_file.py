"""Power-control decisions of a replay: ``decisions.h5`` (format ``decisions``, version 1).

Layout (times int64 ns on the recording's clock, lengths mm)::

    /              attrs: lmaps_format="decisions", lmaps_format_version=1, provenance,
                   summary (JSON: what ``navigate replay --json`` prints), states
                   (JSON list: names by state code), reasons (JSON list: names by reason code)
    /decisions     t_ns (N,), state (N,) uint8, raw_state (N,) uint8, reason (N,) uint8,
                   risk_clearance_mm (N,), boundary_clearance_mm (N,) float64 (inf: none),
                   tip_mm (N, 3), decide_ms (N,)
    /risk_entries  t_ns (K,), pose (K,) int64, prevented (K,) bool
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import check_format, open_h5, stamp_format
from lmaps.formats.provenance import Provenance

KIND, VERSION = "decisions", 1
_GZ: dict[str, Any] = {"compression": "gzip", "shuffle": True, "track_times": False}


@dataclass(frozen=True, eq=False)
class DecisionTimeline:
    """The arrays of ``/decisions`` and ``/risk_entries`` (see the module notes)."""

    t_ns: NDArray[np.int64]
    state: NDArray[np.uint8]
    raw_state: NDArray[np.uint8]
    reason: NDArray[np.uint8]
    risk_clearance_mm: NDArray[np.float64]
    boundary_clearance_mm: NDArray[np.float64]
    tip_mm: NDArray[np.float64]
    decide_ms: NDArray[np.float64]
    entry_t_ns: NDArray[np.int64]
    entry_pose: NDArray[np.int64]
    entry_prevented: NDArray[np.bool_]


_DECISIONS = (
    "t_ns",
    "state",
    "raw_state",
    "reason",
    "risk_clearance_mm",
    "boundary_clearance_mm",
    "tip_mm",
    "decide_ms",
)


def write_decisions(
    path: str | Path,
    d: DecisionTimeline,
    summary: dict[str, Any],
    states: tuple[str, ...],
    reasons: tuple[str, ...],
    provenance: Provenance,
) -> None:
    """Write a decisions file atomically."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs["summary"] = json.dumps(summary)
        f.attrs["states"] = json.dumps(list(states))
        f.attrs["reasons"] = json.dumps(list(reasons))
        f.attrs.update(time_units="ns", length_units="mm")
        g = f.create_group("decisions", track_order=True)
        for name in _DECISIONS:
            g.create_dataset(name, data=getattr(d, name), **_GZ)
        e = f.create_group("risk_entries")
        e.create_dataset("t_ns", data=d.entry_t_ns)
        e.create_dataset("pose", data=d.entry_pose)
        e.create_dataset("prevented", data=d.entry_prevented)


def read_decisions(path: str | Path) -> tuple[DecisionTimeline, dict[str, Any]]:
    """The decision timeline and the summary of a decisions file."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        g, e = f["decisions"], f["risk_entries"]
        arrays = {name: g[name][()] for name in _DECISIONS}
        summary = json.loads(f.attrs["summary"])
        return DecisionTimeline(
            **arrays, entry_t_ns=e["t_ns"][()], entry_pose=e["pose"][()], entry_prevented=e["prevented"][()]
        ), summary
