"""Scoring maps against ground truth (paper, Section V; paper-notes.md "Scoring").

Counted voxels are the *known* ones (a view that is not unknown). A counted voxel is correct
when its view equals the truth: PTM against the initial environment, TFM against the final.
:func:`score_map` is the one place that does this for a map; :func:`score` scores one view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN, LabelTable
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import VoxelMap

__all__ = ["MapScore", "Score", "check_same_grid", "check_same_labels", "score", "score_map"]


@dataclass(frozen=True)
class Score:
    """correct / incorrect counts over known voxels, and the confusion matrix.

    confusion : (L, L) int64, rows truth, columns the map's view (known voxels only)
    """

    correct: int
    incorrect: int
    known: int
    total: int
    confusion: NDArray[np.int64]
    labels: tuple[str, ...]

    @property
    def known_share(self) -> float:
        return self.known / self.total if self.total else 0.0

    def as_dict(self) -> dict[str, object]:
        return {
            "correct": self.correct,
            "incorrect": self.incorrect,
            "known": self.known,
            "total": self.total,
            "known_share": self.known_share,
            "labels": list(self.labels),
            "confusion": self.confusion.tolist(),
        }


@dataclass(frozen=True)
class MapScore:
    """A map's PTM scored against the initial and its TFM against the final environment;
    a view is None where that truth volume was not given."""

    ptm: Score | None
    tfm: Score | None

    def pair(self) -> tuple[Score, Score]:
        """(ptm, tfm), both required."""
        if self.ptm is None or self.tfm is None:
            raise InputError("scoring needs both the initial and the final truth volume")
        return self.ptm, self.tfm


def score(view: NDArray[np.uint8], truth: NDArray[np.uint8], labels: LabelTable) -> Score:
    """Score one view (any shape) against a truth volume of the same shape and labels."""
    if view.shape != truth.shape:
        raise InputError(f"view shape {view.shape} differs from truth shape {truth.shape}")
    v = view.ravel().astype(np.int64)
    g = truth.ravel().astype(np.int64)
    n = len(labels)
    if v.size and (v.max() >= n or g.max() >= n or g.min() < 0):
        raise InputError(f"labels outside the table of {n} labels in view or truth")
    known = v != UNKNOWN
    conf = np.bincount(g[known] * n + v[known], minlength=n * n).reshape(n, n)
    correct = int(np.trace(conf))
    k = int(known.sum())
    return Score(correct, k - correct, k, int(v.size), conf, labels.names)


def _grid_text(g: Grid) -> str:
    return f"{g.shape} at {g.voxel_mm} mm from {g.origin_mm}"


def check_same_grid(truth: Grid, grid: Grid, truth_name: str = "the truth", map_name: str = "the map") -> None:
    """Refuse a truth on another grid (origin, voxel size or shape) than the map's."""
    if truth.shape != grid.shape or truth.voxel_mm != grid.voxel_mm or truth.origin_mm != grid.origin_mm:
        raise InputError(
            f"{truth_name}: truth grid {_grid_text(truth)} does not match the grid of {map_name}, "
            f"{_grid_text(grid)}"
        )


def check_same_labels(
    truth: LabelTable, labels: LabelTable, truth_name: str = "the truth", map_name: str = "the map"
) -> None:
    """Refuse a truth whose label table gives other names or other codes than the map's."""
    if truth.names == labels.names:
        return
    how = "the same names with other codes" if set(truth.names) == set(labels.names) else "other names"
    raise InputError(
        f"{truth_name}: truth labels {list(truth.names)} differ from the labels of {map_name}, "
        f"{list(labels.names)} ({how})"
    )


def score_map(
    m: VoxelMap,
    initial: NDArray[np.uint8] | None = None,
    final: NDArray[np.uint8] | None = None,
    *,
    truth_grid: Grid | None = None,
    truth_labels: LabelTable | None = None,
    truth_name: str = "the truth",
    map_name: str = "the map",
) -> MapScore:
    """Score ``m``: its PTM against ``initial``, its TFM against ``final`` (label volumes of
    shape ``m.grid.shape``, codes of ``m.labels``).

    ``truth_grid`` and ``truth_labels`` describe the truth (default: the map's own); a truth
    on another grid or with another label table is refused with an InputError naming
    ``truth_name`` and ``map_name`` (e.g. the two files).
    """
    check_same_grid(truth_grid or m.grid, m.grid, truth_name, map_name)
    check_same_labels(truth_labels or m.labels, m.labels, truth_name, map_name)
    h = m.histories()
    out: dict[str, Score | None] = {"ptm": None, "tfm": None}
    for view, truth in (("ptm", initial), ("tfm", final)):
        if truth is not None:
            if truth.shape != m.grid.shape:
                raise InputError(
                    f"{truth_name}: truth volume of shape {truth.shape}, the grid of {map_name} is {m.grid.shape}"
                )
            out[view] = score(project(h, view).reshape(m.grid.shape), truth, m.labels)
    return MapScore(out["ptm"], out["tfm"])
