"""Evaluation: confusion matrices, per-class precision/recall/F1, leave-one-recording-out.

Two entry points for leave-one-recording-out share one fold loop (:func:`_folds`), so the
held-out recording is never in its fold's training set: :func:`leave_one_out` on
per-recording feature arrays with a ``fit_predict`` callable, and :func:`cross_validate` on
recordings with a ``train`` callable that refits a whole classifier (features, labels, model)
per fold, each held-out recording then scored by :func:`evaluate`.

Conventions: ``truth`` holds class indices 0..K-1 (unlabelled samples are left out before);
``pred`` holds class indices or -1 for *rejected* (unknown). The confusion matrix has rows =
truth and columns = predicted over the K classes; rejected samples are counted per truth
class in ``rejected`` and count as errors in the accuracy and the recall.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import ClassifierError
from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier, LabelStats, label_features
from lmaps.sensing.timeline import Intervals

Classifier = ForceClassifier | AudioClassifier


@dataclass(frozen=True)
class Evaluation:
    """confusion : (K, K) int64 rows truth, columns predicted; rejected : (K,) int64."""

    names: tuple[str, ...]
    confusion: NDArray[np.int64]
    rejected: NDArray[np.int64]

    @classmethod
    def from_predictions(cls, truth: NDArray[np.integer], pred: NDArray[np.integer],
                         names: tuple[str, ...]) -> Evaluation:
        t = np.asarray(truth, dtype=np.int64)
        p = np.asarray(pred, dtype=np.int64)
        if t.shape != p.shape:
            raise ClassifierError(f"{t.size} truths for {p.size} predictions")
        K = len(names)
        if t.size and (t.min() < 0 or t.max() >= K or p.max() >= K or p.min() < -1):
            raise ClassifierError("truth or predicted codes outside the class table")
        ok = p >= 0
        conf = np.bincount(t[ok] * K + p[ok], minlength=K * K).reshape(K, K)
        rej = np.bincount(t[~ok], minlength=K)
        return cls(tuple(names), conf.astype(np.int64), rej.astype(np.int64))

    def __add__(self, other: Evaluation) -> Evaluation:
        if other.names != self.names:
            raise ClassifierError("cannot add evaluations over different classes")
        return Evaluation(self.names, self.confusion + other.confusion, self.rejected + other.rejected)

    @property
    def support(self) -> NDArray[np.int64]:
        out: NDArray[np.int64] = self.confusion.sum(axis=1) + self.rejected
        return out

    @property
    def accuracy(self) -> float:
        n = int(self.support.sum())
        return float(np.trace(self.confusion) / n) if n else float("nan")

    def per_class(self) -> dict[str, dict[str, float | int | None]]:
        diag = np.diag(self.confusion).astype(np.float64)
        predicted = self.confusion.sum(axis=0)
        out: dict[str, dict[str, float | int | None]] = {}
        for k, name in enumerate(self.names):
            prec = diag[k] / predicted[k] if predicted[k] else None
            rec = diag[k] / self.support[k] if self.support[k] else None
            f1 = (2 * prec * rec / (prec + rec) if prec is not None and rec is not None
                  and prec + rec > 0 else (0.0 if prec is not None and rec is not None else None))
            out[name] = {"precision": None if prec is None else float(prec),
                         "recall": None if rec is None else float(rec),
                         "f1": None if f1 is None else float(f1),
                         "support": int(self.support[k]), "rejected": int(self.rejected[k])}
        return out

    def report(self) -> dict[str, Any]:
        """The JSON document of ``eval`` (accuracy, labels, confusion, per_class, ...)."""
        return {"accuracy": self.accuracy, "labels": list(self.names),
                "confusion": self.confusion.tolist(), "rejected": self.rejected.tolist(),
                "per_class": self.per_class(), "samples": int(self.support.sum())}


Fold = tuple[NDArray[np.floating], NDArray[np.integer]]


def _folds(n: int, run: Callable[[list[int], int], Evaluation]) -> tuple[Evaluation, list[float]]:
    """For each recording i: ``run(others, i)`` with ``others`` = every index but i; summed."""
    if n < 2:
        raise ClassifierError("leave-one-recording-out needs at least two recordings")
    total: Evaluation | None = None
    accs = []
    for i in range(n):
        ev = run([j for j in range(n) if j != i], i)
        accs.append(ev.accuracy)
        total = ev if total is None else total + ev
    assert total is not None
    return total, accs


def leave_one_out(folds: Sequence[Fold], names: tuple[str, ...],
                  fit_predict: Callable[[NDArray[np.floating], NDArray[np.integer],
                                         NDArray[np.floating]], NDArray[np.integer]],
                  ) -> tuple[Evaluation, list[float]]:
    """Leave-one-recording-out: train on all recordings but one, test on it, for each.

    Neighbouring frames of one recording are not independent, so the folds are recordings.
    Returns the summed evaluation and each fold's accuracy.
    """
    def run(train: list[int], i: int) -> Evaluation:
        Xs = np.concatenate([folds[j][0] for j in train])
        ys = np.concatenate([folds[j][1] for j in train])
        return Evaluation.from_predictions(folds[i][1], fit_predict(Xs, ys, folds[i][0]), names)

    return _folds(len(folds), run)


def evaluate(clf: Classifier, logs: Sequence[Any], truths: Sequence[Intervals]
             ) -> tuple[Evaluation, list[float], LabelStats]:
    """Score a classifier on labelled recordings (force or audio logs or streams, as ``clf`` needs).

    Only feature vectors whose whole span carries one label the classifier knows are scored
    (:func:`~lmaps.sensing.classifiers.label_features`); rejected ones count as errors.
    Returns the summed evaluation, each recording's accuracy and what labelling left out.
    """
    names = clf.model.names
    total: Evaluation | None = None
    accs, stats = [], LabelStats()
    for log, truth in zip(logs, truths, strict=True):
        ev = Evaluation.from_predictions(np.zeros(0, np.int64), np.zeros(0, np.int64), names)
        for f in clf.iter_features(log):  # a long recording in blocks
            pred, _ = clf.predict(f.values)
            y, st = label_features(f, truth, names)
            stats += st
            ok = y >= 0
            ev = ev + Evaluation.from_predictions(y[ok], pred[ok], names)
        accs.append(ev.accuracy)
        total = ev if total is None else total + ev
    if total is None:
        raise ClassifierError("nothing to evaluate: no recordings")
    return total, accs, stats


def cross_validate(logs: Sequence[Any], truths: Sequence[Intervals],
                   train: Callable[[list[Any], list[Intervals]], Classifier],
                   ) -> tuple[Evaluation, list[float]]:
    """Leave-one-recording-out on recordings: for each, ``train`` a classifier on all the
    others (its features, labels and model refitted from them alone), then :func:`evaluate`
    it on the held-out one. Returns the summed evaluation and each fold's accuracy."""
    if len(logs) != len(truths):
        raise ClassifierError(f"{len(logs)} recordings for {len(truths)} label sets")

    def run(others: list[int], i: int) -> Evaluation:
        clf = train([logs[j] for j in others], [truths[j] for j in others])
        return evaluate(clf, [logs[i]], [truths[i]])[0]

    return _folds(len(logs), run)
