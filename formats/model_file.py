"""The classifier model file: plain HDF5 parameters (never pickles), versioned, with provenance.

Layout (format ``classifier``, version 1)::

    /            attrs: lmaps_format="classifier", lmaps_format_version, provenance,
                        sensor ("force" | "audio"), names (JSON list of classes),
                        training (JSON: label counts and what was left out)
    /features    attrs: the feature configuration (force: window_s, sets, tare_s (optional, 0);
                        audio: frame, hop, window, log, bands, sample_rate, resample)
    force: /bayes   attrs covariance, var_smoothing, reject_below
           /bayes/means (K, D), /bayes/cov (K, D, D) or (K, D), /bayes/priors (K,), /bayes/counts (K,)
           /bayes/chain_rates (K, K), optional (since 2026-12-25): the classes' Markov chain
           (generator, per second) for temporal smoothing; absent: the model cannot smooth
    audio: /knn     attrs k, weights, algorithm, precision, reject_distance
           /knn/reference (M, P) float32, /knn/ref_codes (M,) int16, /knn/mean (D,),
           /knn/scale (D,), /knn/components (D, P or 0), /knn/train_counts (K,),
           /knn/chain_rates (K, K) and /knn/emission (K, K), optional (since 2026-12-25,
           second session): the classes' Markov chain and the held-out confusion P(answer | state)
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import (
    check_format,
    open_h5,
    read_array,
    read_attr,
    read_provenance,
    stamp_format,
    write_dataset,
)
from lmaps.formats.provenance import Provenance
from lmaps.sensing.bayes import GaussianBayes
from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier
from lmaps.sensing.features import AudioFeatureConfig, ForceFeatureConfig
from lmaps.sensing.hmm import ContactChain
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
            feat.attrs.update(
                window_s=clf.config.window_s, sets=json.dumps(list(clf.config.sets)), tare_s=clf.config.tare_s
            )
            g = f.create_group("bayes")
            g.attrs.update(covariance=m.covariance, var_smoothing=m.var_smoothing, reject_below=clf.reject_below)
            for name in ("means", "cov", "priors", "counts"):
                write_dataset(g, name, getattr(m, name), compress_above=1024)
            if clf.chain is not None:
                write_dataset(g, "chain_rates", clf.chain.rates)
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
        if clf.chain is not None and clf.emission is not None:
            write_dataset(g, "chain_rates", clf.chain.rates)
            write_dataset(g, "emission", clf.emission)


def _names(f: Any, path: Path) -> tuple[str, ...]:
    names = read_attr(f, "names", path, "model file", "json")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise FormatError(f"{path}: model file attribute 'names' is not a JSON list of class names")
    return tuple(names)


def _read_bayes(f: Any, names: tuple[str, ...], path: Path) -> ForceClassifier:
    what = "model file"
    if "features" not in f or "bayes" not in f:
        raise FormatError(f"{path}: force model file without its /features and /bayes groups")
    fa, g = f["features"], f["bayes"]
    sets = read_attr(fa, "sets", path, what, "json")
    if not isinstance(sets, list):
        raise FormatError(f"{path}: model file attribute 'features@sets' is not a JSON list")
    cfg = ForceFeatureConfig(
        read_attr(fa, "window_s", path, what, "float"), tuple(sets), read_attr(fa, "tare_s", path, what, "float", 0.0)
    )
    k, d = len(names), len(cfg.columns())
    cov = read_attr(g, "covariance", path, what, "str")
    if cov not in ("full", "diag"):
        raise FormatError(f"{path}: model file covariance {cov!r}; expected 'full' or 'diag'")
    bayes = GaussianBayes(
        names,
        read_array(g, "means", path, what, "float", (k, d), np.float64),
        read_array(g, "cov", path, what, "float", (k, d, d) if cov == "full" else (k, d), np.float64),
        read_array(g, "priors", path, what, "float", (k,), np.float64),
        read_array(g, "counts", path, what, "int", (k,), np.int64),
        "diag" if cov == "diag" else "full",
        read_attr(g, "var_smoothing", path, what, "float"),
    )
    chain = _read_chain(g, names, path, "bayes")
    return ForceClassifier(cfg, bayes, read_attr(g, "reject_below", path, what, "float", 0.0), chain=chain)


def _read_chain(g: Any, names: tuple[str, ...], path: Path, group: str) -> ContactChain | None:
    """The classes' Markov chain of a model group (None if it has none)."""
    if "chain_rates" not in g:
        return None
    k = len(names)
    try:
        return ContactChain(names, read_array(g, "chain_rates", path, "model file", "float", (k, k), np.float64))
    except InputError as err:
        raise FormatError(f"{path}: model file /{group}/chain_rates: {err}") from None


def _read_knn(f: Any, names: tuple[str, ...], path: Path) -> AudioClassifier:
    what = "model file"
    if "features" not in f or "knn" not in f:
        raise FormatError(f"{path}: audio model file without its /features and /knn groups")
    fa, g = f["features"], f["knn"]
    acfg = AudioFeatureConfig(
        frame=read_attr(fa, "frame", path, what, "int"),
        hop=read_attr(fa, "hop", path, what, "int"),
        window=read_attr(fa, "window", path, what, "str"),
        log=read_attr(fa, "log", path, what, "bool"),
        bands=read_attr(fa, "bands", path, what, "int"),
        sample_rate=read_attr(fa, "sample_rate", path, what, "int"),
        resample=read_attr(fa, "resample", path, what, "bool"),
    )
    d = acfg.dim
    components = read_array(g, "components", path, what, "float", (d, None), np.float64)
    p = components.shape[1] or d
    reference = read_array(g, "reference", path, what, "float", (None, p), np.float32)
    codes = read_array(g, "ref_codes", path, what, "int", (reference.shape[0],), np.int16)
    if codes.size and (codes.min() < 0 or codes.max() >= len(names)):
        raise FormatError(f"{path}: model file /knn/ref_codes outside the {len(names)} class names")
    tc = read_array(g, "train_counts", path, what, "int", (len(names),), np.int64) if "train_counts" in g else None
    choices = {"weights": ("distance", "uniform"), "algorithm": ("auto", "brute", "kdtree"),
               "precision": ("float32", "float64")}
    text = {}
    for key, allowed in choices.items():
        text[key] = read_attr(g, key, path, what, "str")
        if text[key] not in allowed:
            raise FormatError(f"{path}: model file /knn@{key} is {text[key]!r}; expected one of {allowed}")
    k = read_attr(g, "k", path, what, "int")
    if not 1 <= k <= max(reference.shape[0], 1):
        raise FormatError(f"{path}: model file /knn@k is {k}; expected 1 to {reference.shape[0]} neighbours")
    knn = KNearest(
        names,
        reference,
        codes,
        read_array(g, "mean", path, what, "float", (d,), np.float64),
        read_array(g, "scale", path, what, "float", (d,), np.float64),
        components,
        k,
        text["weights"],
        text["algorithm"],
        text["precision"],
        tc,
    )
    chain, emission = _read_chain(g, names, path, "knn"), None
    if chain is not None:
        k_ = len(names)
        emission = read_array(g, "emission", path, what, "float", (k_, k_), np.float64)
        if not (np.all(emission >= 0) and np.allclose(emission.sum(axis=1), 1.0)):
            raise FormatError(f"{path}: model file /knn/emission: rows must be probabilities summing to 1")
    return AudioClassifier(acfg, knn, read_attr(g, "reject_distance", path, what, "float", 0.0), chain, emission)


def read_model(path: str | Path, sensor: str | None = None) -> ModelFile:
    """Read a model; ``sensor`` ("force"/"audio") refuses a model of the other sensor. Every
    dataset and attribute is checked (kind, shape against the class names and the feature
    configuration), so a damaged file is one FormatError, never a wrong classifier."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        kind = read_attr(f, "sensor", path, "model file", "str")
        if kind not in ("force", "audio"):
            raise FormatError(f"{path}: unknown classifier sensor {kind!r}")
        if sensor is not None and kind != sensor:
            raise FormatError(f"{path}: this is a {kind!r} classifier, not a {sensor!r} one")
        names = _names(f, path)
        training = read_attr(f, "training", path, "model file", "json", {})
        if not isinstance(training, dict):
            raise FormatError(f"{path}: model file attribute 'training' is not a JSON object")
        prov = read_provenance(f, path)
        clf: Classifier
        try:
            clf = _read_bayes(f, names, path) if kind == "force" else _read_knn(f, names, path)
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
    return ModelFile(clf, kind, training, prov)
