"""`lmaps classify fuse` and `lmaps classify score`, and the evaluation report they share
with ``lmaps classify force|audio eval``.

``lmaps classify fuse FORCE.h5 AUDIO.h5 -o FUSED.h5``,
``lmaps classify score TIMELINE.h5 --labels truth.h5 --channel contact``.
Registered on the ``classify`` sub-app by :mod:`lmaps.cli.classify_cmd` (:func:`register`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from lmaps.cli._common import cli_reporter, emit_json

ChannelOpt = Annotated[
    str | None, typer.Option("--channel", help="Channel of a truth HDF5; default force_state "
                             "(force) or audio_state (audio) when present.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON.")]
SaveOpt = Annotated[Path | None, typer.Option("--save", dir_okay=False, help="Save the report (JSON).")]


def register(app: typer.Typer) -> None:
    """Add ``fuse`` and ``score`` to the ``classify`` sub-app."""
    app.command("fuse")(fuse_cmd)
    app.command("score")(score_cmd)


# ---------------------------------------------------------------------------------- reports


def print_eval(doc: dict[str, Any]) -> None:
    """Accuracy, the confusion matrix (rows truth) with rejections, and per-class scores as
    aligned tables."""
    from lmaps.cli._common import table

    names = doc["labels"]
    typer.echo(f"accuracy {doc['accuracy']:.4f} over {doc['samples']} labelled results")
    rows = [[n, *(str(v) for v in row), str(rej)]
            for n, row, rej in zip(names, doc["confusion"], doc["rejected"], strict=True)]
    for line in table(["truth \\ predicted", *names, "rejected"], rows):
        typer.echo(line)
    per = [[n, *("-" if pc[k] is None else f"{pc[k]:.4f}" for k in ("precision", "recall", "f1")),
            str(pc["support"])] for n, pc in doc["per_class"].items()]
    for line in table(["class", "precision", "recall", "f1", "support"], per):
        typer.echo(line)
    if "cross_validation" in doc:
        c = doc["cross_validation"]
        folds = ", ".join(f"{f['accuracy']:.3f}" for f in c["folds"])
        typer.echo(f"leave-one-recording-out accuracy {c['accuracy']:.4f} (folds: {folds})")


# ---------------------------------------------------------------------------------- fusion


def _parse_maps(items: list[str] | None) -> tuple[Any, ...]:
    from lmaps.errors import InputError
    from lmaps.workflow.classify import MapRule

    out = []
    for item in items or []:
        try:
            out.append(MapRule.parse(item))
        except InputError as err:
            raise typer.BadParameter(str(err), param_hint="--map") from None
    return tuple(out)


def fuse_cmd(
    force: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Force timeline.")],
    audio: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Audio timeline.")],
    output: Annotated[Path, typer.Option("-o", "--output", dir_okay=False, help="Fused timeline.")],
    smooth: Annotated[int, typer.Option(min=1, help="Median smoothing over this many results "
                                        "(odd; 1: none).")] = 1,
    hold: Annotated[float, typer.Option(min=0.0, help="Seconds a result holds without a newer "
                                        "one.")] = 0.2,
    audio_offset: Annotated[float, typer.Option(help="Seconds added to audio time stamps "
                                                "(latency correction).")] = 0.0,
    force_offset: Annotated[float, typer.Option(help="Seconds added to force time stamps (a force result "
                                                "is stamped at its window's end; -0.05 puts a 0.1 s "
                                                "window's label at its centre).")] = 0.0,
    maps: Annotated[list[str] | None, typer.Option("--map", help="Override a label mapping, e.g. "
                                                   "audio:motion=empty (repeatable).")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Fuse force and audio timelines into one contact-state timeline on the map's labels."""
    from lmaps.workflow.classify import FuseOptions, fuse_timelines

    if smooth % 2 == 0:
        raise typer.BadParameter(f"needs an odd number, got {smooth}", param_hint="--smooth")
    options = FuseOptions(force, audio, output, smooth, hold, audio_offset, _parse_maps(maps), force_offset)
    r = fuse_timelines(options, cli_reporter(quiet=True))
    for w in r.warnings:
        typer.echo(f"warning: {w}", err=True)
    if json_out:
        emit_json(r.to_json())
        return
    typer.echo(f"{r.results} fused results -> {r.timeline}: "
               + ", ".join(f"{k} {v}" for k, v in r.counts.items()))


def score_cmd(
    timeline: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Timeline file.")],
    labels: Annotated[Path, typer.Option("--labels", exists=True, dir_okay=False,
                                         help="Truth HDF5 or CSV of intervals.")],
    channel: Annotated[str | None, typer.Option(
        "--channel", help="Channel of a truth HDF5; default force_state (force timeline), "
        "audio_state (audio) or contact (fused) when present.")] = None,
    maps: Annotated[list[str] | None, typer.Option("--map", help="Truth NAME=LABEL renaming "
                                                   "(default for fused timelines: air=empty).")] = None,
    save: SaveOpt = None, json_out: JsonOpt = False,
) -> None:
    """Score any timeline (force, audio, fused) against ground-truth intervals at its times."""
    from lmaps.workflow.classify import Rename, ScoreTimelineOptions, score_timeline

    renames = tuple(Rename.parse(m, "--map", "TRUTH_NAME=LABEL") for m in maps or [])
    r = score_timeline(ScoreTimelineOptions(timeline, labels, channel, renames, save), cli_reporter(quiet=True))
    doc = r.to_json()
    if json_out:
        emit_json(doc)
        return
    print_eval(doc)
