"""OUT/summary.csv: one row per milling recording (scores where scored, tip error, the
classifiers' accuracies, failed, seconds), beside summary.json; and the distribution of
those numbers over the recordings, for the report's "Over all recordings" section."""

from __future__ import annotations

import csv
import io
import statistics

from lmaps.workflow.pipeline_result import Distribution, PipelineResult, Spread

COLUMNS = (
    "recording", "failed", "voxels_known", "ptm_correct", "ptm_incorrect", "ptm_share", "tfm_correct",
    "tfm_incorrect", "tfm_share", "tip_error_mean_mm", "tip_error_max_mm", "force_accuracy", "audio_accuracy",
    "fused_accuracy", "seconds",
)


def summary_rows(r: PipelineResult) -> list[dict[str, object]]:
    """The rows of summary.csv, in the manifest's order of milling recordings (empty: n/a)."""
    seconds = dict(r.task_seconds)
    failed = dict(r.failed)
    rows: list[dict[str, object]] = []
    for s in r.sessions:
        acc = {sr.sensor: sr.evaluation.accuracy for sr in s.sensors if sr.evaluation is not None}
        row: dict[str, object] = {
            "recording": s.name, "failed": "", "voxels_known": s.build.voxels_known,
            "force_accuracy": acc.get("force", ""), "audio_accuracy": acc.get("audio", ""),
            "fused_accuracy": "" if s.fused_evaluation is None else s.fused_evaluation.accuracy,
            "seconds": round(seconds.get(f"train:{s.name}", 0.0) + seconds.get(f"milling:{s.name}", 0.0), 2),
        }
        for view, c in (("ptm", s.ptm), ("tfm", s.tfm)):
            if c is not None:
                row.update({f"{view}_correct": c.correct, f"{view}_incorrect": c.incorrect, f"{view}_share": c.share})
        if s.tip_error is not None:
            row.update({"tip_error_mean_mm": s.tip_error.mean, "tip_error_max_mm": s.tip_error.max})
        rows.append(row)
    rows += [{"recording": name, "failed": error} for name, error in failed.items()]
    return rows


def write_summary_csv(r: PipelineResult) -> None:
    from lmaps.formats._atomic import atomic_path

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(summary_rows(r))
    with atomic_path(r.output / "summary.csv") as tmp:
        tmp.write_text(buf.getvalue())


SPREAD_QUANTITIES = ("ptm_share", "tfm_share", "tip_error_mean_mm", "force_accuracy", "audio_accuracy",
                     "fused_accuracy")


def distribution(r: PipelineResult, milling: int) -> Distribution | None:
    """The spread over the ``milling`` recordings of the batch (None below 2): per quantity
    of summary.csv's rows that some recording has, its values and min / median / max."""
    if milling < 2:
        return None
    rows = [row for row in summary_rows(r) if not row["failed"]]
    spreads = []
    for q in SPREAD_QUANTITIES:
        have = [(str(row["recording"]), float(str(row[q]))) for row in rows if row.get(q, "") != ""]
        if have:
            values = tuple(v for _, v in have)
            spreads.append(Spread(q, tuple(n for n, _ in have), values, min(values), statistics.median(values),
                                  max(values)))
    scored = sum(1 for s in r.sessions if s.score is not None)
    return Distribution(scored, len(r.sessions) - scored, milling - len(r.sessions), tuple(spreads))
