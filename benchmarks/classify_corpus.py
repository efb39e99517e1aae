"""The cross-recording corpus of ``bench_classify.py --corpus N`` (issue 16): N synthetic milling
recordings under varied conditions, and leave-one-recording-out accuracy of the force, audio
and fused timelines for each of the measured options, with scikit-learn peers as references.

Recording i: ``raster`` for even i, ``brownian`` for odd, seed 101 + i, and the synthesiser's own
parameters drawn per recording (``default_rng(16)``), each a condition real recordings differ
in: ``force.offset_n`` uniform in +-1 N per axis (a residual tare error), ``spindle.rpm`` in
24,000-36,000 (the surgeon's speed setting), ``path.feed_max_mm_s`` in 10-20 mm/s (how fast
the tool is moved). Written with ``lmaps synth milling`` and ``lmaps ingest`` (reused when
present), scored against the recording's ``truth.h5``.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.sensing.bayes import GaussianBayes
from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier, class_names, label_features
from lmaps.sensing.features import ForceFeatureConfig, force_features
from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, TRUTH_TO_MAP, fuse, to_map_labels
from lmaps.sensing.metrics import Evaluation
from lmaps.sensing.timeline import Intervals, Timeline

MAP_CLASSES = ("empty", "bone", "dura")


@dataclass(frozen=True)
class Recording:
    name: str
    session: Any
    force_state: Intervals
    audio_state: Intervals
    contact: Intervals


@dataclass(frozen=True)
class ForceVariant:
    """A force classifier's options: feature sets, tare (s), temporal smoothing, and the force
    timeline's offset in the fusion (s; -0.05: each result at its 0.1 s window's centre)."""

    name: str
    sets: tuple[str, ...] = ("force",)
    tare_s: float = 0.0
    smoothing: str = "none"
    offset_s: float = 0.0
    balanced: bool = False  # equal priors (class balancing) instead of the class frequencies


VARIANTS = (
    ForceVariant("paper (mu, sigma of |F|)"),
    ForceVariant("tare 0.3 s", tare_s=0.3),
    ForceVariant("HMM forward", smoothing="forward"),
    ForceVariant("HMM forward-backward", smoothing="forward-backward"),
    ForceVariant("HMM forward-backward, fused at the window centre", smoothing="forward-backward", offset_s=-0.05),
    ForceVariant("tare + HMM forward-backward", tare_s=0.3, smoothing="forward-backward"),
    ForceVariant("balanced priors", balanced=True),
    ForceVariant("balanced priors, HMM forward-backward", balanced=True, smoothing="forward-backward"),
    ForceVariant("+ axes (Fx, Fy, Fz)", sets=("force", "axes")),
    ForceVariant("+ axes, HMM forward-backward", sets=("force", "axes"), smoothing="forward-backward"),
    ForceVariant("+ torque |T|", sets=("force", "torque")),
)


def make_corpus(n: int, work: Path, lmaps: str = "lmaps") -> list[Path]:
    """The corpus's recording folders (each with truth.h5 and the ingested s.h5)."""
    rng = np.random.default_rng(16)
    out = []
    for i in range(n):
        kind = "raster" if i % 2 == 0 else "brownian"
        offset = np.round(rng.uniform(-1.0, 1.0, 3), 2).tolist()
        rpm = float(np.round(rng.uniform(24000, 36000), -2))
        feed = float(np.round(rng.uniform(10, 20), 1))
        d = work / f"r{i:02d}-{kind}"
        if not (d / "s.h5").exists():
            sets = [f"force.offset_n={offset}", f"spindle.rpm={rpm}", f"path.feed_max_mm_s={feed}"]
            synth = [lmaps, "synth", "milling", "-o", str(d), "--path", kind, "--seed", str(101 + i)]
            subprocess.run([*synth, *(x for s in sets for x in ("--set", s))], check=True, capture_output=True)
            flac = str(d / "audio.flac")
            subprocess.run(
                [lmaps, "ingest", str(d / "recording.mcap"), flac, "--audio", flac, "-o", str(d / "s.h5")],
                check=True,
                capture_output=True,
            )
        print(f"- {d.name}: offset {offset} N, {rpm:.0f} rpm, feed up to {feed} mm/s", flush=True)
        out.append(d)
    return out


def load(dirs: Sequence[Path]) -> list[Recording]:
    from lmaps.formats.labels_file import read_intervals
    from lmaps.formats.session import read_session

    return [
        Recording(
            d.name,
            read_session(d / "s.h5"),
            *(read_intervals(d / "truth.h5", ch) for ch in ("force_state", "audio_state", "contact")),
        )
        for d in dirs
    ]


def own_channel(tl: Timeline, truth: Intervals) -> Evaluation:
    """A classifier's timeline against its own channel (unknown counts as wrong)."""
    names = tl.names[1:]
    raw = truth.codes_at(tl.t_ns)
    y = np.where(raw >= 0, truth.renamed(names)[np.maximum(raw, 0)], -1)
    ok = y >= 0
    return Evaluation.from_predictions(y[ok], tl.codes[ok].astype(np.int64) - 1, names)


def on_map(tl: Timeline, contact: Intervals) -> Evaluation:
    """A timeline on the map's labels against the contact truth."""
    lut = np.asarray([MAP_CLASSES.index(TRUTH_TO_MAP[n]) for n in contact.names] + [-1])
    y = lut[contact.codes_at(tl.t_ns)]
    pred = np.asarray([MAP_CLASSES.index(n) if n in MAP_CLASSES else -1 for n in tl.names])[tl.codes]
    ok = y >= 0
    return Evaluation.from_predictions(y[ok], pred[ok], MAP_CLASSES)


def add(totals: dict[str, Evaluation], key: str, e: Evaluation) -> None:
    totals[key] = e if key not in totals else totals[key] + e


def leave_one_out(recs: Sequence[Recording], variants: Sequence[ForceVariant] = VARIANTS) -> dict[str, Evaluation]:
    """Leave-one-recording-out totals: per force variant its own channel, its map labels and
    fused with the audio timeline; the audio timeline alone."""
    totals: dict[str, Evaluation] = {}
    classes = class_names([r.force_state for r in recs])
    for i, held in enumerate(recs):
        rest = [r for j, r in enumerate(recs) if j != i]
        ac, _ = AudioClassifier.train([r.session.audio for r in rest], [r.audio_state for r in rest])
        at = ac.classify(held.session.audio)
        add(totals, "audio (own)", own_channel(at, held.audio_state))
        add(totals, "audio -> map", on_map(to_map_labels(at, AUDIO_TO_MAP), held.contact))
        smoothed = {m: ac.classify(held.session.audio, m) for m in ("forward", "forward-backward")}
        for m, tl in smoothed.items():
            add(totals, f"audio HMM {m} (own)", own_channel(tl, held.audio_state))
            add(totals, f"audio HMM {m} -> map", on_map(to_map_labels(tl, AUDIO_TO_MAP), held.contact))
        for v in variants:
            cfg = ForceFeatureConfig(sets=v.sets, tare_s=v.tare_s)
            truths = [r.force_state for r in rest]
            priors = {n: 1.0 / len(classes) for n in classes} if v.balanced else None
            fc, _ = ForceClassifier.train([r.session.force for r in rest], truths, config=cfg, priors=priors)
            ft = fc.classify(held.session.force, v.smoothing)
            add(totals, f"force {v.name} (own)", own_channel(ft, held.force_state))
            add(totals, f"force {v.name} -> map", on_map(to_map_labels(ft, FORCE_TO_MAP), held.contact))
            fused = fuse([ft, at], [FORCE_TO_MAP, AUDIO_TO_MAP], offsets_s=[v.offset_s, 0.0])
            add(totals, f"fused {v.name} -> map", on_map(fused, held.contact))
            if v.smoothing != "none":  # both channels smoothed the same way
                both = fuse([ft, smoothed[v.smoothing]], [FORCE_TO_MAP, AUDIO_TO_MAP], offsets_s=[v.offset_s, 0.0])
                add(totals, f"fused {v.name}, audio HMM too -> map", on_map(both, held.contact))
        print(f"  fold {i + 1}/{len(recs)} done", file=sys.stderr, flush=True)
    return totals


def peers(recs: Sequence[Recording]) -> dict[str, Evaluation]:
    """scikit-learn on the paper's force features, leave-one-recording-out (upper references:
    the same features, other models; benchmark-only dependencies)."""
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.naive_bayes import GaussianNB
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    class Bayes:  # lmaps's own model on the same windows, for a like-for-like row
        def fit(self, X: NDArray[np.float64], y: NDArray[np.int16]) -> Bayes:
            self.m = GaussianBayes.fit(X, y, names=names)
            return self

        def predict(self, X: NDArray[np.float64]) -> NDArray[np.int16]:
            return self.m.predict(X)[0]

    models: dict[str, Callable[[], Any]] = {
        "lmaps Gaussian Bayes (full covariance)": Bayes,
        "GaussianNB": GaussianNB,
        "KNeighbors (k=15, scaled)": lambda: make_pipeline(StandardScaler(), KNeighborsClassifier(15)),
        "HistGradientBoosting": lambda: HistGradientBoostingClassifier(max_iter=200, random_state=0),
    }
    names = class_names([r.force_state for r in recs])
    data: list[tuple[NDArray[np.float64], NDArray[np.int16]]] = []
    for r in recs:
        f = force_features(r.session.force)
        y, _ = label_features(f, r.force_state, names)
        data.append((f.values, y))
    out: dict[str, Evaluation] = {}
    for label, make in models.items():
        for i in range(len(recs)):
            X = np.vstack([d[0][d[1] >= 0] for j, d in enumerate(data) if j != i])
            y = np.concatenate([d[1][d[1] >= 0] for j, d in enumerate(data) if j != i])
            Xt, yt = data[i][0][data[i][1] >= 0], data[i][1][data[i][1] >= 0]
            add(
                out,
                f"force {label} (own, labelled windows)",
                Evaluation.from_predictions(yt, make().fit(X, y).predict(Xt), names),
            )
    return out


def report(dirs: Sequence[Path]) -> None:
    t0 = time.perf_counter()
    recs = load(dirs)
    totals = leave_one_out(recs)
    totals.update(peers(recs))
    print(f"\n## Leave-one-recording-out over {len(recs)} recordings ({time.perf_counter() - t0:.0f} s)\n")
    print("| timeline | accuracy | per-class recall (unknown counts as wrong) |\n|---|---|---|")
    for key, e in totals.items():
        rec = ", ".join(f"{n} {v['recall']:.3f}" for n, v in e.per_class().items() if v["recall"] is not None)
        print(f"| {key} | {e.accuracy:.3f} | {rec} |")
    for key in (
        "force paper (mu, sigma of |F|) (own)",
        "fused paper (mu, sigma of |F|) -> map",
        "fused HMM forward-backward -> map",
        "fused HMM forward-backward, fused at the window centre, audio HMM too -> map",
    ):
        e = totals[key]
        print(f"\nConfusion, {key} (rows truth {', '.join(e.names)}; columns predicted):\n")
        for name, row in zip(e.names, e.confusion.tolist(), strict=True):
            print(f"    {name:>6}: {row}")
