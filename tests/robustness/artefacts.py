"""lmaps HDF5 artefacts for the corruption harness: how they are made from ``sample_data``,
how they are damaged, and which commands read each kind.

The artefacts are made once per test session (``conftest.artefacts``) in one folder, with
the lmaps commands themselves (in process), from small crops of the sample recordings (so
that every command on them takes well under a second):

    session   milling-brownian 0-5.5 s (force, pose, audio, labels)   lmaps ingest + crop
    pivot     pivot 0-8 s (pose, force)                               lmaps ingest + crop
    approach  compliance 0-8 s (three approaches)                     lmaps ingest + crop
    tool, compliance, force/audio model, force/audio/fused timeline, map, sim (a simulated map
    with its volumes), volume (initial/final of the truth), view (lmaps map view), truth.

Mutations of an HDF5 artefact (besides the file-level ones of :mod:`cases`): ``del:PATH``
(a dataset removed), ``delattr:PATH@NAME`` (an attribute removed), ``dtype:PATH:str`` and
``dtype:PATH:float`` (the dataset rewritten as fixed-length strings, or as float64 + 0.25
where integers or booleans are stored; strings become integers), ``shape:PATH:drop`` (the
last axis dropped: ``a[..., 0]``), ``shape:PATH:add`` (an axis of 2 added) and
``shape:PATH:short`` (one row fewer).
"""

from __future__ import annotations

import random
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tests.robustness.cases import SAMPLES, Case, mutate

#: Base artefact name -> file name in the artefacts folder.
FILES = {
    "session": "session.h5", "pivot": "pivot.h5", "approach": "approach.h5", "tool": "tool.h5",
    "compliance": "compliance.h5", "model-force": "force_model.h5", "model-audio": "audio_model.h5",
    "timeline-force": "force_tl.h5", "timeline-audio": "audio_tl.h5", "classes": "classes.h5",
    "map": "map.h5", "sim": "sim.h5", "volume": "volume.h5", "view": "view.h5", "truth": "truth.h5",
}
#: Base artefact -> the file kind it is counted under in the table.
KIND = {"session": "session", "pivot": "session", "approach": "session", "tool": "tool",
        "compliance": "compliance", "model-force": "model", "model-audio": "model",
        "timeline-force": "timeline", "timeline-audio": "timeline", "classes": "classes",
        "map": "map", "sim": "map", "volume": "volume", "view": "volume", "truth": "truth"}
TRUTH = SAMPLES / "milling-brownian" / "truth.h5"
_BUILD = ["build", "{session}", "--classes", "{classes}", "--tool", "{tool}", "--compliance",
          "{compliance}", "--grid-from", "{truth}", "--trim", "-o", "out/map.h5", "--quiet", "--json"]


def _build_with(slot: str, value: str) -> list[str]:
    out = list(_BUILD)
    if slot == "grid":
        out[out.index("--grid-from") + 1] = value
    else:
        out[out.index("{" + slot + "}")] = value
    return out


#: Base artefact -> (command name, argv template) of every command that reads it; ``{X}``
#: is the intact artefact X (absolute), ``{M}`` the damaged one; outputs go to ``out/``.
COMMANDS: dict[str, list[tuple[str, list[str]]]] = {
    "session": [
        ("build", _build_with("session", "{M}")),
        ("classify force train", ["classify", "force", "train", "{M}", "--labels", "{truth}", "-o",
                                  "out/m.h5", "--json"]),
        ("classify audio train", ["classify", "audio", "train", "{M}", "--labels", "{truth}", "-o",
                                  "out/m.h5", "--max-reference", "300", "--json"]),
        ("classify force apply", ["classify", "force", "apply", "{model-force}", "{M}", "-o", "out/t.h5",
                                  "--json"]),
        ("classify audio apply", ["classify", "audio", "apply", "{model-audio}", "{M}", "-o", "out/t.h5",
                                  "--json"]),
        ("classify force eval", ["classify", "force", "eval", "{model-force}", "{M}", "--labels", "{truth}",
                                 "--json"]),
        ("classify audio eval", ["classify", "audio", "eval", "{model-audio}", "{M}", "--labels", "{truth}",
                                 "--json"]),
        ("compliance apply", ["compliance", "apply", "{M}", "-c", "{compliance}", "-o", "out/s.h5", "--json"]),
    ],
    "pivot": [("calibrate pivot", ["calibrate", "pivot", "{M}", "--blueprint", "0,0,180", "-o", "out/tool.h5",
                                   "--json"])],
    "approach": [("compliance estimate", ["compliance", "estimate", "{M}", "--tool", "{tool}", "-o",
                                          "out/c.h5", "--json"])],
    "model-force": [
        ("classify force apply", ["classify", "force", "apply", "{M}", "{session}", "-o", "out/t.h5", "--json"]),
        ("classify force eval", ["classify", "force", "eval", "{M}", "{session}", "--labels", "{truth}",
                                 "--json"]),
    ],
    "model-audio": [
        ("classify audio apply", ["classify", "audio", "apply", "{M}", "{session}", "-o", "out/t.h5", "--json"]),
        ("classify audio eval", ["classify", "audio", "eval", "{M}", "{session}", "--labels", "{truth}",
                                 "--json"]),
    ],
    "timeline-force": [
        ("classify fuse", ["classify", "fuse", "{M}", "{timeline-audio}", "-o", "out/f.h5", "--json"]),
        ("classify score", ["classify", "score", "{M}", "--labels", "{truth}", "--json"]),
    ],
    "timeline-audio": [
        ("classify fuse", ["classify", "fuse", "{timeline-force}", "{M}", "-o", "out/f.h5", "--json"]),
        ("classify score", ["classify", "score", "{M}", "--labels", "{truth}", "--json"]),
    ],
    "classes": [
        ("build", _build_with("classes", "{M}")),
        ("classify score", ["classify", "score", "{M}", "--labels", "{truth}", "--json"]),
    ],
    "tool": [
        ("build", _build_with("tool", "{M}")),
        ("calibrate show", ["calibrate", "show", "{M}", "--json"]),
        ("compliance estimate --tool", ["compliance", "estimate", "{approach}", "--tool", "{M}", "-o",
                                        "out/c.h5", "--json"]),
    ],
    "compliance": [
        ("build", _build_with("compliance", "{M}")),
        ("compliance show", ["compliance", "show", "{M}", "--json"]),
        ("compliance apply", ["compliance", "apply", "{session}", "-c", "{M}", "-o", "out/s.h5", "--json"]),
    ],
    "map": [
        ("map info", ["map", "info", "{M}", "--json"]),
        ("map query", ["map", "query", "{M}", "--at", "{at}", "--time", "4", "--json"]),
        ("map view", ["map", "view", "{M}", "--view", "ptm", "-o", "out/v.h5"]),
        ("score", ["score", "{M}", "--truth", "{volume}", "--json"]),
        ("build --grid-from", _build_with("grid", "{M}")),
    ],
    "sim": [
        ("map info", ["map", "info", "{M}", "--json"]),
        ("map query", ["map", "query", "{M}", "--at", "{at-sim}", "--mode", "last", "--json"]),
        ("map view", ["map", "view", "{M}", "-o", "out/v.h5"]),
        ("score", ["score", "{M}", "--json"]),
    ],
    "truth": [
        ("score --truth", ["score", "{map}", "--truth", "{M}", "--json"]),
        ("classify eval --labels", ["classify", "force", "eval", "{model-force}", "{session}", "--labels", "{M}",
                                    "--json"]),
        ("build --grid-from", _build_with("grid", "{M}")),
    ],
    "volume": [
        ("score --truth", ["score", "{map}", "--truth", "{M}", "--json"]),
        ("build --grid-from", _build_with("grid", "{M}")),
    ],
    "view": [("build --grid-from", _build_with("grid", "{M}"))],
}

#: Mutations that give another valid file, per base: members a format documents as
#: optional, an audio track one sample shorter; for every base, the provenance attributes
#: (read with defaults: files of older lmaps versions lack some).
VALID = {
    "tool": ("del:pivot/bootstrap_std_mm", "del:pivot/blueprint_mm"),
    "compliance": ("del:fit/full_matrix_mm_per_n", "del:fit/error_after_cv_mm"),
    "model-audio": ("del:knn/train_counts",),
    "session": ("shape:audio/samples:short",),
    # score scores the PTM against 'initial' and/or the TFM against 'final' (either may be absent)
    **dict.fromkeys(("sim", "truth", "volume"), ("del:volumes/initial", "del:volumes/final")),
}
PROVENANCE = tuple(f"delattr:/@{a}" for a in ("command_line", "lmaps_version", "parameters", "inputs"))


def argv_of(template: list[str], damaged: str, paths: dict[str, str]) -> list[str]:
    """The command line of a template: ``{M}`` -> the damaged file, ``{X}`` -> paths[X]."""
    out = []
    for a in template:
        if a == "{M}":
            out.append(damaged)
        elif a.startswith("{") and a.endswith("}"):
            out.append(paths[a[1:-1]])
        else:
            out.append(a)
    return out


def outputs_of(argv: list[str]) -> list[str]:
    """The output files of a command line (the value of -o)."""
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "-o"]


# -- making the artefacts ---------------------------------------------------------------------

def _crop_session(src: Path, dst: Path, seconds: float) -> None:
    """Keep the first ``seconds`` of every stream of a session (library reader and writer)."""
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import Session, read_session, write_session
    from lmaps.types import AudioLog, ForceLog, LabelLog, PoseLog

    s = read_session(src)
    assert s.pose is not None
    end = int(s.pose.t_ns[0] + seconds * 1e9)
    force = pose = audio = labels = None
    if s.force is not None:
        k = s.force.t_ns < end
        force = ForceLog(s.force.t_ns[k], s.force.force[k], s.force.torque[k], frame_id=s.force.frame_id)
    k = s.pose.t_ns < end
    pose = PoseLog(s.pose.t_ns[k], s.pose.position[k], s.pose.orientation[k], frame_id=s.pose.frame_id,
                   child_frame_id=s.pose.child_frame_id)
    if s.audio is not None:
        n = int((end - s.audio.t0_ns) * s.audio.sample_rate // 1_000_000_000)
        audio = AudioLog(s.audio.samples[:n], s.audio.sample_rate, s.audio.t0_ns)
    if s.labels is not None:
        k = s.labels.t_ns < end
        labels = LabelLog(s.labels.t_ns[k], s.labels.codes[k], s.labels.names)
    write_session(dst, Session(force, pose, audio, labels, s.sources),
                  Provenance.capture({"crop_s": seconds}, [src], "crop"))


def make_artefacts(folder: Path) -> dict[str, str]:
    """Every base artefact inside ``folder``; returns name -> absolute path (plus the query
    points ``at`` and ``at-sim``)."""
    import h5py

    from lmaps.formats.map_file import read_grid, write_volume
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.truth_file import read_truth
    from lmaps.mapping.labels import LabelTable
    from tests.robustness.harness import run_lmaps

    def lm(*args: str) -> None:
        r = run_lmaps(*args)
        assert r.code == 0 and not r.error, f"lmaps {' '.join(args)}: {r.stderr}{r.error}"

    p = {k: str(folder / v) for k, v in FILES.items()}
    shutil.copy(TRUTH, p["truth"])
    raw = folder / "raw"
    raw.mkdir()
    b = SAMPLES / "milling-brownian"
    lm("ingest", str(b / "recording.mcap"), str(b / "audio.flac"), "-o", str(raw / "s.h5"), "--quiet")
    _crop_session(raw / "s.h5", Path(p["session"]), 5.5)
    lm("ingest", str(SAMPLES / "pivot" / "recording.mcap"), "-o", str(raw / "p.h5"), "--quiet")
    _crop_session(raw / "p.h5", Path(p["pivot"]), 8.0)
    lm("ingest", str(SAMPLES / "compliance" / "recording.mcap"), "-o", str(raw / "a.h5"), "--quiet")
    _crop_session(raw / "a.h5", Path(p["approach"]), 8.0)
    shutil.rmtree(raw)
    lm("calibrate", "pivot", p["pivot"], "--blueprint", "0,0,180", "-o", p["tool"])
    lm("compliance", "estimate", p["approach"], "--tool", p["tool"], "-o", p["compliance"])
    lm("classify", "force", "train", p["session"], "--labels", p["truth"], "-o", p["model-force"])
    lm("classify", "audio", "train", p["session"], "--labels", p["truth"], "-o", p["model-audio"],
       "--max-reference", "300")
    lm("classify", "force", "apply", p["model-force"], p["session"], "-o", p["timeline-force"])
    lm("classify", "audio", "apply", p["model-audio"], p["session"], "-o", p["timeline-audio"])
    lm("classify", "fuse", p["timeline-force"], p["timeline-audio"], "-o", p["classes"])
    lm("build", p["session"], "--classes", p["classes"], "--tool", p["tool"], "--compliance", p["compliance"],
       "--grid-from", p["truth"], "--trim", "-o", p["map"], "--quiet")
    lm("simulate", "-o", p["sim"], "--contacts", "10", "--voxel", "2", "--air", "6", "--bone", "4")
    lm("map", "view", p["map"], "-o", p["view"])
    t = read_truth(p["truth"])
    assert t.environment is not None
    e = t.environment
    grid, _ = read_grid(p["truth"])
    write_volume(p["volume"], grid, LabelTable(e.label_names, e.label_ranks),
                 {"initial": e.initial, "final": e.final}, Provenance.capture({}, [p["truth"]], "volume"))
    # a query point where the map knows something: the first tip of its timeline
    with h5py.File(p["map"], "r") as f:
        p["at"] = ",".join(f"{x:.3f}" for x in f["timeline/positions_mm"][len(f["timeline/t_ns"]) // 2])
    with h5py.File(p["sim"], "r") as f:
        p["at-sim"] = ",".join(f"{x:.3f}" for x in f["timeline/positions_mm"][10])
    return p


# -- members and mutations --------------------------------------------------------------------

def members(path: Path) -> tuple[list[str], list[str]]:
    """(dataset paths, attribute paths ``OBJ@NAME``) of an HDF5 file."""
    import h5py

    ds: list[str] = []
    attrs = [f"/@{a}" for a in h5py.File(path, "r").attrs]
    with h5py.File(path, "r") as f:
        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset):
                ds.append(name)
            attrs.extend(f"{name}@{a}" for a in obj.attrs)
        f.visititems(visit)
    return ds, attrs


FILE_MUTATIONS = ("empty", "dir", "trunc:8", "trunc@100", "trunc@500", "trunc@900", "trunc-1",
                  *(f"flip:{s}:{k}" for s in range(4) for k in (1, 16)))


def mutations(path: Path, family: str) -> list[str]:
    """Every mutation of one family (file, del, delattr, dtype, shape) of an artefact."""
    import h5py

    if family == "file":
        return list(FILE_MUTATIONS)
    ds, attrs = members(path)
    if family == "del":
        return [f"del:{d}" for d in ds]
    if family == "delattr":
        return [f"delattr:{a}" for a in attrs]
    out = []
    with h5py.File(path, "r") as f:
        for d in ds:
            obj = f[d]
            if family == "dtype":
                out.append(f"dtype:{d}:str" if obj.dtype.kind not in "OSU" else f"dtype:{d}:int")
                if obj.dtype.kind in "iub":
                    out.append(f"dtype:{d}:float")
            elif family == "shape":
                out += [f"shape:{d}:drop", f"shape:{d}:add"]
                if obj.ndim and obj.shape[0] > 1:
                    out.append(f"shape:{d}:short")
    return out


def _rewrite(f: Any, name: str, data: np.ndarray) -> None:
    import h5py

    attrs = dict(f[name].attrs)
    del f[name]
    if data.dtype.kind == "O":
        ds = f.create_dataset(name, data=data.astype(object), dtype=h5py.string_dtype())
    else:
        ds = f.create_dataset(name, data=data)
    ds.attrs.update(attrs)


def mutate_h5(src: Path, dst: Path, mutation: str) -> None:
    """Write the damaged copy of artefact ``src`` at ``dst``."""
    import h5py

    family = mutation.split(":", 1)[0]
    if family not in ("del", "delattr", "dtype", "shape"):
        mutate(src, dst, Case("hdf5", src.stem, mutation))
        return
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        if family == "del":
            del f[mutation[4:]]
            return
        if family == "delattr":
            obj, name = mutation[8:].rsplit("@", 1)
            del (f if obj == "/" else f[obj]).attrs[name]
            return
        _, name, how = mutation.split(":")
        a = np.asarray(f[name][()])
        if how == "str":
            b = np.asarray(a.astype(str)).astype("S")
        elif how == "int":
            b = np.arange(a.size, dtype=np.int64).reshape(a.shape)
        elif how == "float":
            b = a.astype(np.float64) + 0.25
        elif how == "drop":
            b = (a[..., 0] if a.ndim and a.shape[-1] else np.zeros(a.shape[:-1], a.dtype) if a.ndim
                 else a.reshape(1)[:0])
        elif how == "add":
            b = np.stack([a, a], axis=-1)
        else:  # short
            b = a[:-1]
        _rewrite(f, name, np.asarray(b))


@dataclass(frozen=True)
class ArtCase:
    base: str
    mutation: str

    @property
    def kind(self) -> str:
        return KIND[self.base]

    @property
    def checked(self) -> bool:
        """HDF5 has no checksum over raw data (nor, as h5py writes it, over metadata): a byte
        flip may make another valid file; so do the mutations of ``VALID`` and ``PROVENANCE``."""
        if self.mutation.startswith("flip"):
            return False
        return self.mutation not in VALID.get(self.base, ()) + PROVENANCE

    @property
    def id(self) -> str:
        return f"{self.base}:{self.mutation}"


FAMILIES = ("file", "del", "delattr", "dtype", "shape")


def sample(cases: list[ArtCase], n: int, seed: int) -> list[ArtCase]:
    rng = random.Random(seed)
    return rng.sample(cases, min(n, len(cases)))
