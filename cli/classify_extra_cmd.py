"""`lmaps classify fuse` and `lmaps classify score`, and the evaluation report they share
with ``lmaps classify force|audio eval``.

``lmaps classify fuse FORCE.h5 AUDIO.h5 -o FUSED.h5``,
``lmaps classify score TIMELINE.h5 --labels truth.h5 --channel contact``.
Registered on the ``classify`` sub-app by :mod:`lmaps.cli.classify_cmd` (:func:`register`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from lmaps.cli._common import emit_json

ChannelOpt = Annotated[
    str | None, typer.Option("--channel", help="Channel of a truth HDF5; default force_state "
                             "(force) or audio_state (audio) when present.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON.")]
#: score's default truth channel per timeline sensor
SCORE_CHANNEL = {"force": "force_state", "audio": "audio_state", "fused": "contact"}
SaveOpt = Annotated[Path | None, typer.Option("--save", dir_okay=False, help="Save the report (JSON).")]


def register(app: typer.Typer) -> None:
    """Add ``fuse`` and ``score`` to the ``classify`` sub-app."""
    app.command("fuse")(fuse_cmd)
    app.command("score")(score_cmd)


# ---------------------------------------------------------------------------------- reports


def save_report(path: Path, doc: dict[str, Any]) -> None:
    """Write a JSON report atomically (a reader never sees half of it)."""
    from lmaps.formats._atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n")


def print_eval(doc: dict[str, Any]) -> None:
    names = doc["labels"]
    typer.echo(f"accuracy {doc['accuracy']:.4f} over {doc['samples']} labelled results")
    w = max(8, *(len(n) for n in names))
    typer.echo("truth \\ predicted".ljust(w + 2) + "".join(n.rjust(w + 1) for n in names) + "  rejected")
    for n, row, rej in zip(names, doc["confusion"], doc["rejected"], strict=True):
        typer.echo(n.ljust(w + 2) + "".join(str(v).rjust(w + 1) for v in row) + str(rej).rjust(10))
    typer.echo("class".ljust(w + 2) + "precision    recall        f1   support")
    for n, pc in doc["per_class"].items():
        vals = ["     -" if pc[k] is None else f"{pc[k]:9.4f}" for k in ("precision", "recall", "f1")]
        typer.echo(n.ljust(w + 2) + " ".join(vals) + f"{pc['support']:10d}")
    if "cross_validation" in doc:
        c = doc["cross_validation"]
        folds = ", ".join(f"{f['accuracy']:.3f}" for f in c["folds"])
        typer.echo(f"leave-one-recording-out accuracy {c['accuracy']:.4f} (folds: {folds})")


# ---------------------------------------------------------------------------------- fusion


def _parse_maps(items: list[str] | None) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {"force": {}, "audio": {}}
    for item in items or []:
        src, _, rule = item.partition(":")
        name, _, target = rule.partition("=")
        if src not in out or not name or not target:
            raise typer.BadParameter(f"expected force:NAME=LABEL or audio:NAME=LABEL, got {item!r}",
                                     param_hint="--map")
        out[src][name] = target
    return out


def _timeline_of(tf: Any, path: Path, sensor: str, position: str) -> Any:
    """The timeline of ``tf`` if it comes from ``sensor``, else a FormatError naming both."""
    from lmaps.errors import FormatError

    def a(word: str) -> str:
        return ("an " if word[:1] in "aeiou" else "a ") + word

    if tf.sensor != sensor:
        kind = a(tf.sensor) if tf.sensor else "an unlabelled (no sensor attribute)"
        raise FormatError(f"{path} is {kind} timeline; expected {a(sensor)} timeline as the "
                          f"{position} argument (lmaps classify fuse FORCE.h5 AUDIO.h5)")
    return tf.timeline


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
    maps: Annotated[list[str] | None, typer.Option("--map", help="Override a label mapping, e.g. "
                                                   "audio:motion=empty (repeatable).")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Fuse force and audio timelines into one contact-state timeline on the map's labels."""
    import math

    import numpy as np

    from lmaps.errors import InputError
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.timeline_file import read_timeline, write_timeline
    from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, fuse

    if not math.isfinite(audio_offset):
        raise InputError(f"--audio-offset must be a finite number of seconds, got {audio_offset}")
    if not math.isfinite(hold):
        raise InputError(f"--hold must be a finite number of seconds, got {hold}")
    if smooth % 2 == 0:
        raise typer.BadParameter(f"needs an odd number, got {smooth}", param_hint="--smooth")
    over = _parse_maps(maps)
    fm, am = {**FORCE_TO_MAP, **over["force"]}, {**AUDIO_TO_MAP, **over["audio"]}
    ft = _timeline_of(read_timeline(force), force, "force", "first")
    at = _timeline_of(read_timeline(audio), audio, "audio", "second")
    tl = fuse([ft, at], [fm, am], hold_s=hold, offsets_s=[0.0, audio_offset], smooth=smooth)
    params = {"smooth": smooth, "hold_s": hold, "audio_offset_s": audio_offset,
              "force_map": fm, "audio_map": am}
    write_timeline(output, tl, "fused", Provenance.capture(params, [force, audio]))
    counts = np.bincount(tl.codes, minlength=len(tl.names))
    doc = {"timeline": str(output), "results": len(tl), "labels": list(tl.names),
           "counts": dict(zip(tl.names, counts.tolist(), strict=True)), **params}
    if json_out:
        emit_json(doc)
        return
    typer.echo(f"{len(tl)} fused results -> {output}: "
               + ", ".join(f"{k} {v}" for k, v in doc["counts"].items()))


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
    import numpy as np

    from lmaps.errors import InputError
    from lmaps.formats.labels_file import read_intervals
    from lmaps.formats.timeline_file import read_timeline
    from lmaps.sensing.fusion import TRUTH_TO_MAP
    from lmaps.sensing.metrics import Evaluation

    tf = read_timeline(timeline)
    tl = tf.timeline
    if channel is None and labels.suffix.lower() in (".h5", ".hdf5"):
        from lmaps.formats.labels_file import truth_channels

        default = SCORE_CHANNEL.get(tf.sensor)
        if default is not None and default in truth_channels(labels):
            channel = default
    truth = read_intervals(labels, channel)
    rename = dict(TRUTH_TO_MAP) if tf.sensor == "fused" else {}
    for m in maps or []:
        a, sep, b = (x.strip() for x in m.partition("="))
        if not sep or not a or not b:
            raise InputError(f"--map {m!r}: expected TRUTH_NAME=LABEL, e.g. air=empty")
        if a not in truth.names:
            raise InputError(f"--map {m!r}: {a!r} is not a label of {labels}"
                             f"{f' (channel {channel})' if channel else ''}; its labels: "
                             f"{', '.join(truth.names)}")
        rename[a] = b
    classes = tuple(n for n in tl.names[1:])
    raw = truth.codes_at(tl.t_ns)
    lut = np.asarray([classes.index(rename.get(n, n)) if rename.get(n, n) in classes else -1
                      for n in truth.names] + [-1], dtype=np.int64)
    y = lut[raw]
    ok = y >= 0
    pred = tl.codes.astype(np.int64) - 1
    if not ok.any():
        from lmaps.errors import ClassifierError

        raise ClassifierError(f"no result of {timeline} falls in a labelled interval of {labels}"
                              f"{f' (channel {channel})' if channel else ''} with a label of the "
                              f"timeline ({', '.join(classes)}); nothing to score")
    ev = Evaluation.from_predictions(y[ok], pred[ok], classes)
    doc = ev.report()
    doc.update(timeline=str(timeline), sensor=tf.sensor, truth=str(labels), channel=channel,
               unlabelled=int((raw < 0).sum()), unmatched=int(((raw >= 0) & ~ok).sum()))
    if save is not None:
        save_report(save, doc)
    if json_out:
        emit_json(doc)
        return
    print_eval(doc)
