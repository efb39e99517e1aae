"""The classifier model file: plain HDF5 parameters (never pickles), versioned, with provenance.

Layout (format ``classifier``, version 1)::

    /            attrs: lmaps_format="classifier", lmaps_format_version, provenance,
                        sensor ("force" | "audio"), names (JSON list of classes),
                        training (JSON: label counts and what was left out)
    /features    attrs: the feature configuration (force: window_s, sets;
                        audio: frame, hop, window, log, bands, sample_rate, resample)
    force: /bayes   attrs covariance, var_smoothing, reject_below
           /bayes/means (K, D), /bayes/cov (K, D, D) or (K, D), /bayes/priors (K,), /bayes/counts (K,)
    audio: /knn     attrs k, weights, algorithm, precision, reject_distance
           /knn/reference (M, P) float32, /knn/ref_codes (M,) int16, /knn/mean (D,),
           /knn/scale (D,), /knn/components (D, P or 0), /knn/train_counts (K,)
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import attr_text, check_format, open_h5, read_dataset, stamp_format, write_dataset
from lmaps.formats.provenance import Provenance
from lmaps.sensing.bayes import GaussianBayes
from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier
from lmaps.sensing.features import AudioFeatureConfig, ForceFeatureConfig
from lmaps.sensing.knn import KNearest

KIND = "classifier"
VERSION = 1
Classifier = ForceClassifier | AudioClassifier


@dataclass(frozen=True)
class ModelFile:
    classifier: Classifier
    sensor: str
    training: dict[str, Any]
    provenance: Provenance


def write_model(
    path: str | Path, clf: Classifier, provenance: Provenance, training: dict[str, Any] | None = None
) -> None:
    """Write a classifier atomically."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs["training"] = json.dumps(training or {}, default=str)
        feat = f.create_group("features")
        if isinstance(clf, ForceClassifier):
            m = clf.model
            f.attrs["sensor"] = "force"
            f.attrs["names"] = json.dumps(list(m.names))
            feat.attrs.update(window_s=clf.config.window_s, sets=json.dumps(list(clf.config.sets)))
            g = f.create_group("bayes")
            g.attrs.update(covariance=m.covariance, var_smoothing=m.var_smoothing, reject_below=clf.reject_below)
            for name in ("means", "cov", "priors", "counts"):
                write_dataset(g, name, getattr(m, name), compress_above=1024)
            return
        k = clf.model
        f.attrs["sensor"] = "audio"
        f.attrs["names"] = json.dumps(list(k.names))
        feat.attrs.update(asdict(clf.config))
        g = f.create_group("knn")
        g.attrs.update(
            k=k.k, weights=k.weights, algorithm=k.algorithm, precision=k.precision, reject_distance=clf.reject_distance
        )
        for name in ("reference", "ref_codes", "mean", "scale", "components"):
            write_dataset(g, name, getattr(k, name), compress_above=1024)
        if k.train_counts is not None:
            write_dataset(g, "train_counts", k.train_counts, compress_above=1024)


def read_model(path: str | Path, sensor: str | None = None) -> ModelFile:
    """Read a model; ``sensor`` ("force"/"audio") refuses a model of the other sensor."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        kind = attr_text(f.attrs.get("sensor", ""))
        if sensor is not None and kind != sensor:
            raise FormatError(f"{path}: this is a {kind!r} classifier, not a {sensor!r} one")
        names = tuple(json.loads(attr_text(f.attrs.get("names", "[]"))))
        training = json.loads(attr_text(f.attrs.get("training", "{}")))
        prov = Provenance.from_attrs(f.attrs)
        fa = f["features"].attrs if "features" in f else {}
        clf: Classifier
        try:
            if kind == "force":
                g = f["bayes"]
                cfg = ForceFeatureConfig(float(fa["window_s"]), tuple(json.loads(attr_text(fa["sets"]))))
                cov = attr_text(g.attrs["covariance"])
                bayes = GaussianBayes(
                    names,
                    read_dataset(g, "means", path, "model file", np.float64),
                    read_dataset(g, "cov", path, "model file", np.float64),
                    read_dataset(g, "priors", path, "model file", np.float64),
                    read_dataset(g, "counts", path, "model file", np.int64),
                    "diag" if cov == "diag" else "full",
                    float(g.attrs["var_smoothing"]),
                )
                clf = ForceClassifier(cfg, bayes, float(g.attrs.get("reject_below", 0.0)))
            elif kind == "audio":
                g = f["knn"]
                acfg = AudioFeatureConfig(
                    frame=int(fa["frame"]),
                    hop=int(fa["hop"]),
                    window=attr_text(fa["window"]),
                    log=bool(fa["log"]),
                    bands=int(fa["bands"]),
                    sample_rate=int(fa["sample_rate"]),
                    resample=bool(fa["resample"]),
                )
                tc = read_dataset(g, "train_counts", path, "model file", np.int64) if "train_counts" in g else None
                knn = KNearest(
                    names,
                    read_dataset(g, "reference", path, "model file", np.float32),
                    read_dataset(g, "ref_codes", path, "model file", np.int16),
                    read_dataset(g, "mean", path, "model file", np.float64),
                    read_dataset(g, "scale", path, "model file", np.float64),
                    read_dataset(g, "components", path, "model file", np.float64),
                    int(g.attrs["k"]),
                    attr_text(g.attrs["weights"]),  # type: ignore[arg-type]
                    attr_text(g.attrs["algorithm"]),  # type: ignore[arg-type]
                    attr_text(g.attrs["precision"]),  # type: ignore[arg-type]
                    tc,
                )
                clf = AudioClassifier(acfg, knn, float(g.attrs.get("reject_distance", 0.0)))
            else:
                raise FormatError(f"{path}: unknown classifier sensor {kind!r}")
        except KeyError as err:
            raise FormatError(f"{path}: model file lacks {err}") from err
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
    return ModelFile(clf, kind, training, prov)
