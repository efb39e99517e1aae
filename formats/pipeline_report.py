"""The pipeline's report: summary.json, report.md, report.html (self-contained), figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.formats._atomic import atomic_path
from lmaps.formats.report_doc import ReportDoc


def _sc(s: dict[str, Any]) -> str:
    known = s["correct"] + s["incorrect"]
    share = 100 * s["correct"] / known if known else 0.0
    return f"{s['correct']} / {s['incorrect']} ({share:.1f} %)"


def _errors(map_path: Path, truth: Any) -> dict[str, float] | None:
    from lmaps.building.evaluation import tip_errors
    from lmaps.formats.map_file import read_timeline

    traj = truth.arrays.get("trajectory", {})
    if "true_tip_mm" not in traj:
        return None
    tl = read_timeline(map_path)
    t = tl["t_ns"]
    inside = (t >= traj["t_ns"][0]) & (t <= traj["t_ns"][-1])
    e = tip_errors(t[inside], tl["positions_mm"][inside], traj["t_ns"], traj["true_tip_mm"])
    return {"mean": float(e.mean()), "max": float(e.max()), "rms": float(np.sqrt(np.mean(e**2)))}


def _on_map_labels(timeline: Path, truth: Path) -> dict[str, Any]:
    """A timeline mapped onto the map's labels, scored against the true contact state."""
    from lmaps.building.build import map_labels
    from lmaps.formats.labels_file import read_intervals
    from lmaps.formats.timeline_file import read_timeline
    from lmaps.mapping.labels import LabelTable
    from lmaps.sensing.fusion import TRUTH_TO_MAP
    from lmaps.sensing.metrics import Evaluation

    table = LabelTable.default()
    tf = read_timeline(timeline)
    pred = map_labels(tf.timeline, tf.sensor, table).astype(np.int64)
    iv = read_intervals(truth, "contact")
    raw = iv.codes_at(tf.timeline.t_ns).astype(np.int64)
    lut = np.array([table.code(TRUTH_TO_MAP.get(n, n)) for n in iv.names] + [-1], dtype=np.int64)
    y = lut[raw]
    ok = y >= 0
    names = table.names[1:]  # empty, bone, dura; an unknown prediction counts as wrong
    ev = Evaluation.from_predictions(y[ok] - 1, pred[ok] - 1, names)
    report: dict[str, Any] = ev.report()
    return report


def _session_figures(out: Path, name: str, map_path: Path, truth_path: Path | None) -> list[tuple[Path, str]]:
    from lmaps.formats.figures import slices_png, views3d_png
    from lmaps.formats.map_file import read_map, read_volumes
    from lmaps.mapping.views import project

    m = read_map(map_path).map
    h = m.histories()
    panels: dict[str, Any] = {}
    if truth_path is not None:
        _, _, vols = read_volumes(truth_path)
        panels = {"initial environment": vols["initial"], "final environment": vols["final"]}
    panels.update({"PTM": project(h, "ptm").reshape(m.grid.shape), "TFM": project(h, "tfm").reshape(m.grid.shape)})
    title = f"{name}: map built from the recorded logs ({m.settings.level})"
    return [
        (
            slices_png(out / f"fig-{name}-slices.png", panels, m.labels, voxel_mm=m.grid.voxel_mm, title=title),
            f"{title}, middle x-z slice",
        ),
        (
            views3d_png(out / f"fig-{name}-3d.png", panels, m.labels, voxel_mm=m.grid.voxel_mm, title=title),
            f"{title}, 3-D view",
        ),
    ]


def write_pipeline_report(
    out: Path, folder: Path, recs: list[Any], results: dict[str, Any], blueprint: str
) -> dict[str, Any]:
    """Write the report and summary.json; returns the summary."""
    from lmaps.building.evaluation import ground_truth_sensor_map, score_views
    from lmaps.formats.figures import confusion_png
    from lmaps.formats.map_file import read_map, read_volumes, write_map
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.truth_file import read_truth

    doc = ReportDoc("lmaps pipeline: maps from local sensors built from recorded logs")
    summary: dict[str, Any] = {
        "input": str(folder),
        "main": results["main"],
        "sessions": {},
        "seconds": round(results["seconds"], 2),
    }
    doc.heading("Summary")
    doc.text(
        f"{len(recs)} recordings from {folder}: "
        + ", ".join(f"{r.name} ({r.role})" for r in recs)
        + f". The main milling session is {results['main']}; its map is map.h5. The pipeline took "
        f"{results['seconds']:.1f} s."
    )
    cal = results.get("calibration")
    pivot = next((r for r in recs if r.role == "pivot"), None)
    if cal is not None:
        doc.heading("Tool calibration (pivot)")
        rows = [
            ["tip offset (mm, flange frame)", ", ".join(f"{x:.3f}" for x in cal["tip_offset_mm"])],
            ["pivot (mm, base frame)", ", ".join(f"{x:.3f}" for x in cal["pivot_mm"])],
            ["RMS residual (mm)", f"{cal['rms_mm']:.3f}"],
            ["poses used / total", f"{cal['poses_used']} / {cal.get('poses_total', '?')}"],
            ["blueprint", blueprint],
        ]
        if "improvement_mm" in cal:
            rows.append(["change from the blueprint (mm)", f"{cal['improvement_mm']:.3f}"])
        if pivot is not None and pivot.truth is not None:
            t = read_truth(pivot.truth)
            err = float(np.linalg.norm(np.asarray(cal["tip_offset_mm"]) - t.tip_offset_mm))
            rows.append(["true tip offset (synthetic truth)", ", ".join(f"{x:.3f}" for x in t.tip_offset_mm)])
            rows.append(["calibration error (mm)", f"{err:.3f}"])
            summary["calibration_error_mm"] = err
        doc.table(["", "value"], rows)
        summary["tip_offset_mm"] = cal["tip_offset_mm"]
        if (out / "fig-pivot.png").exists():
            doc.figure(out / "fig-pivot.png", "Pivot calibration: residual per pose")
    comp = results.get("compliance")
    if comp is not None:
        doc.heading("Compliance")
        c = comp["compliance_mm_per_n"]
        rows = [
            ["compliance per tool axis (mm/N)", ", ".join(f"{x:.4f}" for x in c)],
            ["R² per axis", ", ".join(f"{x:.4f}" for x in comp["r2"])],
            ["largest off-diagonal / diagonal", f"{comp.get('offdiag_ratio_max')}"],
            [
                "position error before / after (mm, max)",
                f"{comp['error_before_mm']:.3f} / {comp['error_after_mm']:.3f}",
            ],
        ]
        doc.table(["", "value"], rows)
        summary["compliance_mm_per_n"] = c
        if (out / "fig-compliance.png").exists():
            doc.figure(out / "fig-compliance.png", "Compliance: deflection against force per axis, with the fit")
    for r in (r for r in recs if r.role == "milling"):
        res = results["sessions"][r.name]
        d = out / r.name
        s: dict[str, Any] = {
            "map": str(d / "map.h5"),
            "trained_on": res["trained_on"],
            "voxels_known": res["build"]["voxels_known"],
        }
        doc.heading(f"Milling session {r.name}")
        doc.text(
            f"Classifiers trained on {', '.join(res['trained_on'])}"
            + (
                " (the same recording: no held-out test)"
                if res["trained_on"] == [r.name]
                else " and applied to this held-out recording"
            )
            + "."
        )
        for sensor in ("force", "audio"):
            ev = res.get(f"eval_{sensor}")
            if ev is not None:
                s[f"{sensor}_accuracy"] = ev["accuracy"]
                p = confusion_png(
                    out / f"fig-{r.name}-{sensor}-confusion.png",
                    np.asarray(ev["confusion"]),
                    list(ev["labels"]),
                    f"{r.name}: {sensor} classifier (accuracy {ev['accuracy']:.3f})",
                )
                doc.figure(p, f"{sensor} classifier on {r.name}: confusion matrix (rows truth)")
        if "per_sensor" in res:
            rows = []
            s["per_sensor"] = {}
            for sensor, timeline in (("force", "force.h5"), ("audio", "audio.h5"), ("fused", "classes.h5")):
                ev = _on_map_labels(d / timeline, r.truth)
                recall = {k: v["recall"] for k, v in ev["per_class"].items()}
                sc = res["per_sensor"][sensor]
                s["per_sensor"][sensor] = {
                    "accuracy": ev["accuracy"],
                    "recall": recall,
                    "ptm": {k: sc["ptm"][k] for k in ("correct", "incorrect")},
                    "tfm": {k: sc["tfm"][k] for k in ("correct", "incorrect")},
                }
                rows.append(
                    [
                        sensor,
                        f"{ev['accuracy']:.3f}",
                        ", ".join(f"{k} {v:.2f}" for k, v in recall.items() if v is not None),
                        _sc(sc["ptm"]),
                        _sc(sc["tfm"]),
                    ]
                )
            doc.text(
                "What each sensor adds: each timeline on the map's labels (force off/air -> empty, audio "
                "motion/resonance -> unknown, counted as wrong) against the true contact state, with the "
                "recall per class, and the map built from that timeline alone."
            )
            doc.table(["timeline", "accuracy", "recall per class", "map PTM", "map TFM"], rows)
        fused = res.get("eval_fused")
        if fused is not None:
            s["fused_accuracy"] = fused["accuracy"]
            p = confusion_png(
                out / f"fig-{r.name}-fused-confusion.png",
                np.asarray(fused["confusion"]),
                list(fused["labels"]),
                f"{r.name}: fused timeline on the map's labels (accuracy {fused['accuracy']:.3f})",
            )
            doc.figure(p, "fused contact-state timeline against the true contact state")
        if "score" in res:
            truth = read_truth(r.truth)
            sc = res["score"]
            s["ptm"] = {k: sc["ptm"][k] for k in ("correct", "incorrect")}
            s["tfm"] = {k: sc["tfm"][k] for k in ("correct", "incorrect")}
            err = _errors(d / "map.h5", truth)
            if err is not None:
                s["tip_error_mm"] = err
            # The simulation's own ground-truth sensor, on the same grid: what perfect classifiers
            # and perfect localisation would give.
            built = read_map(d / "map.h5").map
            grid, labels, vols = read_volumes(r.truth)
            path = truth.arrays["path"]
            ref = ground_truth_sensor_map(grid, labels, built.settings, path["t_ns"], path["tip_mm"], path["reading"])
            write_map(d / "reference-map.h5", ref, Provenance.capture({"reference": "ground-truth sensor"}, [r.truth]))
            rp, rt = score_views(ref, vols["initial"], vols["final"])
            s["reference"] = {
                "ptm": {"correct": rp.correct, "incorrect": rp.incorrect},
                "tfm": {"correct": rt.correct, "incorrect": rt.incorrect},
            }
            rows = [
                [
                    "recorded logs (calibrated, deflection corrected)",
                    _sc(s["ptm"]),
                    _sc(s["tfm"]),
                    f"{err['mean']:.3f} / {err['max']:.3f}" if err else "–",
                ],
                [
                    "simulation's own ground-truth sensor",
                    _sc(s["reference"]["ptm"]),
                    _sc(s["reference"]["tfm"]),
                    "0 / 0",
                ],
            ]
            s["ablation"] = {}
            for name, ab in res["ablation"].items():
                e = _errors(ab["map"], truth)
                s["ablation"][name] = {
                    "ptm": {k: ab["score"]["ptm"][k] for k in ("correct", "incorrect")},
                    "tfm": {k: ab["score"]["tfm"][k] for k in ("correct", "incorrect")},
                    "tip_error_mm": e,
                }
                rows.append(
                    [
                        name,
                        _sc(ab["score"]["ptm"]),
                        _sc(ab["score"]["tfm"]),
                        f"{e['mean']:.3f} / {e['max']:.3f}" if e else "–",
                    ]
                )
            doc.text(
                "PTM against the initial and TFM against the final environment (correct / incorrect known "
                "voxels, and the share correct: the maps know different voxels, so compare shares), and the "
                "tip-position error against the synthetic truth (mean / max, mm). The ablation replaces the "
                "calibrated tip offset by the blueprint, or leaves out the deflection correction, as in the "
                "paper's Section V (2.1 mm from calibration, 2.0 -> 0.2 mm from deflection correction)."
            )
            doc.table(["map", "PTM", "TFM", "tip error (mm)"], rows)
        for p, caption in _session_figures(out, r.name, d / "map.h5", r.truth):
            doc.figure(p, caption)
        summary["sessions"][r.name] = s
    doc.heading("Steps (each can be re-run alone on the files in this folder)")
    doc.code("\n".join(results["steps"]))
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2, default=str) + "\n")
    doc.write(out / "report.md", out / "report.html")
    return summary
