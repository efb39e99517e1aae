"""Features + model = a classifier of recordings into timelines, trained on labelled spans.

Training samples are the feature vectors whose whole span ``[t_from, t_to]`` carries one
ground-truth label that the classifier knows; vectors over a change of state, over an
unlabelled span, or computed from NaN samples are left out (and counted). Classification
gives one result per feature vector; invalid vectors (NaN input) are *unknown*.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import ClassifierError, InputError
from lmaps.sensing.bayes import Covariance, GaussianBayes, decide
from lmaps.sensing.emission import emission_likelihoods, held_out_confusion
from lmaps.sensing.features import (
    AudioFeatureConfig,
    AudioSource,
    Features,
    ForceFeatureConfig,
    ForceSource,
    audio_features,
    concat_features,
    force_features,
    iter_audio_features,
    iter_force,
)
from lmaps.sensing.hmm import ContactChain, ForwardState, smooth_posteriors
from lmaps.sensing.knn import Algorithm, KNearest, Precision, Weights
from lmaps.sensing.moments import Moments
from lmaps.sensing.timeline import UNKNOWN_NAME, Intervals, Timeline
from lmaps.types import ForceLog


@dataclass(frozen=True)
class LabelStats:
    """What labelling the feature vectors of one recording left out."""

    total: int = 0
    used: int = 0
    unlabelled: int = 0  # no interval, or a change of state inside the window
    unmodelled: int = 0  # labelled with a name the classifier does not have
    invalid: int = 0  # NaN / inf in the input
    clipped: int = 0  # full-scale audio (kept)
    unmodelled_names: tuple[str, ...] = field(default=())

    def __add__(self, o: LabelStats) -> LabelStats:
        return LabelStats(self.total + o.total, self.used + o.used, self.unlabelled + o.unlabelled,
                          self.unmodelled + o.unmodelled, self.invalid + o.invalid,
                          self.clipped + o.clipped,
                          tuple(sorted(set(self.unmodelled_names) | set(o.unmodelled_names))))


def label_features(feats: Features, truth: Intervals, classes: tuple[str, ...]
                   ) -> tuple[NDArray[np.int16], LabelStats]:
    """Class index per feature vector (-1 = not usable), and the counts of what was dropped."""
    raw = truth.codes_over(feats.t_from_ns, feats.t_to_ns)
    lut = np.r_[truth.renamed(classes), -1].astype(np.int16)  # raw -1 -> lut[-1] = -1
    codes = lut[raw]
    unmodelled = (raw >= 0) & (codes < 0)
    names = tuple(sorted({truth.names[c] for c in np.unique(raw[unmodelled])}))
    codes[~feats.valid] = -1
    stats = LabelStats(len(feats), int((codes >= 0).sum()), int(((raw < 0) & feats.valid).sum()),
                       int((unmodelled & feats.valid).sum()), int((~feats.valid).sum()),
                       int(feats.clipped.sum()), names)
    return codes, stats


def class_names(truths: Sequence[Intervals], exclude: Sequence[str] = ()) -> tuple[str, ...]:
    """The union of the truth name tables, in first-seen order, without ``exclude``."""
    out: list[str] = []
    for t in truths:
        used = set(np.unique(t.codes).tolist())
        out += [n for i, n in enumerate(t.names) if i in used and n not in out and n not in exclude]
    if not out:
        raise ClassifierError("the labels hold no class to train on")
    return tuple(out)


class LabelledRows:
    """The labelled feature vectors of recordings, block by block: calling it gives the
    (features, class indices) of each block of each recording in order, from the start at
    each call; ``stats`` is what labelling left out, counted over the last full call."""

    def __init__(self, features: Callable[[Any], Iterable[Features]], logs: Sequence[Any],
                 truths: Sequence[Intervals], classes: tuple[str, ...]) -> None:
        if len(logs) != len(truths):
            raise ClassifierError(f"{len(logs)} recordings for {len(truths)} label sets")
        self._features, self._logs, self._truths, self._classes = features, logs, truths, classes
        self.stats = LabelStats()

    def __call__(self) -> Iterator[tuple[NDArray[np.float64], NDArray[np.int16]]]:
        stats = LabelStats()
        for log, truth in zip(self._logs, self._truths, strict=True):
            for f in self._features(log):
                codes, st = label_features(f, truth, self._classes)
                stats += st
                keep = codes >= 0
                yield np.asarray(f.values[keep], np.float64), codes[keep]
        self.stats = stats


def to_timeline(feats: Features, codes: NDArray[np.int16], score: NDArray[np.float32],
                classes: tuple[str, ...]) -> Timeline:
    """Class indices (-1 = rejected) -> a timeline with ``unknown`` at code 0."""
    c = (codes.astype(np.int16) + 1).astype(np.int16)
    s = score.astype(np.float32).copy()
    c[~feats.valid] = 0
    s[~feats.valid] = np.nan
    return Timeline(feats.t_ns, c, s, (UNKNOWN_NAME, *classes))


def check_reject(what: str, value: float, upper: float | None = None) -> None:
    """Refuse a reject threshold that is not a finite number in [0, upper] (0: off)."""
    bad = not (math.isfinite(value) and value >= 0 and (upper is None or value <= upper))
    if bad:
        where = f"between 0 and {upper:g}" if upper is not None else "at least 0"
        raise InputError(f"{what}: must be a finite number {where} (0: off), got {value}")


@dataclass(frozen=True)
class ForceClassifier:
    """Force features (window, feature sets) and a Gaussian Bayes model over them.

    reject_below: unknown below this best posterior (cannot flag outliers: posteriors are
    relative); reject_sigma: unknown when farther than this from every class in Mahalanobis
    distance (0: off; not stored in the model file, given at apply time); chain: the
    classes' Markov chain learned from the training labels (:mod:`lmaps.sensing.hmm`), for
    temporal smoothing (None: a model file from before 2026-12-25, or labels that never show
    a class).
    """

    config: ForceFeatureConfig
    model: GaussianBayes
    reject_below: float = 0.0
    reject_sigma: float = 0.0
    chain: ContactChain | None = None

    def __post_init__(self) -> None:
        check_reject("force reject_below (best posterior)", self.reject_below, upper=1.0)
        check_reject("force reject_sigma (Mahalanobis distance)", self.reject_sigma)

    @classmethod
    def train(cls, logs: Sequence[ForceSource], truths: Sequence[Intervals], *,
              config: ForceFeatureConfig | None = None, classes: tuple[str, ...] | None = None,
              covariance: Covariance = "full", priors: Mapping[str, float] | None = None,
              var_smoothing: float = 1e-9, reject_below: float = 0.0
              ) -> tuple[ForceClassifier, LabelStats]:
        """Fit on labelled recordings (logs, or streams read in blocks: the model needs only
        each class's moments, gathered block by block)."""
        cfg = config or ForceFeatureConfig()
        names = classes or class_names(truths)
        rows = LabelledRows(lambda log: iter_force(log, cfg), logs, truths, names)
        moments = Moments.zeros(len(names), len(cfg.columns()))
        for X, y in rows():
            moments = moments + Moments.of(X, y, len(names))
        model = GaussianBayes.from_moments(moments, names=names, covariance=covariance, priors=priors,
                                           var_smoothing=var_smoothing)
        try:
            chain: ContactChain | None = ContactChain.from_intervals(truths, names)
        except InputError:  # a class the labels never show as a span: no smoothing
            chain = None
        return cls(cfg, model, reject_below, chain=chain), rows.stats

    def iter_features(self, log: ForceSource) -> Iterator[Features]:
        return iter_force(log, self.config)

    def features(self, log: ForceSource) -> Features:
        parts = list(self.iter_features(log))
        if parts:
            return concat_features(parts)
        z = np.zeros((0, 3))
        return force_features(ForceLog(np.zeros(0, np.int64), z, z), self.config)

    def predict(self, values: NDArray[np.floating]) -> tuple[NDArray[np.int16], NDArray[np.float32]]:
        """Class index per feature vector (-1 = rejected) and its score, with this reject option."""
        return self.model.predict(values, reject_below=self.reject_below, reject_sigma=self.reject_sigma)

    def classify(self, log: ForceSource, smoothing: str = "none") -> Timeline:
        f = self.features(log)
        codes, score, _ = self.decide(f, smoothing)
        return to_timeline(f, codes, score, self.model.names)

    def decide(self, f: Features, smoothing: str = "none", state: ForwardState | None = None
               ) -> tuple[NDArray[np.int16], NDArray[np.float32], ForwardState | None]:
        """Class index per feature vector (-1 = rejected), its (smoothed) posterior, and the
        forward filter's state after the block (``smoothing``: none, forward — block by block
        with ``state`` — or forward-backward over the whole of ``f``)."""
        if smoothing == "none":
            codes, score = self.predict(f.values)
            return codes, score, state
        if self.chain is None:
            raise ClassifierError("this model has no Markov chain of its classes (trained before 2026-12-25, or "
                                  "its labels never show a class): retrain it to smooth")
        post, m2 = self.model.posteriors_and_distances(f.values)
        post, state = smooth_posteriors(self.chain, self.model.priors, f.t_ns, post, smoothing, state)
        codes, score = decide(post, m2, self.reject_below, self.reject_sigma)
        return codes, score, state


@dataclass(frozen=True)
class AudioClassifier:
    """Audio features (framing, window, spectrum options) and a k-NN model over them.

    chain: the classes' Markov chain from the training labels, and emission (K, K): the
    model's held-out confusion P(answer j | state i) (:mod:`lmaps.sensing.emission`); with
    both, :meth:`decide` can smooth the answers by the HMM (None: a model from before
    2026-12-25, trained from clips, or labels that never show a class).
    """

    config: AudioFeatureConfig
    model: KNearest
    reject_distance: float = 0.0
    chain: ContactChain | None = None
    emission: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        check_reject("audio reject_distance", self.reject_distance)

    @classmethod
    def train(cls, logs: Sequence[AudioSource], truths: Sequence[Intervals], *,
              config: AudioFeatureConfig | None = None, classes: tuple[str, ...] | None = None,
              k: int = 1, weights: Weights = "distance", pca: int = 0, max_reference: int = 0,
              seed: int = 0, algorithm: Algorithm = "auto", precision: Precision = "float32",
              reject_distance: float = 0.0) -> tuple[AudioClassifier, LabelStats]:
        """Fit on labelled tracks, read in blocks twice (:meth:`KNearest.fit_blocks`): memory
        is the references kept plus a block, whatever the recordings' length. The HMM's
        emission is measured by cross-validation (one more fit per recording, two for one)."""
        cfg = config or AudioFeatureConfig()
        names = classes or class_names(truths)
        rows = LabelledRows(lambda log: iter_audio_features(log, cfg), logs, truths, names)

        def fit(blocks: Callable[[], Iterable[tuple[NDArray[np.float64], NDArray[np.int16]]]]) -> KNearest:
            return KNearest.fit_blocks(blocks, names=names, k=k, weights=weights, pca=pca,
                                       max_reference=max_reference, seed=seed, algorithm=algorithm,
                                       precision=precision)

        model = fit(rows)
        try:
            chain: ContactChain | None = ContactChain.from_intervals(truths, names)
        except InputError:  # a class the labels never show as a span: no smoothing
            chain = None
        def answers(blocks: Callable[[], Iterable[tuple[NDArray[np.float64], NDArray[np.int16]]]]
                    ) -> Callable[[NDArray[np.float64]], NDArray[np.int16]]:
            fold = fit(blocks)  # fitted here, once per fold
            return lambda X: fold.predict(X, reject_distance=reject_distance)[0]

        emission = None
        if chain is not None:  # None again if no fold could be fitted: no smoothing
            emission = held_out_confusion(lambda log: iter_audio_features(log, cfg),
                                          lambda f, t: label_features(f, t, names)[0],
                                          logs, truths, len(names), answers)
        return cls(cfg, model, reject_distance, chain, emission), rows.stats

    def iter_features(self, log: AudioSource) -> Iterator[Features]:
        return iter_audio_features(log, self.config)

    def features(self, log: AudioSource) -> Features:
        """Features of the track (an AudioLog, or a track read in blocks)."""
        return audio_features(log, self.config)

    def predict(self, values: NDArray[np.floating]) -> tuple[NDArray[np.int16], NDArray[np.float32]]:
        """Class index per feature vector (-1 = rejected) and its score, with this reject option."""
        return self.model.predict(values, reject_distance=self.reject_distance)

    def decide(self, f: Features, smoothing: str = "none", state: ForwardState | None = None
               ) -> tuple[NDArray[np.int16], NDArray[np.float32], ForwardState | None]:
        """Class index per feature vector (-1 = rejected), its score (smoothed: the posterior),
        and the forward filter's state after the block, as :meth:`ForceClassifier.decide`."""
        codes, score = self.predict(f.values)
        return self.smooth(f.t_ns, f.valid, codes, score, smoothing, state)

    def smooth(self, t_ns: NDArray[np.int64], valid: NDArray[np.bool_], codes: NDArray[np.int16],
               score: NDArray[np.float32], smoothing: str, state: ForwardState | None = None
               ) -> tuple[NDArray[np.int16], NDArray[np.float32], ForwardState | None]:
        """Answers smoothed by the HMM of the chain and the emission (none: as they are)."""
        if smoothing == "none":
            return codes, score, state
        if self.chain is None or self.emission is None:
            raise ClassifierError("this model has no Markov chain or emission of its classes (trained before "
                                  "2026-12-25, from clips, or its labels never show a class): retrain it to smooth")
        e = emission_likelihoods(self.emission, codes, valid)
        post, state = smooth_posteriors(self.chain, np.ones(e.shape[1]), t_ns, e, smoothing, state)
        best = np.argmax(post, axis=1).astype(np.int16)
        return best, post.max(axis=1).astype(np.float32), state

    def iter_classify(self, log: AudioSource, block: int = 16384, smoothing: str = "none") -> Iterator[Timeline]:
        """Results in blocks of ``block`` frames (a track read in blocks: one block of frames
        in memory at a time); ``smoothing`` none or forward (forward-backward: :meth:`classify`)."""
        if smoothing == "forward-backward":
            raise ClassifierError("forward-backward smoothing needs the whole track: use classify()")
        state = None
        for f in iter_audio_features(log, self.config, block):
            codes, score, state = self.decide(f, smoothing, state)
            yield to_timeline(f, codes, score, self.model.names)

    def classify(self, log: AudioSource, smoothing: str = "none") -> Timeline:
        if smoothing == "forward-backward":  # the answers of every block, then smoothed at once
            parts = []
            for f in iter_audio_features(log, self.config):
                codes, score = self.predict(f.values)
                parts.append((f, codes, score))
            if parts:
                f = concat_features([p[0] for p in parts])
                codes, score, _ = self.smooth(f.t_ns, f.valid, np.concatenate([p[1] for p in parts]),
                                              np.concatenate([p[2] for p in parts]), smoothing)
                return to_timeline(f, codes, score, self.model.names)
            tls: list[Timeline] = []
        else:
            tls = list(self.iter_classify(log, smoothing=smoothing))
        if not tls:
            z = np.zeros(0, np.int64)
            return Timeline(z, np.zeros(0, np.int16), np.zeros(0, np.float32),
                            (UNKNOWN_NAME, *self.model.names))
        return Timeline(np.concatenate([p.t_ns for p in tls]),
                        np.concatenate([p.codes for p in tls]),
                        np.concatenate([p.score for p in tls]), tls[0].names)
