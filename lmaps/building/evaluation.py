"""What the pipeline measures against synthetic truth: tip-position errors and the map the
simulation builds from its own ground-truth sensor."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.voxel_map import MapSettings, VoxelMap
from lmaps.scoring import Score, score_map
from lmaps.simulation.paths import motion_directions


def tip_errors(
    t_ns: NDArray[np.int64],
    tips_mm: NDArray[np.float64],
    true_t_ns: NDArray[np.int64],
    true_tips_mm: NDArray[np.float64],
    origin_ns: int | None = None,
) -> NDArray[np.float64]:
    """(N,) distance (mm) from each tip to the true tip at the same time (linear interpolation).
    Times are taken relative to ``origin_ns`` (default: the first true time) in float64, so a
    slice of the true samples around ``t_ns`` gives the numbers of the whole."""
    origin = int(true_t_ns[0]) if origin_ns is None else origin_ns
    rel = (true_t_ns - origin).astype(np.float64)
    q = (t_ns - origin).astype(np.float64)
    true = np.column_stack([np.interp(q, rel, true_tips_mm[:, k]) for k in range(3)])
    err: NDArray[np.float64] = np.linalg.norm(tips_mm - true, axis=1)
    return err


def ground_truth_sensor_map(
    grid: Grid,
    labels: LabelTable,
    settings: MapSettings,
    t_ns: NDArray[np.int64],
    tips_mm: NDArray[np.float64],
    readings: NDArray[np.uint8],
) -> VoxelMap:
    """The map of the simulation's own sensor: true readings at the true tips of each step."""
    m = VoxelMap(grid, labels, settings)
    m.insert_batch(readings, (t_ns - t_ns[0]) * 1e-9, tips_mm, motion_directions(tips_mm))
    return m


def score_views(m: VoxelMap, initial: NDArray[np.uint8], final: NDArray[np.uint8]) -> tuple[Score, Score]:
    """(PTM, TFM) of ``m`` against the initial and final volumes: :func:`lmaps.scoring.score_map`."""
    return score_map(m, initial, final).pair()
