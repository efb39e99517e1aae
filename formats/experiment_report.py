"""The report of `lmaps experiment paper`: results.json, report.md and a self-contained
report.html (figures inlined), with the tables in the paper's layout."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lmaps.formats._atomic import atomic_path
from lmaps.formats.report_doc import Cell, ReportDoc
from lmaps.simulation.experiment import BEYOND, COLUMN_TITLES, COLUMNS

LEVEL_HEAD = tuple(COLUMN_TITLES[c] for c in COLUMNS)
ROWS = (
    ("ptm", "partial", "PTM (partial)"),
    ("tfm", "partial", "TFM (partial)"),
    ("ptm", "complete", "PTM (complete)"),
    ("tfm", "complete", "TFM (complete)"),
)
TITLES = {
    "brownian": "Table 3: map building with Brownian motion",
    "raster": "Table 4: map building with horizontal-parallel motion",
}


def _find(rows: Sequence[dict[str, Any]], path: str, expl: str, level: str, view: str) -> dict[str, Any] | None:
    for r in rows:
        if (r["path"], r["exploration"], r["level"], r["view"]) == (path, expl, level, view):
            return r
    return None


def _ours(r: dict[str, Any]) -> Cell:
    """Our correct / incorrect voxels; the spread (sd over the seeds) smaller, under them."""
    text = f"{r['correct']:.0f} / {r['incorrect']:.0f}"
    if "correct_sd" in r:
        return Cell(text, f"± {r['correct_sd']:.0f} / ± {r['incorrect_sd']:.0f} (sd)")
    return Cell(text)


TABLE_HEAD = ("view (exploration)", "source", *LEVEL_HEAD)


def table_rows(rows: Sequence[dict[str, Any]], path: str) -> list[list[object]]:
    """Two lines per view and exploration: ours (mean, the spread under it) and the paper's,
    each cell correct / incorrect voxels, one column per optimisation level."""
    out: list[list[object]] = []
    for view, expl, label in ROWS:
        found = [_find(rows, path, expl, level, view) for level in COLUMNS]
        ours: list[object] = [label, "ours"]
        paper: list[object] = ["", "paper"]
        for r in found:
            ours.append("–" if r is None else _ours(r))
            if r is None or r["paper_correct"] is None:  # a method beyond the paper has no paper value
                paper.append("–")
            else:
                paper.append(f"{r['paper_correct']} / {r['paper_incorrect']}")
        out += [ours, paper]
    return out


_SENSITIVITY_HEAD = (
    "parameter",
    "value",
    "raster partial PTM Opt 2 (correct / incorrect)",
    "raster compl. TFM Opt – (correct / incorrect)",
    "raster compl. TFM Opt 1 (correct / incorrect)",
    "raster compl. TFM Opt 1+2 (correct / incorrect)",
    "Brownian partial TFM Opt 1+2 (correct / incorrect)",
    "Brownian compl. PTM Opt 2 (correct / incorrect)",
    "contacts to remove the block: raster / Brownian",
    "conclusions not holding",
)
_SENSITIVITY_KEYS = (
    "raster_partial_ptm_opt2",
    "raster_complete_tfm_none",
    "raster_complete_tfm_opt1",
    "raster_complete_tfm_opt12",
    "brownian_partial_tfm_opt12",
    "brownian_complete_ptm_opt2",
)


def write_report(out: Path, report: dict[str, Any], figures: Sequence[tuple[str, Path]]) -> tuple[Path, Path, Path]:
    """Write results.json (the rows), report.md and report.html into ``out``."""
    rows = report["rows"]
    with atomic_path(out / "results.json") as tmp:
        tmp.write_text(json.dumps(rows, indent=2) + "\n")
    doc = ReportDoc(report["title"])
    doc.heading("Summary")
    doc.text(report["summary"])
    for path in ("brownian", "raster"):
        doc.heading(TITLES[path])
        doc.text(report["case_notes"].get(path, "") + " Each cell: correct / incorrect voxels of the view.")
        doc.table(TABLE_HEAD, table_rows(rows, path))
    doc.heading("The paper's conclusions, checked")
    doc.table(
        ["holds", "claim", "ours"], [["yes" if c["holds"] else "NO", c["claim"], c["detail"]] for c in report["checks"]]
    )
    if report.get("beyond"):
        doc.heading("Beyond the paper (issue 17): the new methods against Opt 1+2")
        doc.text("Opt 1+2+3: Opt 1+2 with the cut's reading; Votes: each voxel's majority reading among the entries "
                 "whose active shape covered it before its cut, its TFM Opt 1+2's (docs/maps-beyond-the-paper.md). "
                 "The target: more correct and fewer incorrect PTM voxels in every cell, TFM correct voxels not fewer.")
        doc.table(["holds", "claim", "ours"],
                  [["yes" if c["holds"] else "NO", c["claim"], c["detail"]] for c in report["beyond"]])
    doc.heading("Where we differ, and why")
    doc.bullets(report["differences"])
    doc.heading("Sensitivity to the choices the paper leaves open")
    doc.text(report["sensitivity_note"])
    doc.table(
        _SENSITIVITY_HEAD,
        [
            [
                s["parameter"],
                str(s["value"]),
                *(f"{s[k][0]:.0f} / {s[k][1]:.0f}" for k in _SENSITIVITY_KEYS),
                f"{s['raster_complete_contacts']:.0f} / {s['brownian_complete_contacts']:.0f}",
                "; ".join(s["checks_failed"]) or "none",
            ]
            for s in report["sensitivity"]
        ],
    )
    if report["sensitivity"] and "beyond_cells_won" in report["sensitivity"][0]:
        doc.heading("Sensitivity of the methods beyond the paper (issue 17)")
        doc.text("The same variants; PTM correct / incorrect of Opt 1+2, then of each method beyond the paper "
                 f"({', '.join(BEYOND)}), separated by semicolons, and the cells (of 4) where each beats Opt 1+2 "
                 "on both counts.")
        doc.table(
            ["parameter", "value", "raster compl. PTM", "Brownian compl. PTM", "cells won"],
            [
                [
                    s["parameter"],
                    str(s["value"]),
                    "; ".join(f"{c:.0f} / {w:.0f}" for c, w in s["beyond_raster_complete_ptm"]),
                    "; ".join(f"{c:.0f} / {w:.0f}" for c, w in s["beyond_brownian_complete_ptm"]),
                    ", ".join(f"{k} {v}" for k, v in s["beyond_cells_won"].items()),
                ]
                for s in report["sensitivity"]
            ],
        )
    doc.heading("Parameters used")
    doc.table(["parameter", "value"], [[k, json.dumps(v)] for k, v in report["setup"].items()])
    doc.heading("Runs")
    doc.text(report["runs_note"])
    doc.heading("Figures (like the paper's Figure 6): partial and complete exploration")
    for caption, fig in figures:
        doc.figure(fig, caption)
    doc.heading("Provenance")
    doc.code(report["provenance"])
    doc.write(out / "report.md", out / "report.html")
    return out / "results.json", out / "report.md", out / "report.html"
