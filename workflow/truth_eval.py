"""What the pipeline measures where a recording has a ground truth (synthetic ``truth.h5``):
tip-position errors, timelines on the map's labels against the true contact state, and the
map of the simulation's own ground-truth sensor. Real recordings have none of this; the
pipeline then says what it could not evaluate."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.mapping.grid import Grid
from lmaps.workflow._step import StepResult, internal

__all__ = [
    "Counts",
    "MapError",
    "ReferenceScores",
    "TimelineOnMap",
    "TipError",
    "map_errors",
    "reference_map",
    "timeline_on_map",
    "tip_error",
]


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
    t_max_ns: int | None = internal(None)  # when the largest error happened (ns on the recordings' clock)


@dataclass(frozen=True)
class TimelineOnMap(StepResult):
    """A timeline mapped onto the map's labels, against the true contact state."""

    accuracy: float
    recall: dict[str, float | None]


def tip_error(map_path: Path, truth_path: Path, rows: int = 1 << 18) -> TipError | None:
    """Tip errors of a built map (its ``/timeline``) against the truth's trajectory, both read
    in blocks of ``rows`` (their size grows with the recording; both are in time order), each
    entry interpolated between the same two trajectory samples as from the whole arrays."""
    from lmaps.building.evaluation import tip_errors
    from lmaps.errors import FormatError
    from lmaps.formats.map_file import timeline_blocks
    from lmaps.formats.truth_file import truth_blocks

    truth = truth_blocks(truth_path, "trajectory", ("t_ns", "true_tip_mm"), rows)
    buf_t = np.zeros(0, np.int64)
    buf_tip = np.zeros((0, 3))
    t_first: int | None = None
    exhausted = False
    last_t = np.iinfo(np.int64).min
    n, total, squares, worst, t_worst = 0, 0.0, 0.0, -1.0, 0
    for block in timeline_blocks(map_path, ("t_ns", "positions_mm"), rows):
        t, tips = block["t_ns"], block["positions_mm"]
        if t.size == 0:
            continue
        if np.any(np.diff(t) < 0) or t[0] < last_t:
            raise FormatError(f"{map_path}: the map's /timeline is not in time order")
        last_t = int(t[-1])
        while not exhausted and (buf_t.size == 0 or buf_t[-1] < t[-1]):
            got = next(truth, None)
            if got is None:
                exhausted = True
                break
            if t_first is None and got["t_ns"].size:
                t_first = int(got["t_ns"][0])
            buf_t = np.concatenate([buf_t, got["t_ns"]])
            buf_tip = np.concatenate([buf_tip, got["true_tip_mm"]])
        if t_first is None or buf_t.size == 0:
            return None
        inside = (t >= t_first) & (t <= buf_t[-1])
        if inside.any():
            e = tip_errors(t[inside], tips[inside], buf_t, buf_tip, origin_ns=t_first)
            k = int(np.argmax(e))
            if e[k] > worst:
                worst, t_worst = float(e[k]), int(t[inside][k])
            n, total, squares = n + e.size, total + float(e.sum()), squares + float(np.sum(e**2))
        keep = max(int(np.searchsorted(buf_t, t[-1], side="right")) - 1, 0)  # the sample at or before the last entry
        buf_t, buf_tip = buf_t[keep:], buf_tip[keep:]
    if n == 0:
        return None
    return TipError(total / n, worst, float(np.sqrt(squares / n)), t_worst)


@dataclass(frozen=True)
class MapError:
    """The known voxels of one view whose truth is ``truth`` but that the map shows as
    ``shown``: how many, their share of the view's incorrect voxels, and where (the box of
    their voxels' edges, mm in the base frame, and the median of their centres)."""

    truth: str
    shown: str
    voxels: int
    share: float
    lo_mm: tuple[float, float, float]
    hi_mm: tuple[float, float, float]
    median_mm: tuple[float, float, float]


def map_errors(map_path: Path, truth_path: Path, top: int = 3) -> tuple[tuple[MapError, ...], tuple[MapError, ...]]:
    """The ``top`` commonest (truth, shown) disagreements of the PTM against the initial and
    of the TFM against the final environment, over the known voxels; () where the truth's
    grid is not the map's."""
    from lmaps.formats.map_file import read_map, read_volumes
    from lmaps.mapping.views import project

    m = read_map(map_path).map
    grid, _, vols = read_volumes(truth_path)
    if grid != m.grid:
        return (), ()
    h = m.histories()
    names = m.labels.names
    ptm, tfm = (
        _errors(project(h, view).reshape(-1), vols[truth].reshape(-1), m.grid, tuple(names), top)
        for view, truth in (("ptm", "initial"), ("tfm", "final"))
    )
    return ptm, tfm


def _errors(
    shown: NDArray[np.uint8], truth: NDArray[np.uint8], grid: Grid, names: tuple[str, ...], top: int
) -> tuple[MapError, ...]:
    n = len(names)
    wrong = np.flatnonzero((shown != 0) & (truth != 0) & (shown != truth))
    if wrong.size == 0:
        return ()
    pair = truth[wrong].astype(np.int64) * n + shown[wrong].astype(np.int64)
    counts = np.bincount(pair, minlength=n * n)
    origin = np.asarray(grid.origin_mm)
    voxel = float(grid.voxel_mm)
    ijk = np.column_stack(np.unravel_index(wrong, grid.shape))
    out = []
    for p in np.argsort(-counts, kind="stable")[:top]:
        if counts[p] == 0:
            break
        sel = ijk[pair == p]
        lo = origin + sel.min(axis=0) * voxel
        hi = origin + (sel.max(axis=0) + 1) * voxel
        med = origin + (np.median(sel, axis=0) + 0.5) * voxel
        out.append(MapError(names[p // n], names[p % n], int(counts[p]), float(counts[p] / wrong.size),
                            _vec3(lo), _vec3(hi), _vec3(med)))
    return tuple(out)


def _vec3(v: NDArray[np.float64]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def timeline_on_map(timeline: Path, truth: Path) -> TimelineOnMap:
    """A timeline on the map's labels (force off/air -> empty, audio motion/resonance ->
    unknown, counted as wrong) against the truth's contact channel."""
    from lmaps.building.build import map_labels
    from lmaps.formats.labels_file import read_intervals
    from lmaps.formats.timeline_file import read_timeline_info, timeline_blocks
    from lmaps.mapping.labels import LabelTable
    from lmaps.sensing.fusion import TRUTH_TO_MAP
    from lmaps.sensing.metrics import Evaluation

    table = LabelTable.default()
    sensor = read_timeline_info(timeline).sensor
    iv = read_intervals(truth, "contact")
    lut = np.array([table.code(TRUTH_TO_MAP.get(n, n)) for n in iv.names] + [-1], dtype=np.int64)
    names = table.names[1:]
    ev = Evaluation.from_predictions(np.zeros(0, np.int64), np.zeros(0, np.int64), names)
    for block in timeline_blocks(timeline):  # block by block: the counts add up
        pred = map_labels(block, sensor, table).astype(np.int64)
        y = lut[iv.codes_at(block.t_ns).astype(np.int64)]
        ok = y >= 0
        ev = ev + Evaluation.from_predictions(y[ok] - 1, pred[ok] - 1, names)
    report = ev.report()
    return TimelineOnMap(float(report["accuracy"]), {k: v["recall"] for k, v in report["per_class"].items()})


@dataclass(frozen=True)
class ReferenceScores:
    """The ground-truth sensor's map: PTM and TFM counts, and the PTM by its reading votes."""

    ptm: Counts
    tfm: Counts
    ptm_votes: Counts


def reference_map(map_path: Path, truth_path: Path, output: Path, command_line: str) -> ReferenceScores:
    """The map of the simulation's own ground-truth sensor on the built map's grid and
    settings, with its reading votes (issue 17: the reference sensor's map the same way),
    written to ``output``; its scores."""
    from lmaps.building.evaluation import ground_truth_sensor_map, score_views
    from lmaps.formats.map_file import read_map, read_volumes, write_map
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.truth_file import read_truth
    from lmaps.mapping.votes import count_votes, vote_labels
    from lmaps.scoring import score
    from lmaps.simulation.paths import motion_directions

    built = read_map(map_path).map
    grid, labels, vols = read_volumes(truth_path)
    path = read_truth(truth_path, arrays=("path",)).arrays["path"]
    ref = ground_truth_sensor_map(grid, labels, built.settings, path["t_ns"], path["tip_mm"], path["reading"])
    directions = motion_directions(path["tip_mm"]) if built.settings.directional else None
    votes = count_votes(ref.stencils, len(labels.names), path["reading"], path["tip_mm"], directions)
    write_map(output, ref, Provenance.capture({"reference": "ground-truth sensor"}, [truth_path], command_line),
              votes=votes)
    p, t = score_views(ref, vols["initial"], vols["final"])
    v = score(vote_labels(votes, labels).reshape(grid.shape), np.asarray(vols["initial"]), labels)
    return ReferenceScores(Counts(p.correct, p.incorrect), Counts(t.correct, t.incorrect),
                           Counts(v.correct, v.incorrect))


def votes_score(map_path: Path, truth_path: Path) -> Counts:
    """The reading votes' PTM of the map (from its /timeline) against the truth's initial
    environment (issue 17: the projection beside the paper's PTM)."""
    from lmaps.formats.map_file import read_map, read_volumes
    from lmaps.scoring import check_same_grid, check_same_labels, score
    from lmaps.workflow.maps import vote_view

    m = read_map(map_path).map
    grid, labels, vols = read_volumes(truth_path)
    check_same_grid(grid, m.grid, str(truth_path), str(map_path))
    check_same_labels(labels, m.labels, str(truth_path), str(map_path))
    s = score(vote_view(map_path, m).reshape(m.grid.shape), np.asarray(vols["initial"]), m.labels)
    return Counts(s.correct, s.incorrect)
