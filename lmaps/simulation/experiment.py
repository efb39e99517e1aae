"""The paper's simulation experiment (Section V, Tables 3 and 4).

One exploration (path, stopping rule, seed) is simulated once; the same path and sensor
readings then feed the four optimisation levels, whose maps are scored PTM against the
initial and TFM against the final environment. Every choice the paper leaves open is a
field of :class:`PaperSetup`, and the report lists the values used.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.voxel_map import ALL_LEVELS, LEVEL_TITLES, LEVELS, MapSettings, VoxelMap
from lmaps.scoring import Score, score_map
from lmaps.simulation.environment import Environment, layered_block
from lmaps.simulation.miller import SensorModel, SimulationRun, simulate
from lmaps.simulation.paper_tables import paper_value
from lmaps.simulation.paths import brownian_chunks, raster_path

PATHS = ("brownian", "raster")
EXPLORATIONS = ("partial", "complete")
#: the tables' columns: the paper's four levels, then the methods beyond the paper (issue 17):
#: Optimization 3, and the reading votes (a PTM from the entries; its TFM is Opt 1+2's map's)
COLUMNS = (*ALL_LEVELS, "votes")
COLUMN_TITLES = {**LEVEL_TITLES, "votes": "Votes"}
BEYOND = tuple(c for c in COLUMNS if c not in LEVELS)


@dataclass(frozen=True)
class PaperSetup:
    """The experiment's parameters; defaults are the paper's values and our decisions.

    From the paper: 40 mm block, 1 mm voxels, bone 6 mm, tool 4.5 mm, active shape
    5.5 mm, raster line offset 75 % of the tool radius, 200 contacts for partial runs.
    Decided (the paper is silent): 20 mm of air above the bone and dura below; raster
    samples 2 mm apart along a line and layers 2 mm apart, starting at the top of the box;
    Brownian RMS step 2 mm from the top centre; tool centres kept within the block's box;
    the sensor feels the tool sphere; one step per 0.1 s.
    """

    block_mm: tuple[float, float, float] = (40.0, 40.0, 40.0)
    voxel_mm: float = 1.0
    air_mm: float = 20.0
    bone_mm: float = 6.0
    tool_diameter_mm: float = 4.5
    active_diameter_mm: float = 5.5
    subvoxel: int = 4
    raster_step_mm: float = 2.0
    raster_layer_step_mm: float = 2.0
    raster_line_offset_frac: float = 0.75
    brownian_step_mm: float = 2.0
    brownian_max_steps: int = 2_000_000
    contacts: int = 200
    contact_region: str = "tool"
    dt_s: float = 0.1
    misclassification: float = 0.0  # the sensor's wrong-label probability (0: the paper's perfect sensor)

    def __post_init__(self) -> None:
        positive = {"voxel_mm": self.voxel_mm, "raster_step_mm": self.raster_step_mm,
                    "raster_layer_step_mm": self.raster_layer_step_mm, "brownian_step_mm": self.brownian_step_mm,
                    "raster_line_offset_frac": self.raster_line_offset_frac, "dt_s": self.dt_s,
                    **{f"block_mm[{i}]": b for i, b in enumerate(self.block_mm)}}
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive number, got {value}")
        for name, value in (("air_mm", self.air_mm), ("bone_mm", self.bone_mm)):
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"{name} must be a non-negative number of mm, got {value}")
        if self.air_mm + self.bone_mm > self.block_mm[2]:
            raise InputError(f"air ({self.air_mm} mm) and bone ({self.bone_mm} mm) exceed the block height "
                             f"({self.block_mm[2]} mm)")
        misclassification(4, self.misclassification)  # validates it
        if self.contacts < 1 or self.brownian_max_steps < 1:
            raise InputError("contacts and brownian_max_steps must be at least 1")
        self.shapes  # noqa: B018 - validates the diameters

    @property
    def shapes(self) -> ShapeSpec:
        return ShapeSpec(self.tool_diameter_mm, self.active_diameter_mm, self.subvoxel)

    def environment(self) -> Environment:
        dura = self.block_mm[2] - self.air_mm - self.bone_mm
        return layered_block(
            self.block_mm, self.voxel_mm, (("empty", self.air_mm), ("bone", self.bone_mm), ("dura", dura))
        )

    def path(self, kind: str, seed: int = 0) -> NDArray[np.float64] | Iterator[NDArray[np.float64]]:
        lo, hi = (0.0, 0.0, 0.0), self.block_mm
        if kind == "raster":
            offset = self.raster_line_offset_frac * self.tool_diameter_mm / 2
            return raster_path(
                lo,
                hi,
                line_offset_mm=offset,
                step_mm=self.raster_step_mm,
                layer_step_mm=self.raster_layer_step_mm,
            )
        if kind == "brownian":
            return brownian_chunks(lo, hi, step_mm=self.brownian_step_mm, seed=seed)
        raise ValueError(f"unknown path {kind!r}; use brownian or raster")

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class CaseResult:
    """One exploration scored at every level: scores[level] = (ptm, tfm)."""

    path: str
    exploration: str
    seed: int
    steps: int
    contacts: int
    stopped: str
    scores: dict[str, tuple[Score, Score]]


@dataclass(frozen=True)
class CaseMaps:
    """The maps and ground truth of one case, kept for figures."""

    run: SimulationRun
    maps: dict[str, VoxelMap] = field(default_factory=dict)


def misclassification(n_labels: int, p: float) -> NDArray[np.float64] | None:
    """(L, L) confusion of a sensor that reports a wrong label with probability ``p``, spread
    evenly over the other known labels (never unknown); None for a perfect sensor (p = 0)."""
    if not 0 <= p < 1:
        raise InputError(f"misclassification probability must be in [0, 1), got {p}")
    if p == 0:
        return None
    confusion = np.full((n_labels, n_labels), p / max(1, n_labels - 2))
    confusion[:, 0] = 0.0  # never report unknown
    np.fill_diagonal(confusion, 1 - p)
    out: NDArray[np.float64] = confusion / confusion.sum(axis=1, keepdims=True)
    return out


def build_maps(
    env: Environment, run: SimulationRun, shapes: ShapeSpec, levels: Iterable[str] = ALL_LEVELS
) -> dict[str, VoxelMap]:
    """The same timeline entered at each optimisation level."""
    maps = {}
    for level in levels:
        m = VoxelMap(env.grid, env.labels, MapSettings.from_level(level, shapes))
        m.insert_batch(run.readings, run.times, run.map_positions, run.directions)
        maps[level] = m
    return maps


def score_run(m: VoxelMap, run: SimulationRun) -> tuple[Score, Score]:
    """(PTM, TFM) of a map of ``run`` against the run's initial and final environment."""
    return score_map(m, run.initial, run.final).pair()


def vote_score(m: VoxelMap, run: SimulationRun) -> Score:
    """The reading votes' PTM of ``run`` (on ``m``'s grid and shapes) against the initial environment."""
    from lmaps.mapping.votes import count_votes, vote_labels
    from lmaps.scoring import score

    votes = count_votes(m.stencils, len(m.labels.names), run.readings, run.map_positions, run.directions)
    return score(vote_labels(votes, m.labels), np.asarray(run.initial).reshape(-1), m.labels)


def run_case(
    setup: PaperSetup, path: str, exploration: str, seed: int = 0, sensor: SensorModel | None = None
) -> tuple[CaseResult, CaseMaps]:
    env = setup.environment()
    sensor = sensor or SensorModel(contact_region=setup.contact_region, seed=seed,
                                   confusion=misclassification(len(env.labels), setup.misclassification))
    run = simulate(
        env,
        setup.path(path, seed),
        shapes=setup.shapes,
        sensor=sensor,
        exploration=exploration,
        contacts=setup.contacts,
        dt_s=setup.dt_s,
        max_steps=setup.brownian_max_steps,
    )
    maps = build_maps(env, run, setup.shapes)
    scores = {level: score_run(m, run) for level, m in maps.items()}
    scores["votes"] = (vote_score(maps["opt1+2"], run), scores["opt1+2"][1])
    result = CaseResult(path, exploration, seed, run.steps, run.contacts, run.stopped, scores)
    return result, CaseMaps(run, maps)


def paper_cases(seeds: int) -> list[tuple[str, str, int]]:
    """(path, exploration, seed) of Tables 3 and 4: Brownian over ``seeds`` seeds."""
    cases = []
    for path in PATHS:
        for exploration in EXPLORATIONS:
            for seed in range(seeds if path == "brownian" else 1):
                cases.append((path, exploration, seed))
    return cases


def summarise(results: list[CaseResult]) -> list[dict[str, object]]:
    """Rows of results.json: per path, exploration, level and view; Brownian as mean and sd."""
    rows: list[dict[str, object]] = []
    for path in PATHS:
        for exploration in EXPLORATIONS:
            group = [r for r in results if r.path == path and r.exploration == exploration]
            if not group:
                continue
            for level in COLUMNS:
                for v, view in enumerate(("ptm", "tfm")):
                    s = [r.scores[level][v] for r in group]
                    c = np.array([x.correct for x in s], dtype=float)
                    w = np.array([x.incorrect for x in s], dtype=float)
                    pc, pw = paper_value(path, exploration, view, level) if level in LEVELS else (None, None)
                    row: dict[str, object] = {
                        "path": path,
                        "exploration": exploration,
                        "level": level,
                        "view": view,
                        "correct": float(c.mean()),
                        "incorrect": float(w.mean()),
                        "paper_correct": pc,
                        "paper_incorrect": pw,
                        "runs": len(group),
                        "steps": float(np.mean([r.steps for r in group])),
                        "contacts": float(np.mean([r.contacts for r in group])),
                    }
                    if len(group) > 1:
                        row["correct_sd"] = float(c.std(ddof=1))
                        row["incorrect_sd"] = float(w.std(ddof=1))
                    rows.append(row)
    return rows


@dataclass(frozen=True)
class Check:
    """A claim (one of the paper's conclusions, or an issue's target) checked against our
    numbers: whether it holds, and the numbers."""

    claim: str
    holds: bool
    detail: str


def _get(
    rows: list[dict[str, object]], path: str, exploration: str, level: str, view: str
) -> tuple[float, float]:
    for r in rows:
        if (r["path"], r["exploration"], r["level"], r["view"]) == (path, exploration, level, view):
            return float(r["correct"]), float(r["incorrect"])  # type: ignore[arg-type]
    raise KeyError((path, exploration, level, view))


def check_conclusions(rows: list[dict[str, object]], total: int, near: float = 0.02) -> list[Check]:
    """The structural facts and the paper's conclusions (Section V), as pass/fail lines."""
    checks = []
    cases = sorted({(str(r["path"]), str(r["exploration"])) for r in rows})
    for path, expl in cases:
        for view in ("ptm", "tfm"):
            k = {lv: sum(_get(rows, path, expl, lv, view)) for lv in LEVELS}
            same = abs(k["none"] - k["opt2"]) < 1e-6 and abs(k["opt1"] - k["opt1+2"]) < 1e-6
            checks.append(
                Check(
                    f"{path} {expl} {view.upper()}: counted voxels agree, Opt -/Opt 2 and Opt 1/Opt 1+2",
                    same,
                    f"{k['none']:.0f} / {k['opt2']:.0f} and {k['opt1']:.0f} / {k['opt1+2']:.0f}",
                )
            )
        if expl == "complete":
            fewest = min(sum(_get(rows, path, expl, lv, "tfm")) for lv in LEVELS)
            checks.append(
                Check(
                    f"{path} complete: (nearly) all {total} voxels counted",
                    fewest >= 0.995 * total,
                    f"fewest counted {fewest:.0f}",
                )
            )
            c, w = _get(rows, path, expl, "opt1+2", "tfm")
            checks.append(
                Check(
                    f"{path} complete: TFM with Opt 1+2 (nearly) all correct",
                    w <= 0.002 * total,
                    f"{c:.0f} / {w:.0f}",
                )
            )
        for view in ("ptm", "tfm"):
            correct = {lv: _get(rows, path, expl, lv, view)[0] for lv in LEVELS}
            best = max(correct.values())
            ours = correct["opt1+2"]
            checks.append(
                Check(
                    f"{path} {expl} {view.upper()}: Opt 1+2 best or near-best (within {near:.0%}) in correct",
                    ours >= (1 - near) * best,
                    f"Opt 1+2 {ours:.0f}, best {best:.0f} ({max(correct, key=correct.__getitem__)})",
                )
            )
        if path == "raster":
            # "a huge positive influence by Optimization 2" (Table 4, partial); for complete
            # runs the paper says "basically the same", its own TFM errors fall by a quarter.
            need = 0.5 if expl == "partial" else 1.0
            for view in ("ptm", "tfm"):
                w0 = _get(rows, path, expl, "none", view)[1]
                w2 = _get(rows, path, expl, "opt2", view)[1]
                word = "hugely (errors at least halved)" if expl == "partial" else "(fewer errors)"
                checks.append(
                    Check(
                        f"raster {expl} {view.upper()}: Opt 2 helps {word}",
                        w2 <= need * w0 if expl == "partial" else w2 < w0 or w0 == w2 == 0,
                        f"incorrect {w0:.0f} -> {w2:.0f}",
                    )
                )
            c0, w0 = _get(rows, path, expl, "none", "tfm")
            c1, w1 = _get(rows, path, expl, "opt1", "tfm")
            checks.append(
                Check(
                    f"raster {expl} TFM: Opt 1 helps (more correct, fewer errors)",
                    c1 > c0 and w1 < w0,
                    f"{c0:.0f}/{w0:.0f} -> {c1:.0f}/{w1:.0f}",
                )
            )
    return checks


def check_beyond(rows: list[dict[str, object]]) -> list[Check]:
    """Issue 17's target for each method beyond the paper: beat Opt 1+2 on the PTM in every
    cell, more correct and fewer incorrect, without losing TFM correct voxels."""
    return [c for cells in _beyond(rows).values() for c in cells]


def _beyond(rows: list[dict[str, object]]) -> dict[str, list[Check]]:
    """:func:`check_beyond`'s checks per method beyond the paper."""
    cases = sorted({(str(r["path"]), str(r["exploration"])) for r in rows})
    out: dict[str, list[Check]] = {}
    for level in BEYOND:
        out[level] = []
        for path, expl in cases:
            (c2, w2), (c3, w3) = _get(rows, path, expl, "opt1+2", "ptm"), _get(rows, path, expl, level, "ptm")
            t2, t3 = _get(rows, path, expl, "opt1+2", "tfm")[0], _get(rows, path, expl, level, "tfm")[0]
            out[level].append(
                Check(
                    f"{path} {expl}: {level} PTM beats Opt 1+2 (more correct, fewer incorrect), TFM not lower",
                    c3 > c2 and w3 < w2 and t3 >= t2,
                    f"PTM {c2:.0f}/{w2:.0f} -> {c3:.0f}/{w3:.0f}; TFM correct {t2:.0f} -> {t3:.0f}",
                )
            )
    return out


def run_experiment(
    setup: PaperSetup, seeds: int = 10, on_case: Callable[[CaseResult], None] | None = None
) -> list[CaseResult]:
    """All cases of Tables 3 and 4."""
    results = []
    for path, exploration, seed in paper_cases(seeds):
        result, _ = run_case(setup, path, exploration, seed)
        results.append(result)
        if on_case is not None:
            on_case(result)
    return results


SENSITIVITY: tuple[tuple[str, str, tuple[object, ...]], ...] = (
    ("raster step and layer step (mm)", "raster_step", (1.0, 2.0, 3.0)),
    ("Brownian RMS step (mm)", "brownian_step_mm", (1.0, 2.0, 4.5)),
    ("contact region felt by the sensor", "contact_region", ("tool", "active")),
    ("air above the bone (mm)", "air_mm", (14.0, 20.0, 26.0)),
    ("voxel size (mm)", "voxel_mm", (0.5, 1.0)),
    ("tool diameter (mm; active shape 1 mm more)", "tool_mm", (3.5, 5.5)),
    ("sensor wrong (probability)", "misclassification", (0.1, 0.2)),
)


def _variant(setup: PaperSetup, key: str, value: object) -> PaperSetup:
    if key == "raster_step":
        step = float(str(value))
        return replace(setup, raster_step_mm=step, raster_layer_step_mm=step)
    if key == "tool_mm":
        d = float(str(value))
        return replace(setup, tool_diameter_mm=d, active_diameter_mm=d + 1.0)
    fields: dict[str, Any] = {key: value}
    return replace(setup, **fields)


def sensitivity_variants(setup: PaperSetup) -> list[tuple[str, object, PaperSetup]]:
    """(parameter title, value, its setup) of every variant of the sensitivity study."""
    return [(title, value, _variant(setup, key, value)) for title, key, values in SENSITIVITY for value in values]


def sensitivity_row(title: str, value: object, s: PaperSetup, res: list[CaseResult]) -> dict[str, object]:
    """One variant's row of the sensitivity study, from its cases' results (``paper_cases``)."""
    rows = summarise(res)

    def cell(path: str, expl: str, level: str, view: str) -> list[float]:
        return list(_get(rows, path, expl, level, view))

    def contacts(path: str) -> float:
        return float(np.mean([r.contacts for r in res if r.path == path and r.exploration == "complete"]))

    return {
        "parameter": title,
        "value": value,
        "raster_partial_ptm_opt2": cell("raster", "partial", "opt2", "ptm"),
        "raster_complete_tfm_none": cell("raster", "complete", "none", "tfm"),
        "raster_complete_tfm_opt1": cell("raster", "complete", "opt1", "tfm"),
        "raster_complete_tfm_opt12": cell("raster", "complete", "opt1+2", "tfm"),
        "brownian_partial_tfm_opt12": cell("brownian", "partial", "opt1+2", "tfm"),
        "brownian_complete_ptm_opt2": cell("brownian", "complete", "opt2", "ptm"),
        # issue 17: the methods beyond the paper against Opt 1+2, PTM
        "beyond_raster_complete_ptm": [cell("raster", "complete", lv, "ptm") for lv in ("opt1+2", *BEYOND)],
        "beyond_brownian_complete_ptm": [cell("brownian", "complete", lv, "ptm") for lv in ("opt1+2", *BEYOND)],
        "beyond_cells_won": {m: sum(c.holds for c in cells) for m, cells in _beyond(rows).items()},
        "raster_complete_contacts": contacts("raster"),
        "brownian_complete_contacts": contacts("brownian"),
        "checks_failed": [c.claim for c in check_conclusions(rows, s.environment().grid.n_voxels) if not c.holds],
    }


def sensitivity(setup: PaperSetup, seeds: int = 3) -> list[dict[str, object]]:
    """How the headline numbers move with the choices that matter most."""
    return [
        sensitivity_row(title, value, s, [run_case(s, p, e, seed)[0] for p, e, seed in paper_cases(seeds)])
        for title, value, s in sensitivity_variants(setup)
    ]
