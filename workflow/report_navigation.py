"""The navigation part of a milling recording's report section: power control replayed on the
pipeline's plan (``lmaps navigate replay``), its summary and its timeline figure."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from lmaps.errors import LmapsError
from lmaps.formats.report_doc import sig

if TYPE_CHECKING:
    from pathlib import Path

    from lmaps.formats.report_doc import ReportDoc
    from lmaps.workflow.pipeline_result import MillingRun

__all__ = ["navigation_part"]


def navigation_part(doc: ReportDoc, out: Path, s: MillingRun, t0_ns: int | None) -> None:
    """The summary table and the decision timeline of ``s.navigation`` (nothing without it)."""
    from lmaps.formats._hdf5 import open_h5, read_provenance
    from lmaps.formats.decisions_file import read_decisions
    from lmaps.formats.figure_navigation import decisions_png

    n = s.navigation
    if n is None:
        return
    doc.heading(f"Navigation on {s.name}")
    total = sum(n.states_s.values())
    doc.text(
        "Power control replayed on the recording (lmaps navigate replay): the map built as the recording goes, "
        "a decision at every pose sample against the plan and the map so far. OFF where the swept tool reaches "
        "a risk voxel within the safety margin or leaves the working volume; REDUCED within the warning margin "
        "or over ground unknown to both; FULL otherwise."
    )
    rows = [[state, sig(sec), f"{100 * sec / total:.1f} %" if total > 0 else "–"] for state, sec in n.states_s.items()]
    doc.table(["state", "time (s)", "share"], rows)
    entries = (
        f"{n.risk_entries} risk entries (poses at which the tool sphere began to cover a risk voxel of the final map "
        f"or of the plan), {n.risk_entries_prevented} of them prevented (OFF at the pose before)"
    )
    nearest = "none met" if n.min_risk_distance_mm is None else f"{sig(n.min_risk_distance_mm)} mm"
    doc.bullets(
        [
            f"{n.cutoffs} cut-offs (entries into OFF); {entries}",
            f"smallest risk clearance {nearest} (negative: the tool sphere covered a risk voxel's centre)",
            f"{n.poses} decisions, {n.updates} map updates; time per decision p50 {sig(n.decision_ms['p50'])} ms, "
            f"p99 {sig(n.decision_ms['p99'])} ms; {sig(n.real_time_multiple)}x real time",
            f"decision timeline: {n.output.relative_to(out) if n.output.is_relative_to(out) else n.output}",
        ]
    )
    try:
        d, _ = read_decisions(n.output)
        with open_h5(n.output) as f:
            params = read_provenance(f, n.output).parameters
    except LmapsError as err:
        doc.text(f"The decision timeline could not be read for its figure: {err}")
        return
    origin = int(d.t_ns[0]) if t0_ns is None and d.t_ns.size else (t0_ns or 0)
    axis = "s from the session's first sample" if t0_ns is not None else "s from the first pose"
    t_s = (d.t_ns - origin).astype(np.float64) * 1e-9
    from lmaps.navigation.control import PowerState

    p = decisions_png(
        out / f"fig-{s.name}-navigation.png",
        t_s,
        d.state,
        tuple(x.name for x in sorted(PowerState)),
        d.risk_clearance_mm,
        (d.entry_t_ns - origin).astype(np.float64) * 1e-9,
        d.entry_prevented,
        safety_mm=float(params.get("safety_mm", 2.0)),
        warning_mm=float(params.get("warning_mm", 3.0)),
        xlabel=f"time ({axis})",
        title=f"{s.name}: power control on the plan",
    )
    doc.figure(
        p,
        f"{s.name}: top, the held power state (each bin its most restrictive state); bottom, the risk clearance "
        "(distance from the swept tool sphere to the nearest risk voxel of the map so far or of the plan, the "
        "minimum per bin) with the safety and warning margins, and the risk entries of the final map "
        "(triangles: prevented, crosses: not). A first touch of the dura is found only once it happened: the map "
        "learns of the dura from the contact.",
    )
