"""``lmaps synth milling|pivot|compliance``: synthetic recordings with known truth."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from lmaps.cli._common import emit_json, sub_app

if TYPE_CHECKING:
    from lmaps.workflow.synth import SynthOptions

app = sub_app("Synthetic recordings (MCAP + audio + truth.h5) from the simulation.")

Out = Annotated[Path, typer.Option("-o", "--output", help="Output folder (created).")]
Seed = Annotated[int, typer.Option("--seed", min=0, help="Random seed; same seed, same files.")]
Config = Annotated[Path | None, typer.Option("--config", exists=True, dir_okay=False,
                                             help="TOML file of parameters (sections as in "
                                                  "docs/synthetic-data.md).")]
Set = Annotated[list[str] | None, typer.Option("--set", help="Override one parameter: "
                                               "SECTION.KEY=VALUE (TOML value), repeatable.")]
Json = Annotated[bool, typer.Option("--json", help="Print the files written as JSON.")]
Tracker = Annotated[str | None, typer.Option("--tracker", help="Also write a tracker file of the tool and a "
                                             "reference on the moving patient: ndi (tracker.csv) or plus "
                                             "(tracker.igs.mha); see docs/tracking.md.")]


def _run(options: SynthOptions, as_json: bool) -> None:
    from lmaps.workflow.synth import synth

    r = synth(options)
    if as_json:
        emit_json(r.to_json())
    else:
        for f in r.files:
            typer.echo(str(f))


@app.command("milling")
def milling_cmd(
    output: Out,
    path: Annotated[str | None, typer.Option("--path", help="raster or brownian "
                                             "(default: the config's, raster).")] = None,
    seed: Seed = 0,
    config: Config = None,
    sets: Set = None,
    tracker: Tracker = None,
    as_json: Json = False,
) -> None:
    """A milling session: flange poses, F/T, audio, contact-state labels, truth.h5."""
    from lmaps.workflow.synth import MILLING_PATHS, SynthMillingOptions

    if path is not None and path not in MILLING_PATHS:
        raise typer.BadParameter(f"expected raster or brownian, got {path!r}", param_hint="--path")
    _run(SynthMillingOptions(output=output, seed=seed, config=config, sets=tuple(sets or ()), path=path,
                             tracker=tracker), as_json)


@app.command("pivot")
def pivot_cmd(output: Out, seed: Seed = 0, config: Config = None, sets: Set = None, tracker: Tracker = None,
              as_json: Json = False) -> None:
    """A pivot-calibration session: the tip in a divot, the tool tilted through a cone."""
    from lmaps.workflow.synth import SynthPivotOptions

    _run(SynthPivotOptions(output=output, seed=seed, config=config, sets=tuple(sets or ()), tracker=tracker),
         as_json)


@app.command("compliance")
def compliance_cmd(output: Out, seed: Seed = 0, config: Config = None, sets: Set = None,
                   as_json: Json = False) -> None:
    """A compliance session: approaches to a rigid obstacle until |F| exceeds 30 N."""
    from lmaps.workflow.synth import SynthComplianceOptions

    _run(SynthComplianceOptions(output=output, seed=seed, config=config, sets=tuple(sets or ())), as_json)
