"""``lmaps pipeline --init DIR``: a draft manifest from what the folder holds, every guess commented."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from lmaps.errors import FormatError
from lmaps.workflow._step import StepOptions, StepResult, arg
from lmaps.workflow.manifest import MANIFEST_NAME, ROLES, Manifest, infer

__all__ = ["InitOptions", "InitResult", "draft_manifest", "init_manifest"]

_WHY = {
    "truth file": "from the kind of its truth.h5",
    "folder name": "from a word of the folder name",
    "default": "guess: no truth file and no telling word in the folder name",
}


def _q(text: str) -> str:
    return json.dumps(text)  # a TOML basic string is a JSON string for these characters


def draft_manifest(m: Manifest) -> str:
    """The text of a manifest that states ``m``'s inferences, each with its reason."""
    rel = m.root.resolve()

    def path(p: Path) -> str:
        try:
            return _q(str(p.resolve().relative_to(rel)))
        except ValueError:
            return _q(str(p))

    lines = [
        f"# lmaps pipeline manifest: a draft written by `lmaps pipeline --init {m.root}`.",
        "# Check every guess (marked 'guess'), then run `lmaps pipeline FOLDER -o OUT`.",
        "# Paths are relative to this file's folder. See docs/pipeline.md for every key.",
        "",
        "[pipeline]",
        "# The tip offset from the tool's drawing (mm, flange frame); used when there is no pivot",
        "# recording and as the start of the pivot calibration.",
        "# blueprint = [0.0, 0.0, 180.0]",
        "# voxel = 0.5      # mm, where no truth grid is given",
        '# opt = "1+2"      # optimisations: none, 1, 2, 1+2',
        "",
        "# [classes]        # recorded label -> map label (unknown, empty, bone, dura)",
        '# cortical = "bone"',
        "",
        "# [models]         # given models instead of training on labelled recordings",
        '# force = "models/force.h5"',
        '# audio = "models/audio.h5"',
    ]
    for r in m.recordings:
        lines += [
            "",
            "[[recording]]",
            f"name = {_q(r.name)}",
            f"role = {_q(r.role)}  # {_WHY.get(r.origin, r.origin)}; "
            f"one of {', '.join(ROLES)}",
            "inputs = [" + ", ".join(path(p) for p in r.inputs) + "]",
        ]
        if r.role == "milling":
            lines.append(f"main = {'true' if r.main else 'false'}  # guess: its map becomes OUT/map.h5")
            lines.append("train = true  # its labels (if any) train the classifiers of the other recordings")
        if r.labels is not None:
            lines.append(f"labels = {path(r.labels)}  # a CSV of label intervals found in the folder")
        else:
            lines.append('# label_topic = "/contact_state"  # a label topic of the recording, if it has one')
        if r.truth is not None:
            lines.append(f"truth = {path(r.truth)}  # ground truth: the maps are scored against it")
        if r.ingest:
            lines.append("[recording.ingest]  # lmaps ingest options by name (docs/ingest.md)")
            lines += [f"{k} = {json.dumps(v)}  # guess: the audio file of the folder" if k == "audio"
                      else f"{k} = {json.dumps(v)}" for k, v in r.ingest]
        else:
            lines.append("# [recording.ingest]  # lmaps ingest options by name, e.g. time_unit = \"ms\"")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class InitOptions(StepOptions):
    command = ("pipeline", "--init")

    folder: Path = arg(positional=True)
    output: Path | None = arg(None, flag="--manifest")


@dataclass(frozen=True)
class InitResult(StepResult):
    manifest: Path
    recordings: int


def init_manifest(options: InitOptions) -> InitResult:
    """Write a draft manifest for ``options.folder`` (``FOLDER/lmaps.toml`` by default);
    an existing file is never overwritten."""
    from lmaps.formats._atomic import atomic_path

    if not options.folder.is_dir():
        raise FormatError(f"{options.folder}: not a folder of recordings")
    target = options.output or options.folder / MANIFEST_NAME
    if target.exists():
        raise FormatError(f"{target}: exists; edit it, or remove it to draft a new one")
    m = infer(options.folder)
    with atomic_path(target) as tmp:
        tmp.write_text(draft_manifest(m), encoding="utf-8")
    return InitResult(target, len(m.recordings))
