"""The pipeline's report: renders a :class:`PipelineResult` as summary.json, report.md and a
self-contained report.html with figures. It computes no score: every number comes from the
result; the figures are drawn from the maps the pipeline wrote."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lmaps.errors import LmapsError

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


def _disagreement(pairs: list[tuple[Any, Any]], names: tuple[str, ...], what: str) -> str:
    """The most frequent (truth, map) label pair that differ over the known voxels of the
    slices drawn, in words: where the map's errors land (read off the figure, not a score)."""
    counts = np.zeros((len(names), len(names)), dtype=np.int64)
    for truth, shown in pairs:
        known = shown != 0
        np.add.at(counts, (truth[known].astype(np.int64), shown[known].astype(np.int64)), 1)
    np.fill_diagonal(counts, 0)
    counts[0, :] = 0  # truth unknown: nothing to disagree with
    if counts.sum() == 0:
        return f"In {what} the map agrees with the truth wherever it knows a label."
    i, j = np.unravel_index(int(np.argmax(counts)), counts.shape)
    share = counts[i, j] / counts.sum()
    return (f"The commonest disagreement in {what}: voxels whose truth is {names[i]} shown as "
            f"{names[j]} ({int(counts[i, j])} voxels, {100 * share:.0f} % of the disagreeing ones).")


def _session_figures(out: Path, r: PipelineResult, s: MillingRun) -> list[tuple[Path, str]]:
    """Slices and 3-D surfaces of the truth (if any) and the map's PTM and TFM, in base-frame
    mm, and the recording's session plot (classifier timelines against |F| and audio)."""
    from lmaps.formats.map_file import read_map, read_volumes
    from lmaps.formats.plot_map import MapPanel, default_slice, map_3d_png, map_slices_png
    from lmaps.mapping.views import project

    m = read_map(s.map).map
    h = m.histories()
    g = m.grid
    ptm = project(h, "ptm").reshape(g.shape)
    tfm = project(h, "tfm").reshape(g.shape)
    panels: list[MapPanel] = []
    if s.truth is not None:
        tg, _, vols = read_volumes(s.truth)
        panels = [MapPanel("initial environment (truth)", vols["initial"], tg),
                  MapPanel("final environment (truth)", vols["final"], tg)]
    panels += [MapPanel("PTM (last occupied label)", ptm, g), MapPanel("TFM (last label)", tfm, g)]
    slices = [default_slice(ptm, 1), default_slice(ptm, 2)]
    title = f"{s.name}: map built from the recorded logs ({m.settings.level})"
    where = " and ".join(x.describe(g) for x in slices)
    look = (
        f"{title}: slices at {where} (through the middle of the known voxels; axes in base-frame mm, "
        "the coordinates lmaps map query --at takes; grey: never observed). "
    )
    if s.truth is not None and panels[0].grid == g:
        look += (
            "Compare the PTM with the initial environment (it should show the material the tool met "
            "before removing it) and the TFM with the final one (the milled cavity as empty). "
            + " ".join(
                _disagreement([(np.take(truth.volume, x.index, x.axis), np.take(view, x.index, x.axis))
                               for x in slices], m.labels.names, f"these slices of the {name}")
                for truth, view, name in ((panels[0], ptm, "PTM (against the initial environment)"),
                                          (panels[1], tfm, "TFM (against the final environment)"))
            )
        )
    else:
        look += ("No truth: the PTM shows the material the tool met before removing it (bone over dura where "
                 "the classifiers found both), the TFM what each voxel was when last seen (empty where milled).")
    figures = [(map_slices_png(out / f"fig-{s.name}-slices.png", panels, m.labels, slices, title=title), look)]
    figures.append((
        map_3d_png(out / f"fig-{s.name}-3d.png", panels, m.labels, title=title, cut=slices[0]),
        f"{title}: the label surfaces in 3-D (base-frame mm; empty space drawn faint), cut open at "
        f"{slices[0].describe(g)} (the front half left out) so that the section shows. Look at the bone "
        "layer over the dura and the cavity left by milling; the maps know only the voxels the tool came "
        "near, so their surfaces close around that region.",
    ))
    session = next((x.session for x in r.recordings if x.name == s.name), None)
    if session is not None and session.exists():
        figures.append(_session_plot(out, s, session))
    return figures


def _session_plot(out: Path, s: MillingRun, session: Path) -> tuple[Path, str]:
    from lmaps.formats.labels_file import truth_channels
    from lmaps.workflow.plots import SessionPlotOptions, session_plot

    classes = tuple(x.timeline for x in s.sensors if x.timeline.exists())
    if s.classes.exists():
        classes += (s.classes,)
    truth = None
    if s.truth is not None:
        try:
            truth = s.truth if "contact" in truth_channels(s.truth) else None
        except LmapsError:
            truth = None
    res = session_plot(SessionPlotOptions(session=session, output=out / f"fig-{s.name}-session.png",
                                          classes=classes, truth=truth))
    rows = ", ".join(res.timelines)
    caption = (
        f"{s.name}: |F|, |torque| and the audio level against time, with the label timelines ({rows}) as "
        "coloured bands. Look for where the classes change with the force and the sound, and where the "
        "classifiers disagree with each other"
        + (" or with the true contact state (the bottom row)." if truth is not None else
           "; without ground truth this is the check of the classifiers that remains.")
    )
    return res.output, caption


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
        doc.figure(r.output / "fig-pivot.png", "Pivot calibration: the residual distance of each pose from the "
                   "fitted pivot point (mm); poses above the dashed rejection threshold are left out (red). "
                   "Look for runs of tall bars: poses where the tip slipped on the divot.")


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
            ["largest off-diagonal / diagonal", "–" if ratio is None else f"{ratio:.3g}"],
            ["position error before / after (mm, max)", f"{c.error_before_mm:.3f} / {c.error_after_mm:.3f}"],
        ],
    )
    if (r.output / "fig-compliance.png").exists():
        doc.figure(r.output / "fig-compliance.png", "Compliance: the tool's deflection against the force per "
                   "tool axis, samples coloured by approach (contact episode), with the fitted line (mm/N). "
                   "Points far from the line, or one approach off on its own, are load the linear model "
                   "does not explain.")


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
    for p, caption in _session_figures(out, r, s):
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
