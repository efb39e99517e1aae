"""`lmaps pipeline DIR -o OUT` (the main job) and `lmaps pipeline --init DIR` (a draft manifest)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import cli_reporter, emit_json, parse_vector

SOME_FAILED = 6  # exit code: some recordings failed (the others, summary.json and the report are written)


def pipeline(
    folder: Annotated[Path, typer.Argument(help="A folder of recordings (one sub-folder each), e.g. sample_data/.")],
    out: Annotated[
        Path | None, typer.Option("-o", "--output", help="Output folder: report, maps, every artefact.")
    ] = None,
    init: Annotated[
        bool,
        typer.Option("--init", help="Write a draft manifest (FOLDER/lmaps.toml) from what FOLDER holds; run nothing."),
    ] = False,
    manifest: Annotated[
        Path | None, typer.Option(help="The manifest (default: FOLDER/lmaps.toml, else roles are inferred).")
    ] = None,
    blueprint: Annotated[
        str | None,
        typer.Option(help="Blueprint tip offset X,Y,Z (mm); default: the manifest's, or a synthetic truth's."),
    ] = None,
    opt: Annotated[str | None, typer.Option("--opt", help="Optimisations of the maps (default 1+2).")] = None,
    smooth: Annotated[
        str | None,
        typer.Option(
            "--smooth",
            help="The classifiers' temporal smoothing (force and audio): none (default), forward or forward-backward "
            "(the manifest's [pipeline] smooth).",
        ),
    ] = None,
    voxel: Annotated[float | None, typer.Option(help="Voxel size (mm) where no truth grid is given (0.5).")] = None,
    force_model: Annotated[Path | None, typer.Option(help="Use this force model instead of training.")] = None,
    audio_model: Annotated[Path | None, typer.Option(help="Use this audio model instead of training.")] = None,
    removal_law: Annotated[Path | None, typer.Option(help="Use this removal law (lmaps removal fit) instead of "
                                                     "fitting one on the other recordings with a truth.")] = None,
    plan: Annotated[
        str | None,
        typer.Option(
            help="Navigation plan (a volume file, a .nrrd or box:X0,Y0,Z0,X1,Y1,Z1 mm): replay power control on "
            "each milling recording (default: the manifest's [navigation])."
        ),
    ] = None,
    jobs: Annotated[
        int, typer.Option(help="Local processes for independent tasks (1: serial, in this process).")
    ] = 1,
    scheduler: Annotated[
        str | None,
        typer.Option(help="A Dask distributed scheduler (e.g. tcp://127.0.0.1:8786) instead of local processes."),
    ] = None,
    fail_fast: Annotated[bool, typer.Option("--fail-fast", help="Stop at the first failing recording.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Re-run steps whose outputs are complete.")] = False,
    json: Annotated[bool, typer.Option("--json", help="Print summary.json.")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Ingest, calibrate, estimate compliance, train/apply/fuse classifiers, build, score, report."""
    from lmaps.errors import InputError

    if init:
        from lmaps.workflow.manifest_draft import InitOptions, init_manifest

        made = init_manifest(InitOptions(folder, manifest))
        typer.echo(f"{made.manifest}: draft manifest of {made.recordings} recordings; check every guess")
        return
    if out is None:
        raise InputError("lmaps pipeline: give the output folder with -o OUT (or --init to draft a manifest)")
    from lmaps.workflow.manifest import discover
    from lmaps.workflow.pipeline import PipelineOptions, run_pipeline

    options = PipelineOptions(
        folder=folder,
        output=out,
        manifest=manifest,
        blueprint=None if blueprint is None else parse_vector(blueprint, 3, "--blueprint"),  # type: ignore[arg-type]
        opt=opt,
        smooth=smooth,
        voxel=voxel,
        force_model=force_model,
        audio_model=audio_model,
        removal_law=removal_law,
        plan=plan,
        jobs=jobs,
        scheduler=scheduler,
        fail_fast=fail_fast,
        force=force,
    )
    found = discover(folder, manifest)
    if found.path is None and not quiet:
        roles = ", ".join(f"{r.name}: {r.role} ({r.origin})" for r in found.recordings)
        typer.echo(f"roles inferred (no manifest; lmaps pipeline --init {folder} drafts one): {roles}", err=True)
    result = run_pipeline(options, cli_reporter(quiet))
    for w in result.warnings:
        typer.echo(f"warning: {w}", err=True)
    if json:
        emit_json(result.summary())
        if result.failed:
            raise typer.Exit(SOME_FAILED)
        return
    typer.echo(str(out / "report.html"))
    for s in result.sessions:
        if s.ptm is None or s.tfm is None:
            typer.echo(f"{s.name}: map {s.map} ({s.build.voxels_known} voxels known), not scored: no ground truth")
            continue
        tip = f", tip error mean {s.tip_error.mean:.2f} mm" if s.tip_error is not None else ""
        typer.echo(
            f"{s.name}: PTM {s.ptm.correct} correct / {s.ptm.incorrect} incorrect ({100 * s.ptm.share:.1f} %), "
            f"TFM {s.tfm.correct} correct / {s.tfm.incorrect} incorrect ({100 * s.tfm.share:.1f} %){tip}"
        )
    for s in result.sessions:
        n = s.navigation
        if n is not None:
            states = ", ".join(f"{k} {v:.1f} s" for k, v in n.states_s.items())
            typer.echo(
                f"{s.name}: navigation: {states}; {n.cutoffs} cut-offs; risk entries prevented "
                f"{n.risk_entries_prevented} of {n.risk_entries} ({n.output})"
            )
    for name, error in result.failed:
        typer.echo(f"{name}: failed: {error}")
    if not quiet:
        typer.echo(f"pipeline took {result.seconds:.1f} s", err=True)
    if result.failed:
        raise typer.Exit(SOME_FAILED)
