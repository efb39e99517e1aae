"""The pipeline's report: renders a :class:`PipelineResult` as summary.json, report.md and a
self-contained report.html with figures. It computes no score: every number comes from the
result; the figures are drawn from the maps the pipeline wrote."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lmaps.errors import LmapsError
from lmaps.formats.report_doc import Cell, sig
from lmaps.workflow.pipeline_result import RemovalRun, RemovalSkipped
from lmaps.workflow.report_navigation import navigation_part

if TYPE_CHECKING:
    from collections.abc import Mapping

    from lmaps.formats.report_doc import ReportDoc, ReportSection
    from lmaps.workflow.pipeline import MillingRun, PipelineResult
    from lmaps.workflow.truth_eval import Counts, MapError, TipError

__all__ = ["milling_section", "write_report"]


_COUNT_HEAD = ("correct / incorrect voxels", "% correct")


def _counts(c: Counts) -> list[str]:
    """Two cells: correct / incorrect known voxels (the header says so), the share correct."""
    return [f"{c.correct} / {c.incorrect}", _pct(c.share)]


def _pct(share: float) -> str:
    return f"{sig(100 * share)} %"


def _tip(e: TipError | None) -> str:
    return "–" if e is None else f"{sig(e.mean)} / {sig(e.max)}"


def _when(t_ns: int | None, t0_ns: int | None) -> str:
    """A time on the session plot's axis (s from the session's first sample)."""
    if t_ns is None or t0_ns is None:
        return ""
    return f" at t = {sig((t_ns - t0_ns) / 1e9)} s"


def _where(e: MapError) -> str:
    """The box of a disagreement's voxels in base-frame mm, in words."""
    span = ", ".join(f"{a} {lo:.6g} to {hi:.6g}" for a, lo, hi in zip("xyz", e.lo_mm, e.hi_mm, strict=True))
    return f"{span} mm (base frame; median voxel at {_vec(e.median_mm, '.6g')} mm)"


def _error_text(e: MapError, view: str) -> str:
    return (f"{e.voxels} voxels whose truth is {e.truth} show as {e.shown} in the {view} "
            f"({_pct(e.share)} of its incorrect voxels), in {_where(e)}")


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


def _session_figures(out: Path, s: MillingRun) -> list[tuple[Path, str]]:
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
    return figures


def _session_plot(out: Path, s: MillingRun, session: Path) -> tuple[Path, str, int]:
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
    recorded = any(x.startswith("session labels") for x in res.timelines)
    caption = (
        f"{s.name}: |F| (N), |torque| (N·m) and the audio level (dB RMS) against time, with the label "
        f"timelines ({rows}) as coloured bands"
        + (" (session labels: the labels recorded with the session)" if recorded else "")
        + ". Look for where the classes change with the force and the sound, and where the "
        "classifiers disagree with each other"
        + (" or with the true contact state (the bottom row)." if truth is not None else
           (" or with the recorded labels" if recorded else "")
           + "; without ground truth this is the check of the classifiers that remains.")
    )
    return res.output, caption, res.t0_ns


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
        ["tip offset (mm, flange frame; to 1 µm)", _vec(cal.tip_offset_mm, ".3f")],
        ["pivot (mm, base frame; to 1 µm)", _vec(cal.pivot_mm, ".3f")],
        ["RMS residual (mm)", sig(cal.rms_mm)],
        ["poses used of all poses", f"{cal.poses_used} of {cal.poses_total}"],
        ["blueprint (mm)", _vec(r.blueprint)],
    ]
    if getattr(cal, "improvement_mm", None) is not None:
        rows.append(["change from the blueprint (mm)", sig(cal.improvement_mm)])
    if r.calibration_truth is not None:
        err = float(np.linalg.norm(np.asarray(cal.tip_offset_mm) - np.asarray(r.calibration_truth)))
        rows.append(["true tip offset (synthetic truth)", _vec(r.calibration_truth, ".3f")])
        rows.append(["calibration error (mm)", sig(err)])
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
            ["compliance per tool axis (mm/N)", ", ".join(sig(x) for x in c.compliance_mm_per_n)],
            ["R² per axis (1: the linear model explains all)", _vec(c.r2, ".4f")],
            ["largest off-diagonal / diagonal compliance (coupling between axes)", sig(ratio)],
            ["largest position error before / after correction (mm)",
             f"{sig(c.error_before_mm)} / {sig(c.error_after_mm)}"],
        ],
    )
    if (r.output / "fig-compliance.png").exists():
        doc.figure(r.output / "fig-compliance.png", "Compliance: the tool's deflection against the force per "
                   "tool axis, samples coloured by approach (contact episode), with the fitted line (mm/N). "
                   "Points far from the line, or one approach off on its own, are load the linear model "
                   "does not explain.")


def _vec(v: Any, fmt: str = "g") -> str:
    return "none" if v is None else ", ".join(format(float(x), fmt) for x in v)


def _rel(path: Path, out: Path) -> str:
    """A file inside the output folder relative to it (as the report's other files), else as given."""
    return str(path.relative_to(out)) if path.is_relative_to(out) else str(path)


def _models(doc: ReportDoc, s: MillingRun, out: Path) -> None:
    """Which models classified the recording: file, SHA-256, and where they come from (a given
    model is never said to be trained here)."""
    rows = []
    for x in s.sensors:
        if x.trained_on is None:
            origin = "given model (not trained by this run)"
        else:
            origin = f"trained by this run on {', '.join(x.trained_on)}" + (
                " (this recording too: no held-out test)" if s.name in x.trained_on else " (held out: not this one)"
            )
        rows.append([x.sensor, Cell(_rel(x.model, out), kind="code"), origin, Cell(x.model_sha256 or "–", kind="code")])
    doc.table(["classifier", "model file", "origin", "SHA-256 of the model file"], rows)


def _classifier_words(s: MillingRun) -> list[str]:
    """Per classifier its weakest class, what it takes that class for, and where those errors
    land in the map built from its timeline alone (or in the map itself)."""
    out = []
    variants = {v.name: v for v in s.per_sensor}
    for x in s.sensors:
        ev = x.evaluation
        if ev is None:
            continue
        recall = {k: float(v["recall"]) for k, v in ev.per_class.items()
                  if v.get("support", 0) and v.get("recall") is not None}
        if not recall:
            continue
        k = min(recall, key=lambda c: recall[c])
        i = list(ev.labels).index(k)
        row = np.asarray(ev.confusion[i], dtype=np.int64)
        text = (f"{x.sensor} classifier: weakest class {k} (recall {sig(recall[k])}: {int(row[i])} of "
                f"{int(row.sum())} samples right")
        off = row.copy()
        off[i] = 0
        if off.sum():
            j = int(np.argmax(off))
            text += f"; {int(off[j])} ({_pct(off[j] / row.sum())}) taken as {ev.labels[j]}"
        text += ")."
        v = variants.get(x.sensor)
        if v is not None:
            words = _map_words(v.timeline, v.errors, f"the map built from the {x.sensor} timeline alone")
            text += " " + words[:1].upper() + words[1:]
        out.append(text)
    fused = variants.get("fused")
    if fused is not None:
        out.append("fused timeline (the map's input): " + _map_words(fused.timeline, fused.errors, "the map"))
    elif s.ptm_errors:
        out.append(f"In the map, {_error_text(s.ptm_errors[0], 'PTM')}.")
    return out


def _map_words(t: Any, errors: tuple[MapError, ...], what: str) -> str:
    """The weakest map label of a timeline and the map errors of that label, in words."""
    if t is None or not errors:
        return ""
    recall = {k: v for k, v in t.recall.items() if v is not None}
    weak = min(recall, key=lambda c: recall[c]) if recall else None
    e = next((x for x in errors if x.truth == weak), errors[0])
    head = (f"on the map's labels its weakest is {weak} (recall {sig(recall[weak])}); " if weak is not None else "")
    return f"{head}in {what}, {_error_text(e, 'PTM')}."


def _coverage_figure(out: Path, s: MillingRun, t0_ns: int | None) -> tuple[Path, str] | None:
    from lmaps.formats.figures import coverage_png

    c = s.coverage
    if c is None or not c.t_s:
        return None
    shift = 0.0 if t0_ns is None else (c.t0_ns - t0_ns) / 1e9
    axis = "s from the session's first sample" if t0_ns is not None else "s from the map's first entry"
    t = np.asarray(c.t_s) + shift
    p = coverage_png(out / f"fig-{s.name}-coverage.png", t, c.known, c.by_first_label,
                     xlabel=f"time ({axis})", title=f"{s.name}: the map's known voxels over time")
    half, most = c.time_to(0.5), c.time_to(0.9)
    words = (
        f"{s.name}: how the map grew. The map knows {c.known[-1]} of its grid's {c.n_voxels} voxels "
        f"({_pct(c.known[-1] / max(c.n_voxels, 1))}) at the end"
        + (f"; half of them were known at t = {sig(half + shift)} s and 90 % at t = {sig(most + shift)} s"
           if half is not None and most is not None else "")
        + f" ({axis}, the session plot's axis). Black: all known voxels; coloured: those first seen as each "
        "label. Flat stretches are times when the tool met no new voxels (in air or re-milling a known place)."
    )
    return p, words


def milling_section(out: Path, session: Path | None, s: MillingRun,
                    removal: RemovalRun | RemovalSkipped | None = None) -> ReportSection:
    """A milling recording's section of the report, its figures drawn into ``out`` (a batch
    runs this per recording, in parallel: the figures are most of the report's time);
    ``removal``: its removal task's outcome (a task of its own, after the milling)."""
    from lmaps.formats.report_doc import ReportDoc

    if removal is not None:
        s = dataclasses.replace(s, removal=removal)
    doc = ReportDoc("")
    _milling(doc, out, session, s)
    return doc.section()


def _milling(doc: ReportDoc, out: Path, session: Path | None, s: MillingRun) -> None:
    from lmaps.formats.figures import confusion_png

    doc.heading(f"Milling recording {s.name}")
    plot = _session_plot(out, s, session) if session is not None and session.exists() else None
    t0 = None if plot is None else plot[2]
    doc.text(
        (f"Scored against {s.truth}." if s.truth is not None else "Not scored: this recording has no ground truth.")
        + " Classified by these models:"
    )
    _models(doc, s, out)
    b = s.build
    doc.text(
        f"Map {s.map.relative_to(out)}: {b.entries} entries, grid {list(b.grid.shape)} voxels of "
        f"{b.grid.voxel_mm:g} mm from {_vec(b.grid.origin_mm, '.6g')} mm (base frame), {b.voxels_known} voxels known, "
        f"{b.naive_fallbacks} entries without a motion direction (naive shape), largest deflection corrected "
        f"{sig(b.deflection_mm_max)} mm."
    )
    _removal_words(doc, s, out)
    cov = _coverage_figure(out, s, t0)
    if cov is not None:
        doc.figure(*cov)
    if s.not_evaluated:
        doc.text("Not evaluated:")
        doc.bullets(list(s.not_evaluated))
    words = _classifier_words(s)
    if words:
        doc.text("Where the classifiers fail, and where that shows in the map:")
        doc.bullets(words)
    for x in s.sensors:
        ev = x.evaluation
        if ev is not None:
            p = confusion_png(
                out / f"fig-{s.name}-{x.sensor}-confusion.png",
                np.asarray(ev.confusion),
                list(ev.labels),
                f"{s.name}: {x.sensor} classifier (accuracy {sig(ev.accuracy)})",
            )
            doc.figure(p, f"{x.sensor} classifier on {s.name}: confusion matrix (rows: the true class, columns: "
                       "the class predicted; each cell the samples and the share of its row). Off-diagonal cells "
                       "are the errors: read along a row for what a class is taken for.")
    if s.per_sensor:
        doc.text(
            "What each sensor adds: each timeline on the map's labels (force off/air → empty, audio "
            "motion/resonance → unknown, counted as wrong) against the true contact state, with the "
            "recall per class (the share of each true class found), and the map built from that timeline alone "
            "(PTM against the initial, TFM against the final environment, known voxels only)."
        )
        rows = []
        for v in s.per_sensor:
            t = v.timeline
            recall = "–" if t is None else ", ".join(f"{k} {sig(x)}" for k, x in t.recall.items() if x is not None)
            rows.append([v.name, "–" if t is None else sig(t.accuracy), recall, *_counts(v.ptm), *_counts(v.tfm)])
        doc.table(["timeline", "accuracy", "recall per class", *(f"PTM {h}" for h in _COUNT_HEAD),
                   *(f"TFM {h}" for h in _COUNT_HEAD)], rows)
    if s.fused_evaluation is not None:
        fe = s.fused_evaluation
        p = confusion_png(
            out / f"fig-{s.name}-fused-confusion.png",
            np.asarray(fe.confusion),
            list(fe.labels),
            f"{s.name}: fused timeline on the map's labels (accuracy {sig(fe.accuracy)})",
        )
        doc.figure(p, "The fused contact-state timeline (the map's input) against the true contact state: "
                   "rows the true state, columns the fused label; each cell the samples and the share of its row.")
    if s.ptm is not None and s.tfm is not None:
        _scores(doc, s, t0)
    navigation_part(doc, out, s, t0)
    for p, caption in _session_figures(out, s):
        doc.figure(p, caption)
    if plot is not None:
        doc.figure(plot[0], plot[1])


def _removal_words(doc: ReportDoc, s: MillingRun, out: Path) -> None:
    """The removal view (docs/maps-beyond-the-paper.md): where it is, the law, or why none."""
    r = s.removal
    if isinstance(r, RemovalSkipped):
        doc.text(f"No removal view (the PTM with the cut bone the force does not account for emptied): {r.reason}.")
    elif isinstance(r, RemovalRun):
        law = r.law.relative_to(out) if r.law.is_relative_to(out) else r.law
        source = f"fitted on {', '.join(r.fitted_on)} ({r.points} windows; {law})" if r.fitted_on else \
            f"given ({law}, fitted on {r.points} windows)"
        doc.text(
            f"Removal view {r.view.relative_to(out)} (beyond the paper): the PTM with the voxels cut under a bone "
            f"reading that the cutting force does not account for emptied ({r.emptied} voxels), by the law "
            f"|F| = {sig(r.c_n)} N (rate / mm³/s)^{sig(r.p)} {source}."
        )
        from lmaps.formats.removal_figure import removal_law_png
        from lmaps.formats.removal_file import read_removal_law

        windows = f"fitted on {', '.join(r.fitted_on)}" if r.fitted_on else "given"
        fig = removal_law_png(out / f"fig-{s.name}-removal-law.png", read_removal_law(r.law).fit,
                              f"the removal law that viewed {s.name} ({windows})")
        doc.figure(fig, "The removal law: the force against the material removal rate over the windows it was "
                   "fitted on (the known initial environment's material cut per second), and the fitted power law. "
                   "The spread is the force's own (chip formation, feed, contact angle); the view uses only the law.")


def _scores(doc: ReportDoc, s: MillingRun, t0: int | None) -> None:
    assert s.ptm is not None and s.tfm is not None
    rows = [["recorded logs (calibrated, deflection corrected)", *_counts(s.ptm), *_counts(s.tfm), _tip(s.tip_error)]]
    if s.votes_ptm is not None:  # the votes' TFM is the map's own
        rows.append(["the same map, PTM by reading votes (beyond the paper)", *_counts(s.votes_ptm), *_counts(s.tfm),
                     _tip(s.tip_error)])
    if isinstance(s.removal, RemovalRun) and s.removal.ptm is not None:  # its TFM is the map's own too
        rows.append(["the same map, PTM by the force's removal law (beyond the paper)", *_counts(s.removal.ptm),
                     *_counts(s.tfm), _tip(s.tip_error)])
    if s.reference is not None:
        rows.append(["simulation's own ground-truth sensor", *_counts(s.reference.ptm), *_counts(s.reference.tfm),
                     "0 / 0"])
        rows.append(["the same sensor, PTM by reading votes", *_counts(s.reference.ptm_votes),
                     *_counts(s.reference.tfm), "0 / 0"])
    rows += [[v.name, *_counts(v.ptm), *_counts(v.tfm), _tip(v.tip_error)] for v in s.ablation]
    doc.text(
        "PTM against the initial and TFM against the final environment (known voxels only; the maps "
        "know different voxels, so compare the shares), and the tip-position error against the "
        "synthetic truth (mean / max, mm). The ablation replaces the calibrated tip offset by the "
        "blueprint, or leaves out the deflection correction, as in the paper's Section V (2.1 mm from "
        "calibration, 2.0 → 0.2 mm from deflection correction). The reading votes (docs/maps-beyond-the-paper.md) "
        "read the same map's entries: each voxel's majority reading before the tool's body cut it. The removal "
        "law's row is the same PTM with the voxels cut under a bone reading that the cutting force does not "
        "account for emptied (the law given, or fitted on the other recordings' truths, never this one's)."
    )
    doc.table(["map", *(f"PTM {h}" for h in _COUNT_HEAD), *(f"TFM {h}" for h in _COUNT_HEAD),
               "tip error mean / max (mm)"], rows)
    said = []
    e = s.tip_error
    if e is not None:
        said.append(f"The largest tip error of the map is {sig(e.max)} mm{_when(e.t_max_ns, t0)}; "
                    f"the mean is {sig(e.mean)} mm"
                    + (" (times in s from the session's first sample, the session plot's axis)." if t0 else "."))
    for v in s.ablation:
        change = (f"{v.name}: PTM {_pct(s.ptm.share)} → {_pct(v.ptm.share)} correct, TFM {_pct(s.tfm.share)} → "
                  f"{_pct(v.tfm.share)} correct")
        if e is not None and v.tip_error is not None:
            change += (f", mean tip error {sig(e.mean)} → {sig(v.tip_error.mean)} mm (largest {sig(v.tip_error.max)} "
                       f"mm{_when(v.tip_error.t_max_ns, t0)})")
        said.append(change + ".")
    if s.tfm_errors:
        said.append(f"The TFM's commonest error: {_error_text(s.tfm_errors[0], 'TFM')}.")
    if said:
        doc.text("What the table says:")
        doc.bullets(said)


_QUANTITY = {
    "ptm_share": "PTM share correct", "tfm_share": "TFM share correct", "tip_error_mean_mm": "tip error mean (mm)",
    "force_accuracy": "force classifier accuracy", "audio_accuracy": "audio classifier accuracy",
    "fused_accuracy": "fused timeline accuracy",
}


def _over_recordings(doc: ReportDoc, r: PipelineResult) -> None:
    """The distribution over the milling recordings (computed by the pipeline)."""
    d = r.distribution
    assert d is not None
    doc.heading("Over all recordings")
    doc.text(f"{d.scored + d.not_scored + d.failed} milling recordings: {d.scored} scored against a ground truth, "
             f"{d.not_scored} built but not scored, {d.failed} failed. Each row is over the recordings that have "
             "the number (n); shares and accuracies in %, the tip error in mm.")
    rows = []
    for sp in d.spreads:
        fmt = (lambda v: f"{v:.2f}") if sp.quantity.endswith("_mm") else _pct
        rows.append([_QUANTITY.get(sp.quantity, sp.quantity), str(len(sp.values)), fmt(sp.min), fmt(sp.median),
                     fmt(sp.max)])
    if rows:
        doc.table(["quantity", "n", "min", "median", "max"], rows)
    p = _spread_figure(r.output, d)
    if p is not None:
        doc.figure(p, "Over all recordings: one point per milling recording; left, the share of known voxels "
                   "labelled correctly per view (PTM, TFM); right, the mean tip error. The bar is the median.")


def _spread_figure(out: Path, d: Any) -> Path | None:
    from lmaps.formats.figures import pyplot, save_png

    shares = [sp for sp in (d.spread("ptm_share"), d.spread("tfm_share")) if sp is not None]
    tip = d.spread("tip_error_mean_mm")
    if not shares and tip is None:
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.5), width_ratios=(2, 1))
    for ax, group, label in ((axes[0], shares, "share correct (%)"), (axes[1], [tip] if tip else [], "mm")):
        for i, sp in enumerate(group):
            v = np.asarray(sp.values) * (100 if sp.quantity.endswith("_share") else 1)
            jitter = np.linspace(-0.15, 0.15, len(v)) if len(v) > 1 else np.zeros(1)  # deterministic spread
            ax.plot(i + jitter, v, "o", alpha=0.7)
            ax.hlines(float(np.median(v)), i - 0.25, i + 0.25, color="black")
        ax.set_xticks(range(len(group)), [_QUANTITY[sp.quantity].split(" (")[0] for sp in group])
        ax.set_xlim(-0.6, max(len(group), 1) - 0.4)
        ax.set_ylabel(label)
    axes[0].set_title("per view")
    axes[1].set_title("tip error")
    fig.tight_layout()
    return save_png(fig, out / "fig-recordings.png", "lmaps pipeline: the distribution over recordings")


def write_report(r: PipelineResult, sections: Mapping[str, ReportSection] | None = None) -> None:
    """Write OUT/summary.json, OUT/report.md and OUT/report.html (atomically). ``sections``:
    milling recordings' sections drawn already (by name); the others are drawn here."""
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
        drawn = (sections or {}).get(s.name)
        if drawn is None:
            session = next((x.session for x in r.recordings if x.name == s.name), None)
            drawn = milling_section(r.output, session, s)
        doc.extend(drawn)
    if r.distribution is not None:
        _over_recordings(doc, r)
    if r.failed:
        doc.heading("Failed recordings")
        doc.text(f"{len(r.failed)} recording(s) failed; the others went on (summary.json marks them \"failed\"):")
        doc.bullets([f"{name}: {error}" for name, error in r.failed])
    if r.tasks:
        doc.heading("Tasks (the batch's dependency graph: each task runs once those after the arrow ended)")
        doc.code("\n".join(r.tasks))
    doc.heading("Steps (each can be re-run alone on the files in this folder)")
    doc.code("\n".join(r.steps))
    with atomic_path(r.output / "summary.json") as tmp:
        tmp.write_text(json.dumps(r.summary(), indent=2, allow_nan=False) + "\n")
    doc.write(r.output / "report.md", r.output / "report.html")
