"""`lmaps simulate`, `lmaps score` and `lmaps experiment paper`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from lmaps.cli._common import emit_json, progress, sub_app

experiment_app = sub_app("Reproduce the paper's experiments.")

Out = Annotated[Path, typer.Option("-o", "--output", help="Run file to write (HDF5 map + ground truth).")]


def simulate(
    output: Out,
    path: Annotated[
        str, typer.Option("--path", help="brownian, raster, or file (with --path-file).")
    ] = "raster",
    exploration: Annotated[
        str, typer.Option(help="partial, complete, or path (the whole path).")
    ] = "partial",
    contacts: Annotated[int, typer.Option(help="Non-air contacts of a partial run.")] = 200,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the Brownian path and of the sensor noise.")] = 0,
    opt: Annotated[str, typer.Option("--opt", help="Optimisations: none, 1, 2 or 1+2.")] = "1+2",
    path_file: Annotated[Path | None, typer.Option(help="Tool-centre path: CSV x,y,z (mm) or .npy.")] = None,
    environment: Annotated[
        Path | None, typer.Option(help="A label volume (HDF5) to mill instead of the block.")
    ] = None,
    environment_volume: Annotated[str | None, typer.Option(help="Which volume of --environment.")] = None,
    voxel: Annotated[float, typer.Option(help="Voxel size of the block (mm).")] = 1.0,
    air: Annotated[float, typer.Option(help="Air above the bone (mm).")] = 20.0,
    bone: Annotated[float, typer.Option(help="Bone thickness (mm).")] = 6.0,
    raster_step: Annotated[float, typer.Option(help="Raster sample spacing along a line (mm).")] = 2.0,
    layer_step: Annotated[float, typer.Option(help="Raster layer spacing (mm).")] = 2.0,
    brownian_step: Annotated[float, typer.Option(help="Brownian RMS step (mm).")] = 2.0,
    max_steps: Annotated[int, typer.Option(help="Longest run (steps).")] = 2_000_000,
    contact_region: Annotated[str, typer.Option(help="What the sensor feels: tool or active.")] = "tool",
    misclassify: Annotated[float, typer.Option(help="Probability of reporting a wrong label.")] = 0.0,
    position_noise: Annotated[float, typer.Option(help="Localisation noise per axis (mm, sd).")] = 0.0,
    json: Annotated[bool, typer.Option("--json", help="Print the run summary as JSON.")] = False,
) -> None:
    """Simulate one exploration and write its map and ground truth (initial/final)."""
    from dataclasses import replace

    import numpy as np

    from lmaps.errors import InputError
    from lmaps.formats.map_file import read_volumes, write_map
    from lmaps.formats.path_file import read_path
    from lmaps.formats.provenance import Provenance
    from lmaps.mapping.voxel_map import MapSettings, VoxelMap
    from lmaps.simulation.environment import Environment
    from lmaps.simulation.experiment import PaperSetup, score_map
    from lmaps.simulation.miller import SensorModel
    from lmaps.simulation.miller import simulate as run_sim

    setup = PaperSetup(
        voxel_mm=voxel,
        air_mm=air,
        bone_mm=bone,
        raster_step_mm=raster_step,
        raster_layer_step_mm=layer_step,
        brownian_step_mm=brownian_step,
        brownian_max_steps=max_steps,
        contacts=contacts,
        contact_region=contact_region,
    )
    inputs: list[Path] = []
    if environment is not None:
        grid, labels, vols = read_volumes(environment)
        name = environment_volume or ("initial" if "initial" in vols else next(iter(vols)))
        if name not in vols:
            raise InputError(f"{environment}: no volume {name!r}; it has {sorted(vols)}")
        env = Environment(grid, labels, vols[name])
        lo, hi = tuple(grid.origin_mm), tuple(grid.origin + grid.extent_mm)
        inputs.append(environment)
    else:
        env = setup.environment()
        lo, hi = (0.0, 0.0, 0.0), setup.block_mm
    if path == "file":
        if path_file is None:
            raise InputError("--path file needs --path-file")
        positions: Any = read_path(path_file)
        inputs.append(path_file)
    elif path in ("raster", "brownian"):
        positions = replace(setup, block_mm=(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])).path(path, seed)
        if environment is not None:  # the path generator works in block coordinates
            offset = np.asarray(lo)
            positions = (
                (positions + offset) if isinstance(positions, np.ndarray) else (c + offset for c in positions)
            )
    else:
        raise InputError(f"unknown path {path!r}; use brownian, raster or file")
    n = len(env.labels)
    confusion = None
    if not 0 <= misclassify < 1:
        raise InputError(f"--misclassify must be a probability in [0, 1), got {misclassify}")
    if misclassify > 0:
        if not 0 <= misclassify < 1:
            raise InputError(f"--misclassify must be in [0, 1), got {misclassify}")
        confusion = np.full((n, n), misclassify / max(1, n - 2))
        confusion[:, 0] = 0.0  # never report unknown
        np.fill_diagonal(confusion, 1 - misclassify)
        confusion /= confusion.sum(axis=1, keepdims=True)
    sensor = SensorModel(contact_region, confusion, position_noise, seed)
    run = run_sim(
        env,
        positions,
        shapes=setup.shapes,
        sensor=sensor,
        exploration=exploration,
        contacts=contacts,
        dt_s=setup.dt_s,
        max_steps=max_steps,
    )
    settings = MapSettings.from_level(opt, setup.shapes)
    m = VoxelMap(env.grid, env.labels, settings)
    m.insert_batch(run.readings, run.times, run.map_positions, run.directions)
    params = {
        **setup.as_dict(),
        "path": path,
        "exploration": exploration,
        "seed": seed,
        "level": settings.level,
        "misclassify": misclassify,
        "position_noise_mm": position_noise,
    }
    timeline = {
        "times_s": run.times,
        "positions_mm": run.map_positions,
        "true_positions_mm": run.positions,
        "directions": run.directions,
        "labels": run.readings,
        "true_labels": run.true_readings,
    }
    write_map(
        output, m, Provenance.capture(params, inputs), {"initial": run.initial, "final": run.final}, timeline
    )
    ptm, tfm = score_map(m, run)
    summary = {
        "output": str(output),
        "steps": run.steps,
        "contacts": run.contacts,
        "stopped": run.stopped,
        "level": settings.level,
        "ptm": {"correct": ptm.correct, "incorrect": ptm.incorrect},
        "tfm": {"correct": tfm.correct, "incorrect": tfm.incorrect},
    }
    if json:
        emit_json(summary)
    else:
        typer.echo(
            f"{output}: {run.steps} steps, {run.contacts} contacts ({run.stopped}); {settings.level}: "
            f"PTM {ptm.correct}/{ptm.incorrect}, TFM {tfm.correct}/{tfm.incorrect} (correct/incorrect)"
        )


def score_cmd(
    map_path: Annotated[Path, typer.Argument(metavar="MAP", help="A map file (e.g. from lmaps simulate).")],
    truth: Annotated[
        Path | None,
        typer.Option(
            help="Ground truth: a volume or map file with 'initial' "
            "(scored against the PTM) and/or 'final' (TFM); default: "
            "the map file's own volumes."
        ),
    ] = None,
    json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Score PTM against the initial and TFM against the final environment (known voxels)."""
    from lmaps.errors import InputError
    from lmaps.formats.map_file import read_map, read_volumes
    from lmaps.mapping.views import project
    from lmaps.scoring import score

    mf = read_map(map_path)
    m = mf.map
    if truth is None:
        vols, grid, labels = mf.volumes, m.grid, m.labels
        if not vols:
            raise InputError(f"{map_path}: has no ground-truth volumes; give --truth")
    else:
        grid, labels, vols = read_volumes(truth)
    if grid.shape != m.grid.shape or grid.voxel_mm != m.grid.voxel_mm or grid.origin_mm != m.grid.origin_mm:
        raise InputError(
            f"{truth}: truth grid {grid.shape} at {grid.voxel_mm} mm from {grid.origin_mm} does not "
            f"match the map's {m.grid.shape} at {m.grid.voxel_mm} mm from {m.grid.origin_mm}"
        )
    if labels.names != m.labels.names:
        raise InputError(
            f"{truth}: truth labels {list(labels.names)} differ from the map's {list(m.labels.names)}"
        )
    if "initial" not in vols and "final" not in vols:
        if len(vols) != 1:
            raise InputError(f"{truth}: name the truth volumes 'initial' and 'final'; found {sorted(vols)}")
        only = next(iter(vols.values()))
        vols = {"initial": only, "final": only}
    h = m.histories()
    out: dict[str, Any] = {}
    for view, key in (("ptm", "initial"), ("tfm", "final")):
        if key in vols:
            out[view] = score(project(h, view).reshape(m.grid.shape), vols[key], m.labels).as_dict()
    if json:
        emit_json(out)
        return
    for view, s in out.items():
        typer.echo(
            f"{view.upper()}: {s['correct']} correct, {s['incorrect']} incorrect of {s['known']} known "
            f"voxels ({100 * s['known_share']:.1f} % of {s['total']})"
        )


@experiment_app.command("paper")
def paper(
    out: Annotated[
        Path, typer.Option("--out", help="Folder for report.md, report.html, results.json.")
    ] = Path("out/paper"),
    seeds: Annotated[int, typer.Option(help="Brownian seeds (mean and spread).")] = 10,
    sensitivity_seeds: Annotated[int, typer.Option(min=1, help="Brownian seeds per sensitivity variant.")] = 2,
    no_sensitivity: Annotated[
        bool, typer.Option("--no-sensitivity", help="Skip the sensitivity study.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Run Tables 3 and 4 (both paths, partial and complete, four levels) and write a report."""
    from lmaps.errors import InputError
    from lmaps.formats.experiment_report import write_report
    from lmaps.formats.figures import slices_png, views3d_png
    from lmaps.formats.provenance import Provenance
    from lmaps.mapping.views import project
    from lmaps.simulation.experiment import (
        PaperSetup,
        check_conclusions,
        paper_cases,
        run_case,
        sensitivity,
        summarise,
    )
    from lmaps.simulation.paper_report import build_report

    if seeds < 2:
        raise InputError(f"--seeds must be at least 2 for a spread, got {seeds}")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    setup = PaperSetup()
    t0 = time.perf_counter()
    results, kept = [], {}
    cases = paper_cases(seeds)
    with progress("Tables 3 and 4", len(cases), not quiet) as advance:
        for path, expl, seed in cases:
            res, maps = run_case(setup, path, expl, seed)
            results.append(res)
            if seed == 0 and expl == "partial":
                kept[path] = maps
            advance(1)
    t1 = time.perf_counter()
    rows = summarise(results)
    checks = check_conclusions(rows, setup.environment().grid.n_voxels)
    sens = [] if no_sensitivity else sensitivity(setup, sensitivity_seeds)
    t2 = time.perf_counter()
    figures = []
    for path, maps in kept.items():
        m = maps.maps["opt1+2"]
        h = m.histories()
        panels = {
            "initial environment": maps.run.initial,
            "final environment": maps.run.final,
            "PTM": project(h, "ptm").reshape(m.grid.shape),
            "TFM": project(h, "tfm").reshape(m.grid.shape),
        }
        name = {"brownian": "Brownian", "raster": "horizontal-parallel"}[path]
        title = f"{name} path, partial exploration, Opt 1+2 (seed 0)"
        figures.append(
            (
                f"{title}: slice y = 20 mm",
                slices_png(
                    out / f"fig-{path}-slices.png", panels, m.labels, voxel_mm=m.grid.voxel_mm, title=title
                ),
            )
        )
        figures.append(
            (
                f"{title}: 3-D view",
                views3d_png(
                    out / f"fig-{path}-3d.png", panels, m.labels, voxel_mm=m.grid.voxel_mm, title=title
                ),
            )
        )
    t3 = time.perf_counter()
    prov = Provenance.capture({"seeds": seeds, **setup.as_dict()})
    report = build_report(
        setup,
        results,
        rows,
        checks,
        sens,
        {"experiment": t1 - t0, "sensitivity": t2 - t1, "figures": t3 - t2},
        f"lmaps {prov.lmaps_version}\n{prov.command_line}",
    )
    files = write_report(out, report, figures)
    typer.echo("\n".join(str(f) for f in files))
    held = sum(c.holds for c in checks)
    typer.echo(
        f"{held}/{len(checks)} of the paper's conclusions hold; total {time.perf_counter() - t0:.1f} s",
        err=True,
    )
