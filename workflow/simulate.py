"""The simulation steps: ``lmaps simulate`` (one exploration: its map and ground truth) and
``lmaps experiment paper`` (Tables 3 and 4 of the paper, with a report)."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.scoring import Score
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, step_scope

if TYPE_CHECKING:
    from lmaps.simulation.experiment import PaperSetup

__all__ = [
    "ExperimentPaperOptions",
    "ExperimentPaperResult",
    "ScoreCounts",
    "SimulateOptions",
    "SimulateResult",
    "experiment_paper",
    "simulate",
]

PATH_KINDS = ("raster", "brownian", "file")


@dataclass(frozen=True)
class SimulateOptions(StepOptions):
    """Options of :func:`simulate` (``lmaps simulate``). Lengths in mm.

    path : raster, brownian, or file (``path_file``: CSV x,y,z or .npy, mm);
    exploration : partial (stop at ``contacts`` non-air contacts), complete, or path (all of
    it); environment : a label volume file to mill instead of the paper's block
    (``environment_volume`` names which of its volumes; default initial, else the first);
    misclassify : probability of reporting a wrong label; position_noise : sd per axis (mm).
    """

    command: ClassVar[tuple[str, ...]] = ("simulate",)

    output: Path = arg(flag="-o")
    path: str = arg("raster")
    exploration: str = arg("partial")
    contacts: int = arg(200)
    seed: int = arg(0)
    opt: str = arg("1+2")
    path_file: Path | None = arg(None)
    environment: Path | None = arg(None)
    environment_volume: str | None = arg(None)
    voxel: float = arg(1.0)
    air: float = arg(20.0)
    bone: float = arg(6.0)
    raster_step: float = arg(2.0)
    layer_step: float = arg(2.0)
    brownian_step: float = arg(2.0)
    max_steps: int = arg(2_000_000)
    contact_region: str = arg("tool")
    misclassify: float = arg(0.0)
    position_noise: float = arg(0.0)

    def check(self) -> None:
        """Refuse options that cannot be used, before reading or simulating anything."""
        from lmaps.mapping.voxel_map import MapSettings

        if self.seed < 0:
            raise InputError(f"--seed must be a non-negative integer, got {self.seed}")
        if not 0 <= self.misclassify < 1:  # also refuses nan
            raise InputError(f"--misclassify must be a probability in [0, 1), got {self.misclassify}")
        if not (np.isfinite(self.position_noise) and self.position_noise >= 0):
            raise InputError(f"--position-noise must be a non-negative number of mm, got {self.position_noise}")
        if self.path not in PATH_KINDS:
            raise InputError(f"unknown path {self.path!r}; use brownian, raster or file")
        if self.path == "file" and self.path_file is None:
            raise InputError("--path file needs --path-file")
        MapSettings.from_level(self.opt)

    def setup(self) -> PaperSetup:
        """The :class:`lmaps.simulation.experiment.PaperSetup` these options describe."""
        from lmaps.simulation.experiment import PaperSetup

        return PaperSetup(
            voxel_mm=self.voxel,
            air_mm=self.air,
            bone_mm=self.bone,
            raster_step_mm=self.raster_step,
            raster_layer_step_mm=self.layer_step,
            brownian_step_mm=self.brownian_step,
            brownian_max_steps=self.max_steps,
            contacts=self.contacts,
            contact_region=self.contact_region,
        )


@dataclass(frozen=True)
class ScoreCounts:
    """Correct and incorrect voxels of one view (known voxels only)."""

    correct: int
    incorrect: int


@dataclass(frozen=True)
class SimulateResult(StepResult):
    """What ``lmaps simulate --json`` prints: the run file, the run's steps and non-air
    contacts, why it stopped, the level, and the PTM / TFM scores against its own truth."""

    output: Path
    steps: int
    contacts: int
    stopped: str
    level: str
    ptm: ScoreCounts
    tfm: ScoreCounts
    scores: tuple[Score, Score] = internal()  # (ptm, tfm) with the confusion matrices


def simulate(options: SimulateOptions, reporter: Reporter = NO_REPORT) -> SimulateResult:
    """Simulate one exploration and write its map, ground truth (initial and final
    volumes) and timeline into one map file."""
    from lmaps.formats.map_file import read_volumes, write_map
    from lmaps.formats.path_file import read_path
    from lmaps.formats.provenance import Provenance
    from lmaps.mapping.voxel_map import MapSettings, VoxelMap
    from lmaps.scoring import score_map
    from lmaps.simulation.environment import Environment
    from lmaps.simulation.experiment import misclassification
    from lmaps.simulation.miller import SensorModel
    from lmaps.simulation.miller import simulate as run_sim

    o = options
    o.check()
    setup = o.setup()
    inputs: list[Path] = []
    with step_scope():
        if o.environment is not None:
            grid, labels, vols = read_volumes(o.environment)
            name = o.environment_volume or ("initial" if "initial" in vols else next(iter(vols)))
            if name not in vols:
                raise InputError(f"{o.environment}: no volume {name!r}; it has {sorted(vols)}")
            env = Environment(grid, labels, vols[name])
            lo, hi = tuple(grid.origin_mm), tuple(grid.origin + grid.extent_mm)
            inputs.append(o.environment)
        else:
            env = setup.environment()
            lo, hi = (0.0, 0.0, 0.0), setup.block_mm
        positions: Any
        if o.path == "file":
            assert o.path_file is not None  # check()
            positions = read_path(o.path_file)
            inputs.append(o.path_file)
        else:
            box = (hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
            positions = replace(setup, block_mm=box).path(o.path, o.seed)
            if o.environment is not None:  # the path generator works in block coordinates
                offset = np.asarray(lo)
                positions = (
                    (positions + offset) if isinstance(positions, np.ndarray) else (c + offset for c in positions)
                )
        confusion = misclassification(len(env.labels), o.misclassify)
        sensor = SensorModel(o.contact_region, confusion, o.position_noise, o.seed)
        run = run_sim(
            env,
            positions,
            shapes=setup.shapes,
            sensor=sensor,
            exploration=o.exploration,
            contacts=o.contacts,
            dt_s=setup.dt_s,
            max_steps=o.max_steps,
        )
        settings = MapSettings.from_level(o.opt, setup.shapes)
        m = VoxelMap(env.grid, env.labels, settings)
        m.insert_batch(run.readings, run.times, run.map_positions, run.directions)
        params = {
            **setup.as_dict(),
            "path": o.path,
            "exploration": o.exploration,
            "seed": o.seed,
            "level": settings.level,
            "misclassify": o.misclassify,
            "position_noise_mm": o.position_noise,
        }
        timeline: dict[str, NDArray[Any]] = {
            "times_s": run.times,
            "positions_mm": run.map_positions,
            "true_positions_mm": run.positions,
            "directions": run.directions,
            "labels": run.readings,
            "true_labels": run.true_readings,
        }
        prov = Provenance.capture(params, inputs, o.command_line())
        volumes = {"initial": run.initial, "final": run.final}
        # the simulated run starts at 0 s on its own clock, in the block's frame
        write_map(o.output, m, prov, volumes, timeline, t0_ns=0, clock="simulation", frame_id="block")
    ptm, tfm = score_map(m, run.initial, run.final).pair()
    return SimulateResult(
        output=o.output,
        steps=run.steps,
        contacts=run.contacts,
        stopped=run.stopped,
        level=settings.level,
        ptm=ScoreCounts(ptm.correct, ptm.incorrect),
        tfm=ScoreCounts(tfm.correct, tfm.incorrect),
        scores=(ptm, tfm),
    )


# ---------------------------------------------------------------------------- experiment paper


@dataclass(frozen=True)
class ExperimentPaperOptions(StepOptions):
    """Options of :func:`experiment_paper` (``lmaps experiment paper``): the output folder,
    the Brownian seeds (mean and spread, at least 2) and the sensitivity study (its seeds per
    variant)."""

    command: ClassVar[tuple[str, ...]] = ("experiment", "paper")

    out: Path = arg(Path("out/paper"))
    seeds: int = arg(10)
    sensitivity_seeds: int = arg(2)
    sensitivity: bool = arg(True)
    jobs: int = arg(1)  # 1: in this process; N: N local processes (the cases are independent)
    scheduler: str | None = arg(None)  # a Dask distributed scheduler's address, instead of jobs

    def check(self) -> None:
        if self.jobs < 1:
            raise InputError(f"--jobs {self.jobs}: give at least 1")
        if self.seeds < 2:
            raise InputError(f"--seeds must be at least 2 for a spread, got {self.seeds}")
        if self.sensitivity_seeds < 1:
            raise InputError(f"--sensitivity-seeds must be at least 1, got {self.sensitivity_seeds}")
        if self.out.exists() and not self.out.is_dir():
            raise InputError(f"{self.out}: exists and is not a folder")


@dataclass(frozen=True)
class ExperimentPaperResult(StepResult):
    """The files written (results.json, report.md, report.html), how many of the paper's
    conclusions hold, and the time taken (s) by each part."""

    files: tuple[Path, ...]
    conclusions_held: int
    conclusions: int
    seconds: dict[str, float]
    rows: tuple[dict[str, object], ...] = internal()  # results.json


def experiment_paper(options: ExperimentPaperOptions, reporter: Reporter = NO_REPORT) -> ExperimentPaperResult:
    """Run Tables 3 and 4 (both paths, partial and complete, four levels), the sensitivity
    study, the figures, and write the report. The cases run on ``jobs`` local processes or a
    Dask scheduler; each is seeded, so the results do not depend on where they ran."""
    from lmaps.formats.experiment_report import write_report
    from lmaps.formats.provenance import Provenance
    from lmaps.simulation.experiment import (
        CaseMaps,
        CaseResult,
        PaperSetup,
        check_beyond,
        check_conclusions,
        paper_cases,
        sensitivity_row,
        sensitivity_variants,
        summarise,
    )
    from lmaps.simulation.paper_report import build_report
    from lmaps.workflow.batch_executors import executor, run_in_order

    o = options
    o.check()
    o.out.mkdir(parents=True, exist_ok=True)
    setup = PaperSetup()
    t0 = time.perf_counter()
    cases = paper_cases(o.seeds)
    variants = sensitivity_variants(setup) if o.sensitivity else []
    per_variant = paper_cases(o.sensitivity_seeds)
    in_flight = 2 * o.jobs if o.scheduler is None else 64  # keep every worker busy, not the queue huge
    with executor(o.jobs, o.scheduler, o.out, o.out) as (submit, wait_any):
        with reporter.task("Tables 3 and 4", len(cases)) as advance:
            done = run_in_order(submit, wait_any, [(_paper_case, (setup, p, e, seed, seed == 0))
                                                   for p, e, seed in cases], in_flight, advance)
        t1 = time.perf_counter()
        sens_done = []
        if variants:
            with reporter.task("sensitivity", len(variants) * len(per_variant)) as advance:
                sens_done = run_in_order(submit, wait_any, [(_paper_case, (v, p, e, seed, False))
                                                            for _, _, v in variants for p, e, seed in per_variant],
                                         in_flight, advance)
    results: list[CaseResult] = [res for res, _ in done]
    kept: dict[tuple[str, str], CaseMaps] = {(r.path, r.exploration): maps for r, maps in done if maps is not None}
    rows = summarise(results)
    checks = check_conclusions(rows, setup.environment().grid.n_voxels)
    n = len(per_variant)
    sens = [sensitivity_row(title, value, v, [res for res, _ in sens_done[i * n:(i + 1) * n]])
            for i, (title, value, v) in enumerate(variants)]
    t2 = time.perf_counter()
    figures = [_case_figures(o.out, path, expl, maps) for (path, expl), maps in sorted(
        kept.items(), key=lambda kv: (kv[0][0], kv[0][1] != "partial"))]
    t3 = time.perf_counter()
    prov = Provenance.capture({"seeds": o.seeds, **setup.as_dict()}, command_line=o.command_line())
    seconds = {"experiment": t1 - t0, "sensitivity": t2 - t1, "figures": t3 - t2}
    stamp = f"lmaps {prov.lmaps_version}\n{prov.command_line}"
    report = build_report(setup, results, rows, checks, sens, seconds, stamp, check_beyond(rows))
    files = write_report(o.out, report, [f for pair in figures for f in pair])
    seconds["total"] = time.perf_counter() - t0
    return ExperimentPaperResult(
        files=tuple(files),
        conclusions_held=sum(c.holds for c in checks),
        conclusions=len(checks),
        seconds=seconds,
        rows=tuple(rows),
    )


def _paper_case(setup: Any, path: str, expl: str, seed: int, keep: bool) -> tuple[Any, Any]:
    """One case of the experiment (on a worker): its result, and its maps when ``keep``."""
    from lmaps.simulation.experiment import run_case

    res, maps = run_case(setup, path, expl, seed)
    return res, maps if keep else None


_LOOK = {
    "partial": "after the 200th contact the maps know the voxels along the path and a small part of the "
    "bone layer; compare the PTM with the initial and the TFM with the final environment where they know a label",
    "complete": "after removing the block the TFM should be empty everywhere the tool went and the PTM show the "
    "bone layer over the dura the tool met; smeared layer edges are the naive shape's errors that the "
    "optimisations reduce",
}


def _case_figures(out: Path, path: str, expl: str, maps: Any) -> tuple[tuple[str, Path], tuple[str, Path]]:
    """The slice through the block's middle and the 3-D label surfaces of one case (seed 0,
    Opt 1+2): the truth before and after, the PTM and the TFM."""
    from lmaps.formats.figures import slices_png, views3d_png
    from lmaps.mapping.views import project

    m = maps.maps["opt1+2"]
    h = m.histories()
    panels = {
        "initial environment": maps.run.initial,
        "final environment": maps.run.final,
        "PTM": project(h, "ptm").reshape(m.grid.shape),
        "TFM": project(h, "tfm").reshape(m.grid.shape),
    }
    name = {"brownian": "Brownian", "raster": "horizontal-parallel"}[path]
    title = f"{name} path, {expl} exploration, Opt 1+2 (seed 0)"
    y = (m.grid.shape[1] // 2 + 0.5) * m.grid.voxel_mm
    slices = slices_png(out / f"fig-{path}-{expl}-slices.png", panels, m.labels, voxel_mm=m.grid.voxel_mm,
                        title=title)
    view3d = views3d_png(out / f"fig-{path}-{expl}-3d.png", panels, m.labels, voxel_mm=m.grid.voxel_mm, title=title)
    where = "mm in the block's frame, from its corner"
    return (
        (f"{title}: the slice y = {y:g} mm through the block's middle ({where}; grey: never observed). "
         f"Look: {_LOOK[expl]}.", slices),
        (f"{title}: the label surfaces in 3-D ({where}; empty space drawn faint). Look at the bone layer's "
         "surface and the dura beneath it where the maps know them.", view3d),
    )
