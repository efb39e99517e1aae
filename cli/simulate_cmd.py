"""`lmaps simulate`, `lmaps score` and `lmaps experiment paper`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from lmaps.cli._common import cli_reporter, emit_json, sub_app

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
    from lmaps.workflow.simulate import SimulateOptions
    from lmaps.workflow.simulate import simulate as run_simulate

    options = SimulateOptions(
        output=output,
        path=path,
        exploration=exploration,
        contacts=contacts,
        seed=seed,
        opt=opt,
        path_file=path_file,
        environment=environment,
        environment_volume=environment_volume,
        voxel=voxel,
        air=air,
        bone=bone,
        raster_step=raster_step,
        layer_step=layer_step,
        brownian_step=brownian_step,
        max_steps=max_steps,
        contact_region=contact_region,
        misclassify=misclassify,
        position_noise=position_noise,
    )
    r = run_simulate(options)
    if json:
        emit_json(r.to_json())
    else:
        typer.echo(
            f"{r.output}: {r.steps} steps, {r.contacts} contacts ({r.stopped}); {r.level}: "
            f"PTM {r.ptm.correct}/{r.ptm.incorrect}, TFM {r.tfm.correct}/{r.tfm.incorrect} (correct/incorrect)"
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
    from lmaps.workflow.score import ScoreOptions, score

    r = score(ScoreOptions(map=map_path, truth=truth))
    if json:
        emit_json(r.to_json())
        return
    for view, s in (("ptm", r.ptm), ("tfm", r.tfm)):
        if s is not None:
            print_score(view, s)


def print_score(view: str, s: Any) -> None:
    """One view's score: correct and incorrect of the known voxels, the share correct, the
    share of the grid known, then the confusion matrix (rows truth, known voxels only)."""
    from lmaps.cli._common import table

    right = f"{100 * s.correct / s.known:.1f} % correct" if s.known else "none known"
    typer.echo(f"{view.upper()}: {s.correct} correct, {s.incorrect} incorrect of {s.known} known "
               f"voxels ({right}); known: {s.known} of {s.total} voxels "
               f"({100 * s.known_share:.1f} %)")
    keep = [i for i, n in enumerate(s.labels) if n != "unknown"]  # the view's unknown is unscored
    rows = [[n, *(str(int(s.confusion[i, j])) for j in keep)] for i, n in enumerate(s.labels)
            if i in keep or int(s.confusion[i].sum())]
    for line in table([f"truth \\ {view.upper()}", *(s.labels[j] for j in keep)], rows, "  "):
        typer.echo(line)


@experiment_app.command("paper")
def paper(
    out: Annotated[
        Path, typer.Option("-o", "--out", help="Folder for report.md, report.html, results.json.")
    ] = Path("out/paper"),
    seeds: Annotated[int, typer.Option(help="Brownian seeds (mean and spread).")] = 10,
    sensitivity_seeds: Annotated[int, typer.Option(min=1, help="Brownian seeds per sensitivity variant.")] = 2,
    no_sensitivity: Annotated[
        bool, typer.Option("--no-sensitivity", help="Skip the sensitivity study.")
    ] = False,
    jobs: Annotated[int, typer.Option("--jobs", help="Run the cases on N local processes (1: in this "
                                      "process). The results do not depend on N.")] = 1,
    scheduler: Annotated[str | None, typer.Option(help="Run the cases on a Dask distributed scheduler at this "
                                                  "address (pip install 'lmaps[dask]').")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Run Tables 3 and 4 (both paths, partial and complete, four levels) and write a report."""
    from lmaps.workflow.simulate import ExperimentPaperOptions, experiment_paper

    options = ExperimentPaperOptions(
        out=out, seeds=seeds, sensitivity_seeds=sensitivity_seeds, sensitivity=not no_sensitivity, jobs=jobs,
        scheduler=scheduler,
    )
    r = experiment_paper(options, cli_reporter(quiet))
    typer.echo("\n".join(str(f) for f in r.files))
    typer.echo(
        f"{r.conclusions_held}/{r.conclusions} of the paper's conclusions hold; total {r.seconds['total']:.1f} s",
        err=True,
    )


def _floats(text: str, flag: str) -> tuple[float, ...]:
    from lmaps.errors import InputError

    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise InputError(f"{flag} {text!r}: give numbers separated by commas, e.g. 0,20,50") from None


@experiment_app.command("navigation")
def navigation(
    out: Annotated[
        Path, typer.Option("-o", "--out", help="Folder for results.json, report.md, report.html and figures.")
    ] = Path("out/navigation"),
    seeds: Annotated[int, typer.Option(help="Seeds (registration directions) per error.")] = 10,
    latency_ms: Annotated[str, typer.Option(help="Latencies (ms), comma-separated.")] = "0,20,50",
    registration_mm: Annotated[str, typer.Option(help="Registration errors of the plan (mm), comma-separated.")] = (
        "0,1,2"
    ),
    confusion: Annotated[float, typer.Option(help="Probability that the sensor reports a wrong label.")] = 0.0,
    confusion_file: Annotated[
        Path | None, typer.Option(help="The sensor's confusion matrix (.npy or CSV; rows true, columns reported).")
    ] = None,
    safety_mm: Annotated[float, typer.Option(help="Safety margin (mm): OFF within it.")] = 2.0,
    warning_mm: Annotated[float, typer.Option(help="Warning margin (mm): REDUCED within it.")] = 3.0,
    json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Closed-loop tool power control in the simulator: none, plan only, plan + map, and the plan
    registered by the sensor's contacts + map (issue 15)."""
    from lmaps.workflow.experiment_navigation import ExperimentNavigationOptions, experiment_navigation

    options = ExperimentNavigationOptions(
        out=out,
        seeds=seeds,
        latency_ms=_floats(latency_ms, "--latency-ms"),
        registration_mm=_floats(registration_mm, "--registration-mm"),
        confusion=confusion,
        confusion_file=confusion_file,
        safety_mm=safety_mm,
        warning_mm=warning_mm,
    )
    _print_checks(experiment_navigation(options, cli_reporter(quiet)), 15, json)


def _print_checks(r: Any, issue: int, as_json: bool) -> None:
    """An experiment's result: its JSON, or the files, a line per target check and the count."""
    if as_json:
        emit_json(r.to_json())
        return
    typer.echo("\n".join(str(f) for f in r.files))
    for c in r.checks:
        typer.echo(f"{'ok ' if c['holds'] else 'NO '} {c['claim']}: {c['detail']}")
    typer.echo(f"{r.targets_met}/{r.targets} of issue {issue}'s target checks hold; total {r.seconds:.1f} s", err=True)


def _names(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


@experiment_app.command("registration")
def registration(
    out: Annotated[
        Path, typer.Option("-o", "--out", help="Folder for results.json, report.md, report.html and the figure.")
    ] = Path("out/registration"),
    seeds: Annotated[int, typer.Option(help="Seeds (misalignment directions) per case.")] = 10,
    translation_mm: Annotated[float, typer.Option(help="The CT's misalignment: translation (mm).")] = 2.0,
    rotation_deg: Annotated[float, typer.Option(help="The CT's misalignment: rotation (degrees).")] = 3.0,
    fractions: Annotated[str, typer.Option(help="Shares of the path milled when registering, comma-separated.")] = (
        "0.1,0.25,0.5,1"
    ),
    confusion: Annotated[float, typer.Option(help="Probability that the sensor reports a wrong label.")] = 0.0,
    environments: Annotated[str, typer.Option(help="Environments: ridged, flat.")] = "ridged,flat",
    paths: Annotated[str, typer.Option(help="Paths: raster, brownian.")] = "raster,brownian",
    explorations: Annotated[str, typer.Option(help="Explorations: complete, partial.")] = "complete,partial",
    json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Maps from a simulated milling registered to a misaligned CT of their environment (issue 19)."""
    from lmaps.workflow.experiment_registration import ExperimentRegistrationOptions, experiment_registration

    options = ExperimentRegistrationOptions(
        out=out,
        seeds=seeds,
        translation_mm=translation_mm,
        rotation_deg=rotation_deg,
        fractions=_floats(fractions, "--fractions"),
        confusion=confusion,
        environments=_names(environments),
        paths=_names(paths),
        explorations=_names(explorations),
    )
    _print_checks(experiment_registration(options, cli_reporter(quiet)), 19, json)
