"""What a hard classifier's answer says about the state: its held-out confusion, for the HMM.

The audio classifier (nearest neighbours) gives a label, not a posterior; a hidden Markov
model over the contact states (:mod:`lmaps.sensing.hmm`) can still smooth it if it knows
P(answer j | state i), the classifier's confusion on data it was not fitted to. Measured by
cross-validation over the training recordings: each recording's answers from a model fitted
to the others (what a model meets on a recording it has not seen), a fold whose other
recordings lack a class left out; where no fold can be fitted (a single recording, or a class
only one recording shows), two folds of alternating blocks of :data:`BLOCK_S` seconds over all
recordings, so that neighbouring frames, near copies of each other, do not score one another.
Counted with one added to every cell (a confusion never seen is rare, not impossible).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import ClassifierError, InputError
from lmaps.sensing.features import Features
from lmaps.sensing.timeline import Intervals

__all__ = ["BLOCK_S", "emission_likelihoods", "held_out_confusion"]

F64 = NDArray[np.float64]
Rows = Callable[[], Iterator[tuple[NDArray[np.float64], NDArray[np.int16]]]]

BLOCK_S = 10.0  # the folds within recordings: alternating blocks this long


def held_out_confusion(
    features: Callable[[Any], Iterable[Features]],
    label: Callable[[Features, Intervals], NDArray[np.int16]],
    logs: Sequence[Any],
    truths: Sequence[Intervals],
    n_classes: int,
    fit: Callable[[Rows], Callable[[NDArray[np.float64]], NDArray[np.int16]]],
) -> F64 | None:
    """(K, K) P(answer j | true i) of the models ``fit`` makes (from labelled rows; the model
    a function of feature rows to class indices, -1 rejected), each scored on the rows it was
    not fitted to (see the module notes). Rejected answers are not counted. A fold whose rows
    cannot be fitted (a class missing) is left out; None if every fold is."""
    block_ns = int(BLOCK_S * 1e9)
    for by_recording in (True, False) if len(logs) >= 2 else (False,):

        def rows(fold: int, held: bool, by_recording: bool = by_recording) -> Iterator[tuple[F64, NDArray[np.int16]]]:
            for i, (log, truth) in enumerate(zip(logs, truths, strict=True)):
                for f in features(log):
                    codes = label(f, truth)
                    which = np.full(len(codes), i) if by_recording else (f.t_ns // block_ns) % 2
                    keep = (codes >= 0) & ((which == fold) == held)
                    if keep.any():
                        yield np.asarray(f.values[keep], np.float64), codes[keep]

        counts = np.ones((n_classes, n_classes))
        scored = 0
        for k in range(len(logs) if by_recording else 2):
            try:
                predict = fit(lambda k=k: rows(k, held=False))  # type: ignore[misc]
            except ClassifierError:  # the other folds lack a class (or hold nothing)
                continue
            scored += 1
            for X, y in rows(k, held=True):
                got = predict(X).astype(np.int64)
                ok = got >= 0
                np.add.at(counts, (y[ok].astype(np.int64), got[ok]), 1.0)
        if scored:
            out: F64 = counts / counts.sum(axis=1, keepdims=True)
            return out
    return None


def emission_likelihoods(confusion: F64, answers: NDArray[np.integer], valid: NDArray[np.bool_]) -> F64:
    """(N, K) P(answer | state k) for each answer (class index); a rejected answer (-1) or
    invalid features give a row of NaN (no evidence for the HMM)."""
    c = np.asarray(confusion, dtype=np.float64)
    a = np.asarray(answers, dtype=np.int64)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or (a.size and a.max() >= c.shape[1]):
        raise InputError(f"a (K, K) confusion and answers below K needed, got {c.shape} and max {a.max(initial=-1)}")
    out: F64 = c[:, np.maximum(a, 0)].T.copy()
    out[(a < 0) | ~np.asarray(valid, dtype=bool)] = np.nan
    return out
