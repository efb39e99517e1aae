"""The report of `lmaps experiment navigation`: results.json (one row per run), report.md and a
self-contained report.html (figures inlined; the PNG files beside it)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.formats._atomic import atomic_path
from lmaps.formats.report_doc import Cell, ReportDoc
from lmaps.mapping.labels import LabelTable

CONTROLLER_TITLES = {"none": "none", "plan": "plan only (Navigated Control)", "map": "plan + map",
                     "registered": "plan registered by contacts + map"}
_COLOURS = {"none": "#7f7f7f", "plan": "#1f77b4", "map": "#d62728", "registered": "#2ca02c"}


def _mean_sd(r: Mapping[str, Any], key: str, digits: int = 0) -> Cell:
    return Cell(f"{r[key]:.{digits}f}", f"± {r[key + '_sd']:.{digits}f}")


def _table(summary: Sequence[Mapping[str, Any]]) -> list[list[object]]:
    return [
        [
            f"{r['registration_mm']:g}",
            f"{r['latency_ms']:g}",
            CONTROLLER_TITLES[r["controller"]],
            _mean_sd(r, "dura_removed", 1),
            _mean_sd(r, "bone_removed"),
            _mean_sd(r, "bone_removed_pct", 1),
            _mean_sd(r, "bone_in_plan_pct", 1),
            _mean_sd(r, "time_off_s", 1),
            _mean_sd(r, "false_cutoffs", 1),
            str(r["seeds"]),
        ]
        for r in summary
    ]


TABLE_HEAD = (
    "registration error (mm)",
    "latency (ms)",
    "controller",
    "dura removed (voxels)",
    "planned bone removed (voxels)",
    "planned bone removed (%)",
    "planned bone inside the plan (%)",
    "time off (s)",
    "false cut-offs",
    "seeds",
)


def _metric_figure(path: Path, summary: Sequence[Mapping[str, Any]], stamp: str) -> Path:
    """Dura removed and planned bone removed (%) against the registration error, one panel per
    metric, a line per controller and latency (mean, error bars: sd over the seeds)."""
    from lmaps.formats.figures import pyplot, save_png

    plt = pyplot()
    lats = sorted({float(r["latency_ms"]) for r in summary})
    styles = ["-", "--", ":", "-."]
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.0), layout="constrained")
    for ax, key, label in (
        (axes[0], "dura_removed", "dura removed (voxels)"),
        (axes[1], "bone_removed_pct", "planned bone removed (%)"),
    ):
        for c in CONTROLLER_TITLES:
            for k, lat in enumerate(lats):
                rs = sorted(
                    (r for r in summary if r["controller"] == c and float(r["latency_ms"]) == lat),
                    key=lambda r: float(r["registration_mm"]),
                )
                if not rs or (c == "none" and k > 0):
                    continue
                x = [float(r["registration_mm"]) + 0.03 * (k - 1) for r in rs]
                name = CONTROLLER_TITLES[c] + ("" if c == "none" else f", {lat:g} ms")
                ax.errorbar(
                    x,
                    [r[key] for r in rs],
                    yerr=[r[key + "_sd"] for r in rs],
                    color=_COLOURS[c],
                    ls=styles[k % len(styles)],
                    marker="o",
                    ms=3,
                    capsize=3,
                    label=name,
                )
        ax.set_xlabel("registration error of the plan (mm)", fontsize=9)
        ax.set_ylabel(label, fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    axes[0].set_yscale("symlog", linthresh=10)
    axes[0].set_ylim(bottom=0)  # a spread below zero is not a count
    axes[1].legend(fontsize=7, frameon=False, loc="lower left")
    return save_png(fig, path, stamp)


def _latency_figure(path: Path, summary: Sequence[Mapping[str, Any]], stamp: str) -> Path:
    """The controllers' dura removed and time off against the latency, a line per error."""
    from lmaps.formats.figures import pyplot, save_png

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 3.6), layout="constrained")
    regs = sorted({float(r["registration_mm"]) for r in summary})
    for reg in regs:
        for c, ls in (("registered", "--"), ("map", "-"), ("plan", ":")):
            rs = sorted(
                (r for r in summary if r["controller"] == c and float(r["registration_mm"]) == reg),
                key=lambda r: float(r["latency_ms"]),
            )
            x = [float(r["latency_ms"]) for r in rs]
            for ax, key in ((axes[0], "dura_removed"), (axes[1], "time_off_s")):
                ax.errorbar(
                    x,
                    [r[key] for r in rs],
                    yerr=[r[key + "_sd"] for r in rs],
                    ls=ls,
                    marker="o",
                    ms=3,
                    capsize=3,
                    label=f"{CONTROLLER_TITLES[c]}, {reg:g} mm",
                )
    axes[0].set_ylabel("dura removed (voxels)", fontsize=9)
    axes[1].set_ylabel("time off (s)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("latency (ms)", fontsize=9)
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
    initial: NDArray[np.uint8],
    finals: Mapping[str, NDArray[np.uint8]],
    labels: LabelTable,
    voxel_mm: float,
    case: str,
    seconds: float,
    provenance: str,
) -> tuple[Path, ...]:
    """Write results.json, the figures, report.md and report.html into ``out``."""
    from lmaps.formats.figures import slices_png

    with atomic_path(out / "results.json") as tmp:
        tmp.write_text(json.dumps(list(rows), indent=2) + "\n")
    stamp = provenance.replace("\n", " ")
    fig_metrics = _metric_figure(out / "fig-navigation-metrics.png", summary, stamp)
    fig_latency = _latency_figure(out / "fig-navigation-latency.png", summary, stamp)
    panels = {"initial": initial, **{f"after {CONTROLLER_TITLES[c]}": v for c, v in finals.items()}}
    fig_slices = slices_png(
        out / "fig-navigation-slices.png", panels, labels, voxel_mm=voxel_mm, title=f"the block after milling ({case})"
    )
    met = sum(bool(c["holds"]) for c in checks)
    doc = ReportDoc("lmaps: closed-loop tool power control in the simulator (issue 15)")
    doc.heading("Summary")
    doc.text(
        f"The layered block milled by a raster path that reaches {setup['overshoot_mm']:g} mm into the dura, under "
        "four controllers: none; plan only (Navigated Control: the working volume and segmentation planned on "
        "the true block, moved by the registration error); plan + the map built online from the simulated "
        "sensor; and the same with the plan registered by the sensor's risk contacts (each dura reading moves the "
        "plan's dura to within the tool radius of the tool). "
        f"Margins: safety {setup['safety_mm']:g} mm, warning {setup['warning_mm']:g} mm. "
        f"{options['seeds']} seeds (registration directions) per error; mean ± sd over the seeds. "
        f"{met} of {len(checks)} of issue 15's target checks hold. The runs took {seconds:.0f} s."
    )
    doc.heading("Issue 15's targets, checked")
    doc.table(
        ["holds", "target", "ours (means over the seeds)"],
        [["yes" if c["holds"] else "NO", c["claim"], c["detail"]] for c in checks],
    )
    doc.heading("Results")
    doc.text(
        "Each cell: the mean over the seeds, the sd under it. Dura removed: true dura voxels removed; planned "
        "bone: true bone voxels of the unshifted working volume; time off: time held OFF; false cut-offs: "
        "cut-offs for a risk while the true dura was farther than the safety margin."
    )
    doc.table(TABLE_HEAD, _table(summary))
    doc.heading("Figures")
    doc.figure(
        fig_metrics,
        "Dura removed (left, symmetric log scale) and planned bone removed (right) against the "
        "registration error; a line per controller and latency; error bars: sd over the seeds.",
    )
    doc.figure(
        fig_latency,
        "What latency does: dura removed and time off against the latency (dashed: plan registered by "
        "contacts + map, solid: plan + map, dotted: plan only), a line per registration error.",
    )
    doc.figure(
        fig_slices,
        f"The slice through the block's middle before and after milling ({case}; mm from the "
        "block's corner): bone yellow, dura red, empty blue.",
    )
    doc.heading("Parameters used")
    doc.table(["parameter", "value"], [[k, json.dumps(v)] for k, v in {**setup, **options}.items()])
    doc.heading("Provenance")
    doc.code(provenance)
    doc.write(out / "report.md", out / "report.html")
    return (out / "results.json", out / "report.md", out / "report.html", fig_metrics, fig_latency, fig_slices)
