"""The pipeline's report: renders a :class:`PipelineResult` as summary.json, report.md and a
self-contained report.html with figures. It computes no score: every number comes from the
result; the figures are drawn from the maps the pipeline wrote."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from lmaps.formats.report_doc import ReportDoc
    from lmaps.workflow.pipeline import MillingRun, PipelineResult
    from lmaps.workflow.truth_eval import Counts, TipError

__all__ = ["write_report"]


def _counts(c: Counts) -> str:
    """Correct / incorrect known voxels and the share correct, spelled out."""
    return f"{c.correct} correct / {c.incorrect} incorrect ({100 * c.share:.1f} %)"


def _tip(e: TipError | None) -> str:
    return "–" if e is None else f"{e.mean:.3f} / {e.max:.3f}"


def _session_figures(out: Path, s: MillingRun) -> list[tuple[Path, str]]:
    from lmaps.formats.figures import slices_png, views3d_png
    from lmaps.formats.map_file import read_map, read_volumes
    from lmaps.mapping.views import project

    m = read_map(s.map).map
    h = m.histories()
    panels: dict[str, Any] = {}
    if s.truth is not None:
        _, _, vols = read_volumes(s.truth)
        panels = {"initial environment": vols["initial"], "final environment": vols["final"]}
    panels.update({"PTM": project(h, "ptm").reshape(m.grid.shape), "TFM": project(h, "tfm").reshape(m.grid.shape)})
    title = f"{s.name}: map built from the recorded logs ({m.settings.level})"
    return [
        (
            slices_png(out / f"fig-{s.name}-slices.png", panels, m.labels, voxel_mm=m.grid.voxel_mm, title=title),
            f"{title}, middle x-z slice",
        ),
        (
            views3d_png(out / f"fig-{s.name}-3d.png", panels, m.labels, voxel_mm=m.grid.voxel_mm, title=title),
            f"{title}, 3-D view",
        ),
    ]


def _calibration(doc: ReportDoc, r: PipelineResult) -> None:
    cal = r.calibration
    if cal is None:
        doc.heading("Tool (no pivot recording)")
        doc.text(
            f"No pivot recording: every tip uses the blueprint offset {_vec(r.blueprint)} mm (flange frame), "
            "uncalibrated. The paper measured 2.1 mm between a blueprint and the calibrated tip."
        )
        return
    doc.heading("Tool calibration (pivot)")
    rows = [
        ["tip offset (mm, flange frame)", _vec(cal.tip_offset_mm, ".3f")],
        ["pivot (mm, base frame)", _vec(cal.pivot_mm, ".3f")],
        ["RMS residual (mm)", f"{cal.rms_mm:.3f}"],
        ["poses used / total", f"{cal.poses_used} / {cal.poses_total}"],
        ["blueprint (mm)", _vec(r.blueprint)],
    ]
    if getattr(cal, "improvement_mm", None) is not None:
        rows.append(["change from the blueprint (mm)", f"{cal.improvement_mm:.3f}"])
    if r.calibration_truth is not None:
        err = float(np.linalg.norm(np.asarray(cal.tip_offset_mm) - np.asarray(r.calibration_truth)))
        rows.append(["true tip offset (synthetic truth)", _vec(r.calibration_truth, ".3f")])
        rows.append(["calibration error (mm)", f"{err:.3f}"])
    doc.table(["", "value"], rows)
    if (r.output / "fig-pivot.png").exists():
        doc.figure(r.output / "fig-pivot.png", "Pivot calibration: residual per pose")


def _compliance(doc: ReportDoc, r: PipelineResult) -> None:
    c = r.compliance
    if c is None:
        doc.heading("Compliance (no compliance recording)")
        doc.text("No compliance recording: the tool's deflection under load is not corrected.")
        return
    doc.heading("Compliance")
    ratio = getattr(c, "offdiag_ratio_max", None)
    doc.table(
        ["", "value"],
        [
            ["compliance per tool axis (mm/N)", _vec(c.compliance_mm_per_n, ".4f")],
            ["R² per axis", _vec(c.r2, ".4f")],
            ["largest off-diagonal / diagonal", "–" if ratio is None else f"{ratio:.3f}"],
            ["position error before / after (mm, max)", f"{c.error_before_mm:.3f} / {c.error_after_mm:.3f}"],
        ],
    )
    if (r.output / "fig-compliance.png").exists():
        doc.figure(r.output / "fig-compliance.png", "Compliance: deflection against force per axis, with the fit")


def _vec(v: Any, fmt: str = "g") -> str:
    return "none" if v is None else ", ".join(format(float(x), fmt) for x in v)


def _milling(doc: ReportDoc, r: PipelineResult, s: MillingRun) -> None:
    from lmaps.formats.figures import confusion_png

    out = r.output
    doc.heading(f"Milling recording {s.name}")
    doc.text(
        (f"Scored against {s.truth}." if s.truth is not None else "Not scored: this recording has no ground truth.")
        + " Classifiers: "
        + "; ".join(
            f"{x.sensor} "
            + (f"given ({x.model})" if x.trained_on is None else f"trained on {', '.join(x.trained_on)}")
            for x in s.sensors
        )
        + (
            " (the same recording: no held-out test)."
            if s.trained_on and not s.held_out
            else (" (applied to this held-out recording)." if s.trained_on else ".")
        )
    )
    b = s.build
    doc.text(
        f"Map {s.map.relative_to(out)}: {b.entries} entries, grid {list(b.grid.shape)} at {b.grid.voxel_mm} mm from "
        f"{list(b.grid.origin_mm)} mm (base frame), {b.voxels_known} voxels known, {b.naive_fallbacks} entries "
        f"without a motion direction (naive shape), largest deflection corrected {b.deflection_mm_max:.2f} mm."
    )
    if s.not_evaluated:
        doc.text("Not evaluated:")
        doc.bullets(list(s.not_evaluated))
    for x in s.sensors:
        ev = x.evaluation
        if ev is not None:
            p = confusion_png(
                out / f"fig-{s.name}-{x.sensor}-confusion.png",
                np.asarray(ev.confusion),
                list(ev.labels),
                f"{s.name}: {x.sensor} classifier (accuracy {ev.accuracy:.3f})",
            )
            doc.figure(p, f"{x.sensor} classifier on {s.name}: confusion matrix (rows truth)")
    if s.per_sensor:
        doc.text(
            "What each sensor adds: each timeline on the map's labels (force off/air -> empty, audio "
            "motion/resonance -> unknown, counted as wrong) against the true contact state, with the "
            "recall per class, and the map built from that timeline alone."
        )
        rows = []
        for v in s.per_sensor:
            t = v.timeline
            recall = "–" if t is None else ", ".join(f"{k} {x:.2f}" for k, x in t.recall.items() if x is not None)
            rows.append([v.name, "–" if t is None else f"{t.accuracy:.3f}", recall, _counts(v.ptm), _counts(v.tfm)])
        doc.table(["timeline", "accuracy", "recall per class", "map PTM", "map TFM"], rows)
    if s.fused_evaluation is not None:
        fe = s.fused_evaluation
        p = confusion_png(
            out / f"fig-{s.name}-fused-confusion.png",
            np.asarray(fe.confusion),
            list(fe.labels),
            f"{s.name}: fused timeline on the map's labels (accuracy {fe.accuracy:.3f})",
        )
        doc.figure(p, "fused contact-state timeline against the true contact state")
    if s.ptm is not None and s.tfm is not None:
        rows = [["recorded logs (calibrated, deflection corrected)", _counts(s.ptm), _counts(s.tfm), _tip(s.tip_error)]]
        if s.reference is not None:
            rows.append(["simulation's own ground-truth sensor", _counts(s.reference[0]), _counts(s.reference[1]),
                         "0 / 0"])
        rows += [[v.name, _counts(v.ptm), _counts(v.tfm), _tip(v.tip_error)] for v in s.ablation]
        doc.text(
            "PTM against the initial and TFM against the final environment (known voxels only; the maps "
            "know different voxels, so compare the shares), and the tip-position error against the "
            "synthetic truth (mean / max, mm). The ablation replaces the calibrated tip offset by the "
            "blueprint, or leaves out the deflection correction, as in the paper's Section V (2.1 mm from "
            "calibration, 2.0 -> 0.2 mm from deflection correction)."
        )
        doc.table(["map", "PTM", "TFM", "tip error (mm)"], rows)
    for p, caption in _session_figures(out, s):
        doc.figure(p, caption)


def write_report(r: PipelineResult) -> None:
    """Write OUT/summary.json, OUT/report.md and OUT/report.html (atomically)."""
    from lmaps.formats._atomic import atomic_path
    from lmaps.formats.report_doc import ReportDoc

    doc = ReportDoc("lmaps pipeline: maps from local sensors built from recorded logs")
    doc.heading("Summary")
    scored = [s.name for s in r.sessions if s.truth is not None]
    doc.text(
        f"{len(r.recordings)} recordings from {r.folder}"
        + (f" (manifest {r.manifest})" if r.manifest is not None else " (roles inferred, no manifest)")
        + ": "
        + ", ".join(f"{x.name} ({x.role}, {x.role_from})" for x in r.recordings)
        + f". The main milling recording is {r.main}; its map is map.h5. "
        + (f"Scored against a ground truth: {', '.join(scored)}. " if scored else "No recording has a ground "
           "truth: the maps are built but not scored. ")
        + f"The pipeline took {r.seconds:.1f} s."
    )
    if r.warnings:
        doc.text("Warnings:")
        doc.bullets(list(r.warnings))
    _calibration(doc, r)
    _compliance(doc, r)
    for s in r.sessions:
        _milling(doc, r, s)
    doc.heading("Steps (each can be re-run alone on the files in this folder)")
    doc.code("\n".join(r.steps))
    with atomic_path(r.output / "summary.json") as tmp:
        tmp.write_text(json.dumps(r.summary(), indent=2, allow_nan=False) + "\n")
    doc.write(r.output / "report.md", r.output / "report.html")
