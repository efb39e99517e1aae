"""The report of `lmaps experiment registration`: results.json (one row per registration),
report.md and a self-contained report.html (the figure inlined; the PNG beside it)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from lmaps.formats._atomic import atomic_path
from lmaps.formats.report_doc import Cell, ReportDoc

TABLE_HEAD = ["environment", "path", "exploration", "milled (%)", "failed", "error (mm)", "error (deg)",
              "reported sd (mm, deg)", "covered (%)", "noise's sd (mm, deg)", "covered by it (%)", "map points",
              "unconstrained"]


def _cell(r: Mapping[str, Any], key: str, digits: int) -> Cell | str:
    v = float(r[key])
    if math.isnan(v):
        return "-"
    return Cell(f"{v:.{digits}f}", f"± {float(r[key + '_sd']):.{digits}f}, max {float(r[key + '_max']):.{digits}f}")


def _pair(r: Mapping[str, Any], key: str) -> str:
    mm, deg = float(r[f"{key}_mm"]), float(r[f"{key}_deg"])
    return "-" if math.isnan(mm) else f"{mm:.3f}, {deg:.2f}"


def _table(summary: Sequence[Mapping[str, Any]]) -> list[list[object]]:
    return [
        [r["environment"], r["path"], r["exploration"], f"{100 * float(r['fraction_milled']):g}",
         f"{r['failed']} of {r['seeds']}", _cell(r, "error_mm", 3), _cell(r, "error_deg", 3),
         _pair(r, "sd"), f"{float(r['covered_pct']):.0f}", _pair(r, "sd_noise"),
         f"{float(r['covered_by_noise_pct']):.0f}",
         "-" if math.isnan(float(r["map_points"])) else f"{float(r['map_points']):.0f}", r["unconstrained"] or "none"]
        for r in summary
    ]


def _figure(path: Path, summary: Sequence[Mapping[str, Any]], stamp: str) -> Path:
    """Translation and rotation error against the share of the path milled, a line per case."""
    from lmaps.formats.figures import pyplot, save_png

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.0), layout="constrained")
    cases = sorted({(str(r["environment"]), str(r["path"]), str(r["exploration"])) for r in summary})
    for case in cases:
        rs = sorted((r for r in summary if (r["environment"], r["path"], r["exploration"]) == case),
                    key=lambda r: float(r["fraction_milled"]))
        x = [100 * float(r["fraction_milled"]) for r in rs]
        for ax, key in ((axes[0], "error_mm"), (axes[1], "error_deg")):
            ax.errorbar(x, [r[key] for r in rs], yerr=[r[key + "_sd"] for r in rs], marker="o", ms=3, capsize=3,
                        ls="-" if case[1] == "raster" else "--", label=" / ".join(case))
    for ax, label, target in ((axes[0], "transform error (mm)", 0.5), (axes[1], "transform error (deg)", 0.5)):
        ax.axhline(target, color="k", lw=0.8, ls=":")
        ax.set_xlabel("share of the path milled (%)", fontsize=9)
        ax.set_ylabel(label, fontsize=9)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    axes[0].legend(fontsize=7, frameon=False)
    return save_png(fig, path, stamp)


def write_report(
    out: Path,
    *,
    rows: Sequence[Mapping[str, Any]],
    summary: Sequence[Mapping[str, Any]],
    checks: Sequence[Mapping[str, Any]],
    setup: Mapping[str, Any],
    options: Mapping[str, Any],
    seconds: float,
    provenance: str,
) -> tuple[Path, ...]:
    """Write results.json, the figure, report.md and report.html into ``out``."""
    with atomic_path(out / "results.json") as tmp:
        tmp.write_text(json.dumps(list(rows), indent=2) + "\n")
    fig = _figure(out / "fig-registration-errors.png", summary, provenance.replace("\n", " "))
    met = sum(bool(c["holds"]) for c in checks)
    doc = ReportDoc("lmaps: maps registered to a misaligned CT in the simulator (issue 19)")
    doc.heading("Summary")
    doc.text(
        f"Maps from a simulated milling (Opt 1+2 PTM) registered to a 'CT' of the environment they were milled in "
        f"({setup['ct_voxel_mm']:g} mm voxels, labels blurred by a voxel), misaligned by "
        f"{setup['translation_mm']:g} mm "
        f"and {setup['rotation_deg']:g} degrees in random directions; {options['seeds']} seeds per case; the error "
        f"against the known transform after each share of the path. {met} of {len(checks)} of issue 19's target "
        f"checks hold. The runs took {seconds:.0f} s."
    )
    doc.heading("Issue 19's targets, checked")
    doc.table(["holds", "target", "ours"], [["yes" if c["holds"] else "NO", c["claim"], c["detail"]] for c in checks])
    doc.heading("Results")
    doc.text(
        "Each cell: the mean over the seeds that registered, the sd and the worst seed under it. Error: the "
        "translation at the map points' centroid and the rotation angle of T_est T_true^-1. Reported sd: the "
        "norm of the registration's translation standard deviations. Covered: runs whose error lies within two "
        "reported standard deviations on every axis. Failed: too few map boundary points (the tool still in air)."
    )
    doc.table(TABLE_HEAD, _table(summary))
    doc.heading("Figure")
    doc.figure(fig, "Transform error against the share of the path milled (log scale; dotted: the 0.5 mm / "
                    "0.5 degree target), a line per environment, path and exploration; error bars: sd over the seeds.")
    doc.heading("Parameters used")
    doc.table(["parameter", "value"], [[k, json.dumps(v)] for k, v in {**setup, **options}.items()])
    doc.heading("Provenance")
    doc.code(provenance)
    doc.write(out / "report.md", out / "report.html")
    return (out / "results.json", out / "report.md", out / "report.html", fig)
