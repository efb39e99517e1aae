"""The text of the experiment report: summary, notes and the differences from the paper,
computed from our numbers and the paper's."""

from __future__ import annotations

import itertools
from dataclasses import asdict
from typing import Any

import numpy as np

from lmaps.mapping.voxel_map import LEVEL_TITLES, LEVELS
from lmaps.simulation.experiment import CaseResult, Check, PaperSetup
from lmaps.simulation.paper_tables import paper_value


def _row(rows: list[dict[str, Any]], path: str, expl: str, level: str, view: str) -> dict[str, Any]:
    return next(
        r for r in rows if (r["path"], r["exploration"], r["level"], r["view"]) == (path, expl, level, view)
    )


def _order(values: dict[str, float]) -> str:
    """Levels from most to fewest correct entries; equal values (within 0.5) share a place."""
    ranked = sorted(values, key=lambda k: -values[k])
    out = LEVEL_TITLES[ranked[0]]
    for prev, k in itertools.pairwise(ranked):
        out += (" = " if abs(values[prev] - values[k]) < 0.5 else " > ") + LEVEL_TITLES[k]
    return out


def differences(rows: list[dict[str, Any]], setup: PaperSetup) -> list[str]:
    out = []
    for path in ("brownian", "raster"):
        for expl in ("partial", "complete"):
            ours_k = _row(rows, path, expl, "none", "ptm")
            known = ours_k["correct"] + ours_k["incorrect"]
            pk = sum(paper_value(path, expl, "ptm", "none"))
            out.append(
                f"{path} {expl}: we count {known:.0f} known voxels at Opt – (paper {pk}); "
                f"{ours_k['contacts']:.0f} contacts in {ours_k['steps']:.0f} steps."
            )
            for view in ("ptm", "tfm"):
                ours = {lv: float(_row(rows, path, expl, lv, view)["correct"]) for lv in LEVELS}
                paper = {lv: float(paper_value(path, expl, view, lv)[0]) for lv in LEVELS}
                if _order(ours) != _order(paper):
                    out.append(
                        f"{path} {expl} {view.upper()}: levels by correct entries are {_order(ours)} here, "
                        f"{_order(paper)} in the paper."
                    )
    out += [
        "Known voxels differ wherever the paper's path details are unknown: how far a path travels in air before "
        "its 200th contact sets how much empty space is mapped. Our Brownian walk starts at the top centre and "
        "reaches bone after a few hundred steps, so its partial maps are smaller than the paper's example run.",
        f"Contacts to remove the block depend on the sampling of the path: raster samples {setup.raster_step_mm} mm "
        f"apart and layers {setup.raster_layer_step_mm} mm apart, Brownian steps of {setup.brownian_step_mm} mm "
        "RMS; the paper reports about 2,000 without saying how it sampled (see the sensitivity table).",
        "The paper's raster counts are whole multiples of 1,600 (one 40 x 40 layer), as ours are for a path "
        "aligned with the grid: the errors of the naive shape are whole layers smeared by the dominant label.",
        "With Brownian paths Opt 1+2 is not the best PTM after complete exploration, here as in the paper "
        "(56,402 for Opt 2 against 54,978): the enlarged active shape smears the dominant bone label into "
        "dura that Opt 2 then keeps from being corrected.",
    ]
    return out


def build_report(
    setup: PaperSetup,
    results: list[CaseResult],
    rows: list[dict[str, Any]],
    checks: list[Check],
    sens: list[dict[str, Any]],
    seconds: dict[str, float],
    provenance: str,
    beyond: list[Check] | None = None,
) -> dict[str, Any]:
    failed = [c for c in checks if not c.holds]
    brown = [r for r in results if r.path == "brownian"]
    seeds = len({r.seed for r in brown})
    summary = (
        f"The paper's simulation experiment on a {setup.block_mm[0]:g} x {setup.block_mm[1]:g} x "
        f"{setup.block_mm[2]:g} mm block at {setup.voxel_mm:g} mm: raster (horizontal-parallel) once, Brownian "
        f"over {seeds} seeds (mean ± sd), partial ({setup.contacts} contacts) and complete exploration, four "
        "optimisation levels (Opt –: none; Opt 1: directional active shape; Opt 2: no refill after empty; "
        "Opt 1+2: both), and beyond the paper (issue 17) Opt 1+2+3 (the cut's reading) and Votes (each voxel's "
        "majority reading before its cut). PTM: the pre-terminal "
        "last-known map, scored against the initial environment; TFM: "
        "the terminal fate map, scored against the final one; each counted as correct / incorrect known "
        f"voxels. {len(checks) - len(failed)} of {len(checks)} checks of the paper's conclusions hold"
        + (f"; not holding: {'; '.join(c.claim for c in failed)}." if failed else ".")
        + f" The experiment took {seconds['experiment']:.1f} s, the sensitivity study {seconds['sensitivity']:.1f} s"
        f" and the figures {seconds['figures']:.1f} s on this machine."
    )
    contacts = {
        (p, e): np.mean([r.contacts for r in results if r.path == p and r.exploration == e])
        for p in ("brownian", "raster")
        for e in ("partial", "complete")
    }
    runs_note = (
        "; ".join(
            f"{p} {e}: {v:.0f} contacts" + (" (mean)" if p == "brownian" else "")
            for (p, e), v in contacts.items()
        )
        + ". Every run stopped by its rule: "
        + ", ".join(sorted({r.stopped for r in results}))
        + "."
    )
    return {
        "title": "lmaps: the paper's simulation experiment (Tables 3 and 4)",
        "summary": summary,
        "rows": rows,
        "checks": [asdict(c) for c in checks],
        "beyond": [asdict(c) for c in beyond or []],
        "differences": differences(rows, setup),
        "sensitivity": sens,
        "sensitivity_note": (
            "Each line changes one choice and re-runs every case (Brownian over fewer seeds); cells are "
            "correct / incorrect. The last column lists the conclusions that then fail."
        ),
        "case_notes": {
            "brownian": f"Ours: mean ± sd over {seeds} seeds; paper: one example run for partial exploration.",
            "raster": "Ours: one run (the raster is deterministic).",
        },
        "setup": setup.as_dict(),
        "runs_note": runs_note,
        "provenance": provenance,
    }
