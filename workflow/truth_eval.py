"""What the pipeline measures where a recording has a ground truth (synthetic ``truth.h5``):
tip-position errors, timelines on the map's labels against the true contact state, and the
map of the simulation's own ground-truth sensor. Real recordings have none of this; the
pipeline then says what it could not evaluate."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lmaps.workflow._step import StepResult

__all__ = ["Counts", "TimelineOnMap", "TipError", "reference_map", "timeline_on_map", "tip_error"]


@dataclass(frozen=True)
class Counts:
    """Correct and incorrect known voxels of one view."""

    correct: int
    incorrect: int

    @property
    def share(self) -> float:
        known = self.correct + self.incorrect
        return self.correct / known if known else 0.0


@dataclass(frozen=True)
class TipError(StepResult):
    """Distance (mm) from the map's tips to the true tips at the same times."""

    mean: float
    max: float
    rms: float


@dataclass(frozen=True)
class TimelineOnMap(StepResult):
    """A timeline mapped onto the map's labels, against the true contact state."""

    accuracy: float
    recall: dict[str, float | None]


def tip_error(map_path: Path, truth_path: Path) -> TipError | None:
    """Tip errors of a built map (its ``/timeline``) against the truth's trajectory."""
    from lmaps.building.evaluation import tip_errors
    from lmaps.formats.map_file import read_timeline
    from lmaps.formats.truth_file import read_truth

    traj = read_truth(truth_path).arrays.get("trajectory", {})
    if "true_tip_mm" not in traj:
        return None
    tl = read_timeline(map_path)
    t = tl["t_ns"]
    inside = (t >= traj["t_ns"][0]) & (t <= traj["t_ns"][-1])
    if not inside.any():
        return None
    e = tip_errors(t[inside], tl["positions_mm"][inside], traj["t_ns"], traj["true_tip_mm"])
    return TipError(float(e.mean()), float(e.max()), float(np.sqrt(np.mean(e**2))))


def timeline_on_map(timeline: Path, truth: Path) -> TimelineOnMap:
    """A timeline on the map's labels (force off/air -> empty, audio motion/resonance ->
    unknown, counted as wrong) against the truth's contact channel."""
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
    ev = Evaluation.from_predictions(y[ok] - 1, pred[ok] - 1, table.names[1:])
    report = ev.report()
    return TimelineOnMap(float(report["accuracy"]), {k: v["recall"] for k, v in report["per_class"].items()})


def reference_map(map_path: Path, truth_path: Path, output: Path, command_line: str) -> tuple[Counts, Counts]:
    """The map of the simulation's own ground-truth sensor on the built map's grid and
    settings, written to ``output``; its (PTM, TFM) counts."""
    from lmaps.building.evaluation import ground_truth_sensor_map, score_views
    from lmaps.formats.map_file import read_map, read_volumes, write_map
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.truth_file import read_truth

    built = read_map(map_path).map
    grid, labels, vols = read_volumes(truth_path)
    path = read_truth(truth_path).arrays["path"]
    ref = ground_truth_sensor_map(grid, labels, built.settings, path["t_ns"], path["tip_mm"], path["reading"])
    write_map(output, ref, Provenance.capture({"reference": "ground-truth sensor"}, [truth_path], command_line))
    p, t = score_views(ref, vols["initial"], vols["final"])
    return Counts(p.correct, p.incorrect), Counts(t.correct, t.incorrect)
