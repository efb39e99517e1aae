"""The score step: a map's PTM against an initial and its TFM against a final volume."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from lmaps.scoring import Score
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, step_scope

__all__ = ["ScoreOptions", "ScoreResult", "score"]


@dataclass(frozen=True)
class ScoreOptions(StepOptions):
    """Options of :func:`score` (``lmaps score``).

    map : a map file; truth : a volume, map or milling truth file with ``initial`` (scored
    against the PTM) and/or ``final`` (TFM), or one volume used for both; default: the map
    file's own volumes (a simulated run).
    """

    command: ClassVar[tuple[str, ...]] = ("score",)

    map: Path = arg(positional=True)
    truth: Path | None = arg(None)


@dataclass(frozen=True)
class ScoreResult(StepResult):
    """What ``lmaps score --json`` prints: ``ptm`` and/or ``tfm`` (the views the truth has),
    each with correct, incorrect, known, total, known_share, labels and the confusion
    matrix (rows truth, columns the map's view, known voxels only)."""

    ptm: Score | None
    tfm: Score | None
    map: Path = internal()
    truth: Path = internal()  # the file scored against (the map itself when it held the truth)
    truth_volumes: tuple[str, ...] = internal(())  # the volume names used: (initial, final)

    def pair(self) -> tuple[Score, Score]:
        """(ptm, tfm), for callers whose truth has both volumes (InputError otherwise)."""
        from lmaps.scoring import MapScore

        return MapScore(self.ptm, self.tfm).pair()

    def to_json(self) -> dict[str, Any]:
        return {view: s.as_dict() for view, s in (("ptm", self.ptm), ("tfm", self.tfm)) if s is not None}


def score(options: ScoreOptions, reporter: Reporter = NO_REPORT) -> ScoreResult:
    """Score the map against its ground truth (known voxels only). Refuses a truth on
    another grid or with another label table (InputError naming both files)."""
    from lmaps.errors import InputError
    from lmaps.formats.map_file import read_map, read_volumes
    from lmaps.scoring import score_map

    o = options
    with step_scope():
        mf = read_map(o.map)
        m = mf.map
        if o.truth is None:
            vols, grid, labels, truth = mf.volumes, m.grid, m.labels, o.map
            if not vols:
                raise InputError(f"{o.map}: has no ground-truth volumes; give --truth")
        else:
            grid, labels, vols = read_volumes(o.truth)
            truth = o.truth
        names = {"initial": "initial", "final": "final"}
        if "initial" not in vols and "final" not in vols:
            if len(vols) != 1:
                raise InputError(f"{truth}: name the truth volumes 'initial' and 'final'; found {sorted(vols)}")
            only = next(iter(vols))
            names = {"initial": only, "final": only}
        initial, final = (vols.get(names[k]) for k in ("initial", "final"))
        s = score_map(
            m, initial, final, truth_grid=grid, truth_labels=labels, truth_name=str(truth), map_name=str(o.map)
        )
    used = tuple(names[k] for k, v in (("initial", initial), ("final", final)) if v is not None)
    return ScoreResult(ptm=s.ptm, tfm=s.tfm, map=o.map, truth=truth, truth_volumes=used)
