"""The pipeline's manifest: which recordings a folder holds, what each is for, and how to read it.

``lmaps.toml`` in the folder (or ``--manifest FILE``)::

    [pipeline]
    blueprint = [0.0, 0.0, 180.0]     # tip offset from the tool's drawing (mm, flange frame)
    voxel = 0.5                       # mm, where no truth grid is given
    opt = "1+2"

    [classes]                         # recorded label -> map label (or a classifier class)
    cortical = "bone"
    membrane = "dura"

    [models]                          # given models instead of training
    force = "models/force.h5"
    removal = "models/removal-law.h5" # a removal law (lmaps removal fit) instead of fitting one

    [navigation]                      # power control replayed on each milling recording
    plan = "plan.seg.nrrd"            # see lmaps.workflow.manifest_navigation

    [[recording]]
    name = "milling-1"
    role = "milling"                  # pivot | compliance | milling | training
    inputs = ["milling-1/robot.csv", "milling-1/ft.csv", "milling-1/audio.wav"]
    main = true                       # its map becomes OUT/map.h5
    train = true                      # its labels train the classifiers of the other recordings
    label_topic = "/contact_state"    # or: labels = "milling-1/intervals.csv"
    truth = "milling-1/truth.h5"      # only where a ground truth exists
    [recording.ingest]                # any lmaps ingest option, by its name: force_topic, columns, ...
    time_unit = "ms"

Paths are relative to the manifest's folder. Without a manifest, every sub-folder holding
recording files is one recording, all its files are used, and roles are inferred (a truth
file's kind, else whole words of the folder name); the pipeline prints what it inferred
and ``lmaps pipeline --init DIR`` writes the same guesses as a draft manifest to edit.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import tomllib

from lmaps.errors import FormatError, InputError
from lmaps.workflow.manifest_navigation import NavigationSpec, parse_navigation

__all__ = ["MANIFEST_NAME", "ROLES", "Manifest", "RecordingSpec", "discover", "load_manifest"]

MANIFEST_NAME = "lmaps.toml"
Role = Literal["pivot", "compliance", "milling", "training"]
ROLES: tuple[Role, ...] = ("pivot", "compliance", "milling", "training")
RECORDING_SUFFIXES = (".mcap", ".bag", ".csv", ".wav", ".flac", ".tsv", ".txt")
# Whole words of a folder name that say its role (a folder 'stiffness-test' is a compliance run).
ROLE_WORDS: dict[str, Role] = {
    "pivot": "pivot",
    "pivoting": "pivot",
    "compliance": "compliance",
    "stiffness": "compliance",
    "deflection": "compliance",
    "training": "training",
    "train": "training",
}
_TOP_KEYS = {"pipeline", "classes", "models", "recording", "navigation"}
_PIPELINE_KEYS = {"blueprint", "voxel", "opt", "smooth"}
_RECORDING_KEYS = {"name", "role", "inputs", "main", "train", "label_topic", "labels", "truth", "ingest"}


@dataclass(frozen=True)
class RecordingSpec:
    """One recording of the manifest (or of the folder's inference).

    ``ingest`` holds lmaps ingest options by field name (validated against IngestOptions);
    ``origin`` says how the role was decided (``manifest``, ``truth file``, ``folder name``,
    ``default``), ``key`` names it in messages (``recording[2] 'milling-1'``).
    """

    name: str
    role: Role
    inputs: tuple[Path, ...]
    main: bool = False
    train: bool = True
    label_topic: str | None = None
    labels: Path | None = None
    truth: Path | None = None
    ingest: tuple[tuple[str, Any], ...] = ()
    origin: str = "manifest"
    key: str = ""

    @property
    def labelled(self) -> bool:
        """Whether training labels may come with it (a label topic is checked after ingest)."""
        return self.labels is not None or self.truth is not None or self.label_topic is not None


@dataclass(frozen=True)
class Manifest:
    """What the pipeline runs on. ``path`` is the manifest file, or None when inferred."""

    root: Path
    path: Path | None
    recordings: tuple[RecordingSpec, ...]
    blueprint: tuple[float, float, float] | None = None
    voxel: float | None = None
    opt: str | None = None
    smooth: str | None = None  # the classifiers' temporal smoothing, force and audio (lmaps.sensing.hmm)
    class_map: tuple[tuple[str, str], ...] = ()
    force_model: Path | None = None
    audio_model: Path | None = None
    removal_law: Path | None = None
    navigation: NavigationSpec | None = None

    def by_role(self, role: Role) -> tuple[RecordingSpec, ...]:
        return tuple(r for r in self.recordings if r.role == role)

    @property
    def main(self) -> RecordingSpec:
        milling = self.by_role("milling")
        return next((r for r in milling if r.main), milling[0])

    def where(self, key: str) -> str:
        """``lmaps.toml: recording[2] 'x'`` for messages (or the folder when inferred)."""
        return f"{self.path}: {key}" if self.path is not None else f"{self.root}: {key}"


def _fail(where: str, message: str) -> InputError:
    return InputError(f"{where}: {message}")


def _check_keys(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise _fail(where, f"unknown key {unknown[0]!r}; expected one of {sorted(allowed)}")


def _path(value: Any, base: Path, where: str, *, must_exist: bool = True) -> Path:
    if not isinstance(value, str) or not value:
        raise _fail(where, f"expected a path (a string), got {value!r}")
    p = Path(value)
    p = p if p.is_absolute() else base / p
    if must_exist and not p.exists():
        raise FormatError(f"{where}: {p} does not exist")
    return p


def _vector3(value: Any, where: str) -> tuple[float, float, float]:
    import math

    if (
        not isinstance(value, list)
        or len(value) != 3
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    ):
        raise _fail(where, f"expected three finite numbers [x, y, z] (mm), got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def _ingest_options(value: Any, where: str) -> tuple[tuple[str, Any], ...]:
    if not isinstance(value, dict):
        raise _fail(where, f"expected a table of lmaps ingest options, got {value!r}")
    from lmaps.workflow.ingest import IngestOptions

    allowed = {f.name for f in dataclasses.fields(IngestOptions)} - {"inputs", "output"}
    _check_keys(value, allowed, where)
    base = Path(where.split(": ")[0]).parent
    out = dict(value)
    if "csv_files" in out:  # "PATH;key=value;..." with PATH relative to the manifest
        files = out["csv_files"] if isinstance(out["csv_files"], list) else [out["csv_files"]]
        if not all(isinstance(f, str) for f in files):
            raise _fail(where, "csv_files must list 'PATH;key=value;...' strings (docs/ingest.md)")
        out["csv_files"] = [str(_path(f.partition(";")[0], base, f"{where}: csv_files")) + f[len(f.partition(";")[0]):]
                            for f in files]
    return tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in sorted(out.items()))


def load_manifest(path: Path) -> Manifest:
    """Read and check a manifest; every error is one line naming the file and the key."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: not valid TOML ({err})") from err
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"{path}: cannot read the manifest ({err})") from err
    base = path.parent
    where = str(path)
    _check_keys(data, _TOP_KEYS, where)
    pipe = data.get("pipeline", {})
    if not isinstance(pipe, dict):
        raise _fail(where, "[pipeline] must be a table")
    _check_keys(pipe, _PIPELINE_KEYS, f"{where}: [pipeline]")
    blueprint = _vector3(pipe["blueprint"], f"{where}: pipeline.blueprint") if "blueprint" in pipe else None
    voxel = pipe.get("voxel")
    if voxel is not None and (isinstance(voxel, bool) or not isinstance(voxel, (int, float)) or not voxel > 0):
        raise _fail(where, f"pipeline.voxel must be a positive number of mm, got {voxel!r}")
    opt = pipe.get("opt")
    if opt is not None:
        from lmaps.mapping.voxel_map import MapSettings

        try:
            MapSettings.from_level(str(opt))
        except InputError as err:
            raise _fail(where, f"pipeline.opt: {err}") from None
    smooth = pipe.get("smooth")
    if smooth is not None:
        from lmaps.sensing.hmm import SMOOTHING

        if smooth not in SMOOTHING:
            raise _fail(where, f"pipeline.smooth must be one of {', '.join(SMOOTHING)}, got {smooth!r}")
    classes = data.get("classes", {})
    if not isinstance(classes, dict) or not all(isinstance(v, str) for v in classes.values()):
        raise _fail(where, "[classes] must map recorded label names to label names (strings)")
    from lmaps.mapping.labels import LabelTable

    targets = LabelTable.default().names
    for name, target in classes.items():
        if target not in targets:
            raise _fail(where, f"classes.{name} = {target!r} is not a map label; map labels are {list(targets)}")
    models = data.get("models", {})
    if not isinstance(models, dict):
        raise _fail(where, "[models] must be a table")
    _check_keys(models, {"force", "audio", "removal"}, f"{where}: [models]")
    recs_raw = data.get("recording", [])
    if not isinstance(recs_raw, list) or not recs_raw:
        raise _fail(where, "no [[recording]] entries; list each recording with its role and inputs")
    recordings = [_recording(i, entry, base, where) for i, entry in enumerate(recs_raw)]
    manifest = Manifest(
        root=base,
        path=path,
        recordings=tuple(recordings),
        blueprint=blueprint,
        voxel=float(voxel) if voxel is not None else None,
        opt=str(opt) if opt is not None else None,
        smooth=str(smooth) if smooth is not None else None,
        class_map=tuple(sorted(classes.items())),
        force_model=_path(models["force"], base, f"{where}: models.force") if "force" in models else None,
        audio_model=_path(models["audio"], base, f"{where}: models.audio") if "audio" in models else None,
        removal_law=_path(models["removal"], base, f"{where}: models.removal") if "removal" in models else None,
        navigation=parse_navigation(data["navigation"], base, where) if "navigation" in data else None,
    )
    check_roles(manifest)
    return manifest


def _recording(i: int, entry: Any, base: Path, where: str) -> RecordingSpec:
    if not isinstance(entry, dict):
        raise _fail(where, f"recording[{i}] must be a table")
    key = f"recording[{i}]" + (f" {entry['name']!r}" if isinstance(entry.get("name"), str) else "")
    at = f"{where}: {key}"
    _check_keys(entry, _RECORDING_KEYS, at)
    name = entry.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", name):
        raise _fail(at, f"name must be a plain file name (letters, digits, . _ -), got {name!r}")
    role = entry.get("role")
    if role not in ROLES:
        raise _fail(at, f"unknown role {role!r}; roles are {', '.join(ROLES)}")
    inputs = entry.get("inputs")
    if isinstance(inputs, str):
        inputs = [inputs]
    if not isinstance(inputs, list) or not inputs:
        raise _fail(at, "inputs must list the recording's files (MCAP, rosbag2 folder, bag, CSV, WAV, FLAC)")
    paths = tuple(_path(p, base, f"{at}: inputs") for p in inputs)
    for flag in ("main", "train"):
        if flag in entry and not isinstance(entry[flag], bool):
            raise _fail(at, f"{flag} must be true or false, got {entry[flag]!r}")
    topic = entry.get("label_topic")
    if topic is not None and (not isinstance(topic, str) or not topic):
        raise _fail(at, f"label_topic must be a topic name, got {topic!r}")
    return RecordingSpec(
        name=name,
        role=cast(Role, role),
        inputs=paths,
        main=bool(entry.get("main", False)),
        train=bool(entry.get("train", True)),
        label_topic=topic,
        labels=_path(entry["labels"], base, f"{at}: labels") if "labels" in entry else None,
        truth=_path(entry["truth"], base, f"{at}: truth") if "truth" in entry else None,
        ingest=_ingest_options(entry["ingest"], f"{at}: ingest") if "ingest" in entry else (),
        origin="manifest",
        key=key,
    )


def check_roles(m: Manifest) -> None:
    """The whole manifest makes sense: unique names, one pivot and one compliance at most,
    at least one milling recording, at most one main."""
    names = [r.name for r in m.recordings]
    for n in names:
        if names.count(n) > 1:
            raise _fail(m.where("recording"), f"two recordings are named {n!r}; names must be unique")
    for role in ("pivot", "compliance"):
        found = [r for r in m.recordings if r.role == role]
        if len(found) > 1:
            raise _fail(
                m.where(found[1].key),
                f"a second {role} recording ({found[0].name!r} is the first); the pipeline uses one",
            )
    milling = m.by_role("milling")
    if not milling:
        raise _fail(m.where("recording"), "no recording has role 'milling': nothing to map")
    mains = [r for r in milling if r.main]
    if len(mains) > 1:
        raise _fail(m.where(mains[1].key), f"main = true is set on {mains[0].name!r} already")
    for r in m.recordings:
        if r.main and r.role != "milling":
            raise _fail(m.where(r.key), f"main = true on a {r.role} recording; only a milling map can be the main map")


def recording_files(folder: Path) -> tuple[tuple[Path, ...], Path | None, Path | None]:
    """(recording inputs, intervals CSV, truth.h5) of one folder: every MCAP, bag, rosbag2
    folder, CSV, WAV and FLAC in it; a CSV of label intervals is labels, not a recording."""
    inputs: list[Path] = []
    labels = truth = None
    for p in sorted(folder.iterdir()):
        if p.name.startswith("."):
            continue
        if p.is_dir():
            if (p / "metadata.yaml").is_file():
                inputs.append(p)
            continue
        if p.name == "truth.h5":
            truth = p
        elif p.suffix.lower() == ".csv" and _is_intervals_csv(p):
            labels = p
        elif p.suffix.lower() in RECORDING_SUFFIXES:
            inputs.append(p)
    if (folder / "metadata.yaml").is_file():  # the folder itself is a rosbag2 recording
        inputs = [folder]
    return tuple(inputs), labels, truth


def _is_intervals_csv(path: Path) -> bool:
    try:
        with path.open(encoding="utf-8-sig", errors="replace") as fh:
            head = {h.strip().lower() for h in fh.readline().split(",")}
    except OSError:
        return False
    return "label" in head and ({"t_start", "t_end"} <= head or {"t_start_ns", "t_end_ns"} <= head)


def _role_of(folder: Path, truth: Path | None) -> tuple[Role, str]:
    if truth is not None:
        from lmaps.formats.truth_file import truth_kind

        kind = truth_kind(truth)
        if kind in ROLES:
            return kind, "truth file"
    for word in re.split(r"[^a-z]+", folder.name.lower()):
        if word in ROLE_WORDS:
            return ROLE_WORDS[word], "folder name"
    return "milling", "default"


def infer(root: Path) -> Manifest:
    """A manifest inferred from a folder: one recording per sub-folder with recording files."""
    recordings: list[RecordingSpec] = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        inputs, labels, truth = recording_files(folder)
        if not inputs:
            continue
        role, origin = _role_of(folder, truth)
        # One audio file beside a bag is the recording's audio (a bag may carry a copy at a
        # lower rate as a topic; ingest would otherwise ask which one to use).
        audio = [p for p in inputs if p.suffix.lower() in (".wav", ".flac")]
        ingest = (("audio", audio[0].name),) if len(audio) == 1 and len(inputs) > 1 else ()
        recordings.append(
            RecordingSpec(
                name=folder.name,
                role=role,
                inputs=inputs,
                labels=labels,
                truth=truth,
                ingest=ingest,
                origin=origin,
                key=f"folder {folder.name!r}",
            )
        )
    if not recordings:
        raise FormatError(
            f"{root}: no recordings found (sub-folders with MCAP, bag, rosbag2, CSV, WAV or FLAC files); "
            f"write a manifest ({MANIFEST_NAME}) or run lmaps pipeline --init {root}"
        )
    milling = [r for r in recordings if r.role == "milling"]
    if milling and not any(r.main for r in milling):
        # The first milling recording (by name) is the main map, unless a raster one exists
        # (the shipped sample data's convention, kept so its main map stays the raster one).
        first = next((r for r in milling if "raster" in r.name), milling[0])
        recordings[recordings.index(first)] = dataclasses.replace(first, main=True)
    m = Manifest(root=root, path=None, recordings=tuple(recordings))
    check_roles(m)
    return m


def discover(root: Path, manifest: Path | None = None) -> Manifest:
    """The manifest given, else ``root/lmaps.toml``, else one inferred from the folder."""
    if manifest is not None:
        if not manifest.is_file():
            raise FormatError(f"{manifest}: no such manifest file")
        return load_manifest(manifest)
    if not root.is_dir():
        raise FormatError(f"{root}: not a folder of recordings")
    if (root / MANIFEST_NAME).is_file():
        return load_manifest(root / MANIFEST_NAME)
    return infer(root)
