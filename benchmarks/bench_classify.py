"""Classifier benchmark: speed targets, scikit-learn side by side, search and feature choices.

    python benchmarks/bench_classify.py                 # the full table (about a minute)
    python benchmarks/bench_classify.py --quick         # 10 minutes of audio instead of an hour
    python benchmarks/bench_classify.py --sessions DIR1 DIR2 ...   # + accuracy on synthetic
                                                        # recordings (lmaps synth milling dirs
                                                        # holding s.h5 and truth.h5)
    python benchmarks/bench_classify.py --skip-speed --corpus 10 [--work DIR]
                                                        # issue 16: leave-one-recording-out on a
                                                        # corpus of varied recordings, every
                                                        # option measured (benchmarks/classify_corpus.py)

Targets (issue 6): one hour of 44.1 kHz audio featurised and classified against a 20,000-frame
reference set in < 20 s; 10^6 force samples featurised and classified in < 1 s. Side by side:
scikit-learn's GaussianNB and KNeighborsClassifier on the same features (ratio, agreement).
Times are wall-clock on a shared machine: compare ratios within one run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lmaps.sensing.bayes import GaussianBayes
from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier, label_features
from lmaps.sensing.features import AudioFeatureConfig, audio_features, force_features, iter_audio_features
from lmaps.sensing.knn import KNearest
from lmaps.sensing.metrics import Evaluation
from lmaps.types import AudioLog
from tests.sensing.signals import (
    AUDIO_CLASSES,
    FORCE_CLASSES,
    audio_signal,
    force_signal,
    segments,
)


def row(name: str, seconds: float, note: str = "") -> None:
    print(f"| {name:<58} | {seconds:9.3f} s | {note} |", flush=True)


def long_audio(seconds: float, seed: int) -> AudioLog:
    """A long labelled track built from 10 s pieces (cheap to generate)."""
    piece = audio_signal(segments(AUDIO_CLASSES, 10, 0.5, seed), seed).samples
    reps = int(np.ceil(seconds / 10))
    x = np.tile(piece, reps)[: int(seconds * 44100)]
    return AudioLog(x, 44100, 0)


def bench_audio(seconds: float) -> None:
    print(f"\n## Audio: {seconds / 60:.0f} min of 44.1 kHz against a 20,000-frame reference set\n")
    print("| step | time | note |\n|---|---|---|")
    train = segments(AUDIO_CLASSES, 240, 0.5, 1)
    tlog = audio_signal(train, 1)
    log = long_audio(seconds, 2)
    test_truth = segments(AUDIO_CLASSES, 10, 0.5, 2)
    frames = (log.samples.size - 512) // 512 + 1
    for label, cfg, pca, algo in [
        ("32 log bands, brute float32 (default)", AudioFeatureConfig(bands=32), 0, "brute"),
        ("32 log bands, KD-tree", AudioFeatureConfig(bands=32), 0, "kdtree"),
        ("32 log bands + PCA 8, KD-tree", AudioFeatureConfig(bands=32), 8, "kdtree"),
        ("257 bins (log), brute float32 [extrapolated]", AudioFeatureConfig(bands=0), 0, "brute"),
    ]:
        clf, _ = AudioClassifier.train([tlog], [train], config=cfg, max_reference=20000, pca=pca,
                                       algorithm=algo)  # type: ignore[arg-type]
        sub = log if cfg.bands else AudioLog(log.samples[: 44100 * 120], 44100, 0)
        t = time.perf_counter()
        n = sum(len(tl) for tl in clf.iter_classify(sub))
        dt = (time.perf_counter() - t) * (frames / n)
        # accuracy on a 10 s labelled piece (the long track repeats such pieces)
        piece = AudioLog(log.samples[: 441000], 44100, 0)
        f = audio_features(piece, cfg)
        y, _ = label_features(f, test_truth, clf.model.names)
        pred, _ = clf.model.predict(f.values)
        ok = y >= 0
        acc = Evaluation.from_predictions(y[ok], pred[ok], clf.model.names).accuracy
        row(label, dt, f"{frames} frames, ref {clf.model.reference.shape}, accuracy {acc:.3f}"
            + (" **< 20 s**" if dt < 20 else " over 20 s"))
    # featurising alone
    t = time.perf_counter()
    for _ in iter_audio_features(log, AudioFeatureConfig(bands=32)):
        pass
    row("featurise only (32 bands)", time.perf_counter() - t, "")

    # scikit-learn side by side on the same features (a slice of the queries)
    from sklearn.neighbors import KNeighborsClassifier

    cfg = AudioFeatureConfig(bands=32)
    ftrain = audio_features(tlog, cfg)
    y, _ = label_features(ftrain, train, AUDIO_CLASSES)
    keep = y >= 0
    X, y = ftrain.values[keep], y[keep]
    Q = audio_features(AudioLog(log.samples[: 44100 * 300], 44100, 0), cfg).values
    print(f"\nscikit-learn KNeighborsClassifier (k=1, brute) on the same {Q.shape[0]} queries, "
          f"{min(20000, y.size)} references:\n")
    print("| variant | lmaps | scikit-learn | ratio | agreement |\n|---|---|---|---|---|")
    for precision in ("float64", "float32"):
        m = KNearest.fit(X, y, names=AUDIO_CLASSES, max_reference=20000, algorithm="brute",
                         precision=precision)  # type: ignore[arg-type]
        sk = KNeighborsClassifier(n_neighbors=1, algorithm="brute").fit(
            m.reference.astype(np.float64), m.ref_codes)
        t = time.perf_counter()
        ours, _ = m.predict(Q)
        t_ours = time.perf_counter() - t
        Z = m.transform(Q)
        t = time.perf_counter()
        theirs = sk.predict(Z)
        t_sk = time.perf_counter() - t
        print(f"| brute {precision} | {t_ours:.2f} s | {t_sk:.2f} s | {t_sk / t_ours:.1f}x | "
              f"{(ours == theirs).mean():.6f} |")


def bench_force(n: int) -> None:
    print(f"\n## Force: {n:,} samples at 25-200 Hz\n")
    truth = segments(FORCE_CLASSES, 20, 0.5, 3)
    clf, _ = ForceClassifier.train([force_signal(truth, 3)], [truth])
    clf_d, _ = ForceClassifier.train([force_signal(truth, 3)], [truth], covariance="diag")
    big_truth = segments(FORCE_CLASSES, n / 112.0, 0.5, 4)
    log = force_signal(big_truth, 4)
    log = type(log)(log.t_ns[:n], log.force[:n], log.torque[:n])
    print("| step | time | note |\n|---|---|---|")
    force_features(log)  # warm
    for name, c in (("features + full-covariance Bayes", clf), ("features + diagonal Bayes", clf_d)):
        t = time.perf_counter()
        tl = c.classify(log)
        dt = time.perf_counter() - t
        row(name, dt, f"{len(tl):,} results" + (" **< 1 s**" if dt < 1 else " over 1 s"))
    t = time.perf_counter()
    f = force_features(log)
    row("features alone", time.perf_counter() - t, "")

    from sklearn.naive_bayes import GaussianNB

    ftr = force_features(force_signal(truth, 3))
    y, _ = label_features(ftr, truth, FORCE_CLASSES)
    ok = y >= 0
    m = GaussianBayes.fit(ftr.values[ok], y[ok], names=FORCE_CLASSES, covariance="diag")
    sk = GaussianNB().fit(ftr.values[ok], y[ok])
    t = time.perf_counter()
    ours, _ = m.predict(f.values)
    t_ours = time.perf_counter() - t
    t = time.perf_counter()
    theirs = sk.predict(f.values)
    t_sk = time.perf_counter() - t
    print(f"\nGaussianNB on the same {len(f):,} feature vectors: lmaps diag {t_ours:.3f} s, "
          f"scikit-learn {t_sk:.3f} s (ratio {t_sk / t_ours:.2f}x), agreement "
          f"{(ours == theirs).mean():.6f}")


def eval_sessions(dirs: list[Path]) -> None:
    """Leave-one-recording-out on synthetic recordings: force, audio, fused, per class."""
    from benchmarks.classify_corpus import add, on_map, own_channel
    from lmaps.formats.labels_file import read_intervals
    from lmaps.formats.session import read_session
    from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, fuse, to_map_labels

    sess = [read_session(d / "s.h5") for d in dirs]
    tr = {ch: [read_intervals(d / "truth.h5", ch) for d in dirs]
          for ch in ("force_state", "audio_state", "contact")}
    print(f"\n## Synthetic recordings, leave-one-recording-out over {len(dirs)}\n")
    totals: dict[str, Evaluation] = {}
    caps = (1000, 5000, 20000, 0)
    cap_totals: dict[int, Evaluation] = {}
    for i in range(len(dirs)):
        rest = [j for j in range(len(dirs)) if j != i]
        fc, _ = ForceClassifier.train([sess[j].force for j in rest], [tr["force_state"][j] for j in rest])
        ac, _ = AudioClassifier.train([sess[j].audio for j in rest], [tr["audio_state"][j] for j in rest])
        for cap in caps:
            acap, _ = AudioClassifier.train([sess[j].audio for j in rest],
                                            [tr["audio_state"][j] for j in rest], max_reference=cap)
            f = audio_features(sess[i].audio, acap.config)
            y, _ = label_features(f, tr["audio_state"][i], acap.model.names)
            p, _ = acap.model.predict(f.values)
            e = Evaluation.from_predictions(y[y >= 0], p[y >= 0], acap.model.names)
            cap_totals[cap] = e if cap not in cap_totals else cap_totals[cap] + e
        ft, at = fc.classify(sess[i].force), ac.classify(sess[i].audio)
        # own channels: the classifiers' own classes at their result times; then the map's labels
        add(totals, "force (force_state)", own_channel(ft, tr["force_state"][i]))
        add(totals, "audio (audio_state)", own_channel(at, tr["audio_state"][i]))
        contact = tr["contact"][i]
        for key, tl in (("force -> map", to_map_labels(ft, FORCE_TO_MAP)),
                        ("audio -> map", to_map_labels(at, AUDIO_TO_MAP)),
                        ("fused -> map", fuse([ft, at], [FORCE_TO_MAP, AUDIO_TO_MAP])),
                        ("fused, median 5 -> map", fuse([ft, at], [FORCE_TO_MAP, AUDIO_TO_MAP], smooth=5))):
            add(totals, key, on_map(tl, contact))
    print("| timeline | accuracy | per-class recall (unknown counts as wrong) |\n|---|---|---|")
    for key, e in totals.items():
        rec = ", ".join(f"{n} {v['recall']:.3f}" for n, v in e.per_class().items() if v["recall"] is not None)
        print(f"| {key} | {e.accuracy:.3f} | {rec} |")
    print("\nAudio reference cap (class-balanced subsample), leave-one-recording-out accuracy:\n")
    print("| cap | accuracy |\n|---|---|")
    for cap, e in cap_totals.items():
        print(f"| {cap or 'all'} | {e.accuracy:.4f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sessions", nargs="*", type=Path, default=[])
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--corpus", type=int, default=0, help="recordings in the cross-recording corpus (issue 16)")
    ap.add_argument("--work", type=Path, default=Path("classify-corpus"), help="where the corpus is kept")
    a = ap.parse_args()
    if not a.skip_speed:
        bench_force(1_000_000)
        bench_audio(600.0 if a.quick else 3600.0)
    if a.sessions:
        eval_sessions(a.sessions)
    if a.corpus:
        from benchmarks.classify_corpus import make_corpus, report

        print(f"\n## Corpus of {a.corpus} recordings in {a.work}\n")
        report(make_corpus(a.corpus, a.work))


if __name__ == "__main__":
    main()
