"""Confusion matrices by hand, leave-one-recording-out, intervals, fusion onto the map."""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.errors import ClassifierError, InputError, LabelError
from lmaps.mapping.labels import LabelTable
from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, fuse, median_by_rank
from lmaps.sensing.metrics import Evaluation, leave_one_out
from lmaps.sensing.timeline import Intervals, Timeline


def test_confusion_and_scores_by_hand() -> None:
    truth = np.array([0, 0, 0, 1, 1, 2, 2, 2])
    pred = np.array([0, 0, 1, 1, -1, 2, 0, 2])
    ev = Evaluation.from_predictions(truth, pred, ("a", "b", "c"))
    assert ev.confusion.tolist() == [[2, 1, 0], [0, 1, 0], [1, 0, 2]]
    assert ev.rejected.tolist() == [0, 1, 0]
    assert ev.accuracy == pytest.approx(5 / 8)
    pc = ev.per_class()
    assert pc["a"]["precision"] == pytest.approx(2 / 3) and pc["a"]["recall"] == pytest.approx(2 / 3)
    assert pc["b"]["precision"] == pytest.approx(1 / 2) and pc["b"]["recall"] == pytest.approx(1 / 2)
    assert pc["c"]["precision"] == pytest.approx(1.0) and pc["c"]["recall"] == pytest.approx(2 / 3)
    assert pc["c"]["f1"] == pytest.approx(0.8)
    doc = ev.report()
    assert doc["labels"] == ["a", "b", "c"] and doc["samples"] == 8


def test_leave_one_recording_out_trains_without_the_held_out_recording() -> None:
    seen: list[int] = []

    def fit_predict(X: np.ndarray, y: np.ndarray, Xt: np.ndarray) -> np.ndarray:
        seen.append(X.shape[0])
        return np.full(Xt.shape[0], int(np.bincount(y).argmax()))  # majority class

    folds = [(np.zeros((3, 1)), np.array([0, 0, 0])), (np.zeros((2, 1)), np.array([1, 1])),
             (np.zeros((4, 1)), np.array([0, 1, 1, 1]))]
    ev, accs = leave_one_out(folds, ("a", "b"), fit_predict)
    assert seen == [6, 7, 5]
    # fold 0: trained on 1,1,0,1,1,1 -> predicts b: 0/3; fold 1: 0,0,0,0,1,1,1 -> a: 0/2;
    # fold 2: 0,0,0,1,1 -> a: 1/4
    assert accs == [0.0, 0.0, 0.25]
    assert ev.confusion.tolist() == [[1, 3], [5, 0]]
    with pytest.raises(ClassifierError, match="at least two"):
        leave_one_out(folds[:1], ("a", "b"), fit_predict)


def test_intervals_codes_at_over_and_from_events() -> None:
    iv = Intervals(np.array([0, 10, 30]), np.array([10, 20, 40]), np.array([0, 1, 0], np.int16),
                   ("x", "y"))
    assert iv.codes_at(np.array([-1, 0, 9, 10, 19, 20, 25, 30, 40])).tolist() == \
        [-1, 0, 0, 1, 1, -1, -1, 0, -1]
    assert iv.codes_over(np.array([0, 5, 12]), np.array([9, 12, 15])).tolist() == [0, -1, 1]
    ev = Intervals.from_events(np.array([0, 5, 7]), np.array([1, 0, 1], np.int16), ("x", "y"), 20)
    assert ev.t_end_ns.tolist() == [5, 7, 20]
    with pytest.raises(InputError, match="ends before it starts"):
        Intervals(np.array([5]), np.array([1]), np.array([0], np.int16), ("x",))


def test_intervals_from_runs_relabelled_events_and_totals() -> None:
    """The one Intervals record also serves the synthesis (runs of a sampled state) and the
    audio training (contact states renamed to audio classes, merged where two share one)."""
    from lmaps.sensing.vocabulary import CONTACT_TO_AUDIO, audio_classes_for

    iv = Intervals.from_runs(np.array([0, 10, 20, 30, 40]), np.array([0, 0, 1, 3, 2]), 50,
                             ("off", "air", "bone", "dura"))
    assert iv.t_start_ns.tolist() == [0, 20, 30, 40] and iv.t_end_ns.tolist() == [20, 30, 40, 50]
    assert iv.codes_at(np.array([5, 25, 35, 45, 50])).tolist() == [0, 1, 3, 2, -1]
    assert iv.total_ns() == {"off": 20, "air": 10, "bone": 10, "dura": 10}
    assert iv.events().t_ns.tolist() == [0, 20, 30, 40] and iv.events().names == iv.names
    heard = iv.relabelled(CONTACT_TO_AUDIO)
    assert heard.names == ("motion", "milling", "bone")
    assert [heard.names[c] for c in heard.codes] == ["motion", "milling", "milling", "bone"]
    assert heard.total_ns() == {"motion": 20, "milling": 20, "bone": 10}
    assert audio_classes_for(iv.names) == {"off": "motion", "air": "milling", "dura": "milling"}
    assert audio_classes_for(("motion", "milling", "bone")) == {}  # already audio classes
    assert audio_classes_for(("bone",)) == {}  # nothing audio hears differently
    assert audio_classes_for(("air", "cortical")) == {}  # the user's own vocabulary


def _tl(t: list[int], labels: list[str], names: tuple[str, ...]) -> Timeline:
    return Timeline(np.array(t, np.int64), np.array([names.index(n) for n in labels], np.int16),
                    np.ones(len(t), np.float32), names)


FORCE = ("unknown", "off", "air", "bone", "dura")
AUDIO = ("unknown", "motion", "milling", "bone", "resonance")


def test_fusion_follows_the_hierarchy_and_maps_onto_the_map_labels() -> None:
    ms = 1_000_000
    f = _tl([0, 10 * ms, 20 * ms, 30 * ms], ["air", "dura", "air", "off"], FORCE)
    a = _tl([5 * ms, 15 * ms, 25 * ms, 35 * ms], ["milling", "milling", "bone", "motion"], AUDIO)
    out = fuse([f, a], [FORCE_TO_MAP, AUDIO_TO_MAP], hold_s=0.1)
    assert out.names == LabelTable.default().names
    assert out.t_ns.tolist() == [0, 5 * ms, 10 * ms, 15 * ms, 20 * ms, 25 * ms, 30 * ms, 35 * ms]
    assert out.label_names() == ["empty", "empty", "dura", "dura", "empty", "bone", "bone", "empty"]


def test_fusion_hold_expires_and_unknown_never_hides_knowledge() -> None:
    ms = 1_000_000
    f = _tl([0], ["bone"], FORCE)
    a = _tl([0, 50 * ms, 500 * ms], ["motion", "resonance", "motion"], AUDIO)
    out = fuse([f, a], [FORCE_TO_MAP, AUDIO_TO_MAP], hold_s=0.1)
    assert out.label_names() == ["bone", "bone", "unknown"]
    with pytest.raises(LabelError, match="not in the map's label table"):
        fuse([a], [{"motion": "silence"}])


def test_median_smoothing_on_ranks() -> None:
    tab = LabelTable.default()  # codes: unknown 0, empty 1, bone 2, dura 3; ranks 0,1,3,2
    codes = np.array([1, 1, 2, 1, 1, 3, 3, 2, 3, 3])
    assert median_by_rank(codes, tab, 3).tolist() == [1, 1, 1, 1, 1, 3, 3, 3, 3, 3]
    with pytest.raises(LabelError, match="odd"):
        median_by_rank(codes, tab, 4)


def _mislabelled(iv: Intervals) -> Intervals:
    """The same intervals with every label replaced by the next name (all labels wrong)."""
    return Intervals(iv.t_start_ns, iv.t_end_ns, iv.codes, iv.names[1:] + iv.names[:1])


def test_cross_validation_never_trains_on_the_held_out_recording() -> None:
    """A recording with wrong labels: a 1-NN trained on everything recalls its own (wrong)
    labels perfectly, while its cross-validation fold, trained on the other recordings only,
    predicts the true classes and so scores it near zero."""
    from lmaps.sensing.classifiers import AudioClassifier
    from lmaps.sensing.metrics import cross_validate, evaluate

    from .signals import AUDIO_CLASSES, audio_signal, segments

    truths = [segments(AUDIO_CLASSES, 2, 0.25, 20 + i) for i in range(3)]
    logs = [audio_signal(t, 30 + i) for i, t in enumerate(truths)]
    truths[2] = _mislabelled(truths[2])
    trained: list[int] = []

    def train(lg: list, tr: list[Intervals]) -> AudioClassifier:
        trained.append(sum(x.samples.size for x in lg))
        return AudioClassifier.train(lg, tr, classes=AUDIO_CLASSES, k=1)[0]

    everything = train(logs, truths)
    _, accs, _ = evaluate(everything, logs, truths)
    assert accs[2] == 1.0  # resubstitution: its own frames are their nearest references
    total, folds = cross_validate(logs, truths, train)
    assert folds[2] < 0.1  # held out: true classes predicted, all labels say otherwise
    assert min(folds[:2]) > folds[2] + 0.3  # the others (a third of their training is mislabelled)
    sizes = [x.samples.size for x in logs]
    assert trained[1:] == [sum(sizes) - sizes[i] for i in range(3)]
    assert total.support.sum() == sum(int(evaluate(everything, [lg], [tr])[0].support.sum())
                                      for lg, tr in zip(logs, truths, strict=True))
    with pytest.raises(ClassifierError, match="at least two"):
        cross_validate(logs[:1], truths[:1], train)
