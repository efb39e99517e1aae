"""Scoring maps against ground truth (paper, Section V; paper-notes.md "Scoring").

Counted voxels are the *known* ones (a view that is not unknown). A counted voxel is correct
when its view equals the truth: PTM against the initial environment, TFM against the final.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.labels import UNKNOWN, LabelTable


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
