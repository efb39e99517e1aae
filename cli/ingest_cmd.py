"""`lmaps inspect FILE` and `lmaps ingest INPUT... -o session.h5`.

Thin layer: parse options, call lmaps.formats.ingest / recording, print. Warnings and the
progress bar go to stderr; stdout carries only the result (a table or ``--json``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from lmaps.cli._common import emit_json, progress


def _warn(lines: list[str]) -> None:
    for w in lines:
        typer.echo(f"warning: {w}", err=True)


def parse_start(text: str | None) -> int | None:
    """``--start``: integer ns, seconds with a decimal point or ``s`` suffix, or ISO 8601."""
    if text is None:
        return None
    t = text.strip()
    if t.lstrip("-").isdigit():
        return int(t)
    import numpy as np

    from lmaps.formats.csv_log import seconds_to_ns

    num = t[:-1] if t.endswith("s") else t
    try:
        float(num)
        return int(seconds_to_ns(np.array([num]))[0])
    except ValueError:
        pass
    from datetime import datetime, timedelta, timezone

    try:
        d = datetime.fromisoformat(t.replace("Z", "+00:00"))
    except ValueError:
        raise typer.BadParameter(f"expected ns, seconds or an ISO 8601 time, got {text!r}",
                                 param_hint="--start") from None
    if d.tzinfo is None:
        raise typer.BadParameter("an ISO 8601 start time needs a zone, e.g. +00:00 or Z",
                                 param_hint="--start")
    epoch = datetime(1970, 1, 1, tzinfo=timezone.utc)
    return ((d - epoch) // timedelta(microseconds=1)) * 1000


def _fmt_rate(r: tuple[float, float, float] | None) -> str:
    return "-" if r is None else "/".join(f"{x:.4g}" for x in r)


def inspect(
    file: Annotated[Path, typer.Argument(help="MCAP file, rosbag2 folder, ROS 1 bag, CSV, WAV "
                                              "or FLAC.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON object.")] = False,
    columns: Annotated[str | None, typer.Option(help="CSV column mapping NAME=COLUMN,...")] = None,
) -> None:
    """Summarise a recording: topics, types, counts, rates, duration, gaps, frame ids.

    Rates (min/median/max, Hz) and gaps (intervals over 5x the median) use log times.
    """
    from lmaps.formats.csv_log import parse_columns
    from lmaps.formats.recording import open_recording

    with open_recording(file, columns=parse_columns(columns)) as rec:
        summary = rec.summary()
    _warn(rec.warnings)
    if json_out:
        emit_json(summary.to_dict())
        return
    typer.echo(f"{summary.path}: {summary.format}, {len(summary.topics)} topics, "
               f"duration {summary.duration_s:.3f} s")
    rows = [("topic", "type", "enc", "kind", "count", "rate Hz min/med/max", "gaps", "max gap s",
             "frames")]
    for t in summary.topics:
        frames = ", ".join(t.frame_ids[:4]) + (" ..." if len(t.frame_ids) > 4 else "")
        rows.append((t.topic, t.msgtype, t.encoding, t.kind or "-", str(t.count),
                     _fmt_rate(t.rate_hz), str(t.gaps), f"{t.max_gap_s:.3g}", frames))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        typer.echo("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    for t in summary.topics:
        if t.note and t.encoding != "pcm" and t.encoding != "csv":
            typer.echo(f"note: {t.topic}: {t.note}")
        elif t.note:
            typer.echo(f"note: {t.note}")
    for p in summary.problems:
        typer.echo(f"problem: {p}")


def ingest(
    inputs: Annotated[list[Path], typer.Argument(help="Recordings: MCAP, rosbag2 folder, .bag, "
                                                     "CSV, WAV/FLAC.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Session file to write (HDF5).")],
    force_topic: Annotated[str | None, typer.Option(help="Force/torque topic or CSV file.")] = None,
    pose_topic: Annotated[str | None, typer.Option(help="Pose topic or CSV file.")] = None,
    tf: Annotated[str | None, typer.Option(help="Pose from tf: PARENT:CHILD frames.")] = None,
    audio: Annotated[str | None, typer.Option(help="Audio topic or WAV/FLAC file.")] = None,
    labels: Annotated[str | None, typer.Option(help="Label topic (std_msgs/String).")] = None,
    skip: Annotated[list[str] | None, typer.Option(help="Leave out a stream kind "
                                                        "(force, pose, audio, labels).")] = None,
    time: Annotated[str, typer.Option(help="Time stamps: 'header' stamps or 'log' times.")] = (
        "header"),
    length_unit: Annotated[str, typer.Option(help="CSV position unit: mm or m.")] = "mm",
    ros_length_unit: Annotated[str, typer.Option(help="ROS position unit (ROS uses m).")] = "m",
    columns: Annotated[str | None, typer.Option(help="CSV column mapping NAME=COLUMN,...")] = None,
    start: Annotated[str | None, typer.Option(help="Audio file start: ns, seconds (1.5s) or "
                                                   "ISO 8601.")] = None,
    audio_channel: Annotated[int | None, typer.Option(help="Channel of multi-channel audio.")] = (
        None),
    allow_partial: Annotated[bool, typer.Option(help="Keep what a damaged file holds.")] = False,
    drop_nonfinite: Annotated[bool, typer.Option(help="Drop NaN/inf samples, else refuse.")] = (
        False),
    sort_time: Annotated[bool, typer.Option(help="Sort time stamps that go backwards (with a "
                                                 "warning) instead of refusing them.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Read recordings into one time-aligned HDF5 session (written atomically)."""
    from contextlib import ExitStack

    from lmaps.errors import InputError
    from lmaps.formats.csv_log import parse_columns
    from lmaps.formats.ingest import IngestOptions
    from lmaps.formats.ingest import ingest as run_ingest
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import write_session

    for name, value, allowed in (("--time", time, ("header", "log")),
                                 ("--length-unit", length_unit, ("mm", "m")),
                                 ("--ros-length-unit", ros_length_unit, ("mm", "m"))):
        if value not in allowed:
            raise typer.BadParameter(f"expected one of {', '.join(allowed)}, got {value!r}",
                                     param_hint=name)
    for s in skip or []:
        if s not in ("force", "pose", "audio", "labels"):
            raise typer.BadParameter(f"unknown stream {s!r}", param_hint="--skip")
    pair = None
    if tf is not None:
        parent, sep, child = tf.partition(":")
        if not sep or not parent or not child:
            raise typer.BadParameter(f"expected PARENT:CHILD, got {tf!r}", param_hint="--tf")
        pair = (parent, child)
    out = output.resolve()
    if any(out == p.resolve() or out.is_relative_to(p.resolve()) for p in inputs):
        raise InputError(f"{output}: the output would overwrite an input; choose another path")
    opts = IngestOptions(
        force_topic=force_topic, pose_topic=pose_topic, tf=pair, audio=audio, labels=labels,
        skip=tuple(skip or ()), time=time, length_unit=length_unit,
        ros_length_unit=ros_length_unit, columns=parse_columns(columns),
        start_ns=parse_start(start), audio_channel=audio_channel, allow_partial=allow_partial,
        drop_nonfinite=drop_nonfinite, strict_time=not sort_time)

    stack = ExitStack()
    bar: list[Any] = [lambda n=1: None]

    def on_total(n: int) -> None:
        bar[0] = stack.enter_context(progress("reading messages", n, enabled=not quiet))

    with stack:
        result = run_ingest(list(inputs), opts, advance=lambda n: bar[0](n), on_total=on_total)
    _warn(result.warnings)
    params = {k: v for k, v in vars(opts).items() if v not in (None, (), {}, False)}
    prov = Provenance.capture(parameters={**params, "streams": result.chosen},
                              inputs=[str(p) for p in inputs])
    write_session(output, result.session, prov)
    counts = result.counts()
    sources = dict(result.session.sources)
    if json_out:
        emit_json({"output": str(output),
                   "streams": {k: {"count": n, "source": sources.get(k, "")}
                               for k, n in counts.items()},
                   "warnings": result.warnings})
        return
    typer.echo(f"wrote {output}")
    for k, n in counts.items():
        typer.echo(f"  {k:<7} {n:>10}  {sources.get(k, '')}")


def register(app: typer.Typer) -> None:
    app.command("inspect")(inspect)
    app.command("ingest")(ingest)
