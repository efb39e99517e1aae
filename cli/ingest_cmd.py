"""`lmaps inspect FILE` and `lmaps ingest INPUT... -o session.h5`.

Thin layer: parse options, call lmaps.workflow.ingest (ingest, inspect), print. Warnings and the
progress bar go to stderr; stdout carries only the result (a table or ``--json``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lmaps.cli._common import emit_json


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


_CSV_HELP = "CSV column mapping NAME=COLUMN,... (COLUMN: header name or #INDEX, 0-based)."
_Columns = Annotated[str | None, typer.Option(help=_CSV_HELP)]
_TimeUnit = Annotated[str | None, typer.Option(help="CSV time column unit: s, ms, us or ns "
                                                    "(default s; t_ns is ns).")]
_Rate = Annotated[float | None, typer.Option(help="CSV without a time column: sample rate (Hz), "
                                                  "t = i / rate from 0 or --start.")]
_AngleUnit = Annotated[str | None, typer.Option(help="CSV angles: deg or rad (default: deg for "
                                                     "KUKA A, B, C; rad for rx, ry, rz).")]
_Orientation = Annotated[str, typer.Option(help="CSV orientation: auto, quat, euler (KUKA A, B, "
                                                "C), rotvec, matrix or none (identity).")]
_QuatOrder = Annotated[str, typer.Option(help="Order of a CSV quaternion block q=FIRST: xyzw or "
                                              "wxyz.")]
_MatrixOrder = Annotated[str, typer.Option(help="Order of the 16 CSV matrix values: row or column "
                                                "(Franka O_T_EE).")]


def _pairs(columns: str | None) -> tuple[tuple[str, str], ...]:
    from lmaps.formats.csv_conventions import parse_columns

    return tuple(parse_columns(columns).items())


def inspect(
    file: Annotated[Path, typer.Argument(help="MCAP file, rosbag2 folder, ROS 1 bag, CSV, WAV "
                                              "or FLAC.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON object.")] = False,
    columns: _Columns = None,
    time_unit: _TimeUnit = None,
    rate: _Rate = None,
    length_unit: Annotated[str, typer.Option(help="CSV position unit: mm or m.")] = "mm",
    angle_unit: _AngleUnit = None,
    orientation: _Orientation = "auto",
    quat_order: _QuatOrder = "xyzw",
    matrix_order: _MatrixOrder = "row",
    start: Annotated[str | None, typer.Option(help="First time of a --rate CSV: ns, seconds "
                                                   "(1.5s) or ISO 8601.")] = None,
) -> None:
    """Summarise a recording: topics, types, counts, rates, duration, gaps, frame ids.

    Rates (min/median/max, Hz) and gaps (intervals over 5x the median) use log times.
    """
    from lmaps.workflow.ingest import InspectOptions
    from lmaps.workflow.ingest import inspect as run_inspect

    summary = run_inspect(InspectOptions(
        file=file, columns=_pairs(columns), time_unit=time_unit, rate=rate,
        length_unit=length_unit, angle_unit=angle_unit, orientation=orientation,
        quat_order=quat_order, matrix_order=matrix_order, start_ns=parse_start(start)))
    _warn(list(summary.warnings))
    if json_out:
        emit_json(summary.to_json())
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
    inputs: Annotated[list[Path], typer.Argument(help="Recordings: MCAP, rosbag2 folder, .bag, tracker files, "
                                                     "CSV, WAV/FLAC.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Session file to write (HDF5).")],
    force_topic: Annotated[str | None, typer.Option(help="Force/torque topic or CSV file.")] = None,
    pose_topic: Annotated[str | None, typer.Option(help="Pose topic or CSV file.")] = None,
    tf: Annotated[str | None, typer.Option(help="Pose from tf: PARENT:CHILD frames; of a tracker file: "
                                                "REFERENCE:TOOL, the tool in the reference's frame.")] = None,
    tool: Annotated[str | None, typer.Option(help="A tracker file's tool as the pose (name, port or ROM), in the "
                                                  "tracker's frame.")] = None,
    audio: Annotated[str | None, typer.Option(help="Audio topic or WAV/FLAC file.")] = None,
    labels: Annotated[str | None, typer.Option(help="Label topic (std_msgs/String).")] = None,
    skip: Annotated[list[str] | None, typer.Option(help="Leave out a stream kind "
                                                        "(force, pose, audio, labels).")] = None,
    time: Annotated[str, typer.Option(help="Time stamps: 'header' stamps or 'log' times.")] = (
        "header"),
    length_unit: Annotated[str, typer.Option(help="CSV position unit: mm or m.")] = "mm",
    ros_length_unit: Annotated[str, typer.Option(help="ROS position unit (ROS uses m).")] = "m",
    columns: _Columns = None,
    time_unit: _TimeUnit = None,
    rate: _Rate = None,
    angle_unit: _AngleUnit = None,
    orientation: _Orientation = "auto",
    quat_order: _QuatOrder = "xyzw",
    matrix_order: _MatrixOrder = "row",
    csv_file: Annotated[list[str] | None, typer.Option(
        help="CSV options of one input: 'PATH;KEY=VALUE;...' with KEY columns, time-unit, rate, "
             "length-unit, angle-unit, orientation, quat-order, matrix-order.")] = None,
    start: Annotated[str | None, typer.Option(help="Audio file start (and first time of a "
                                                   "--rate CSV): ns, seconds (1.5s) or "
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
    from lmaps.cli._common import cli_reporter
    from lmaps.formats.csv_conventions import CsvFile
    from lmaps.workflow.ingest import IngestOptions
    from lmaps.workflow.ingest import ingest as run_ingest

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
    options = IngestOptions(
        inputs=tuple(inputs), output=output, force_topic=force_topic, pose_topic=pose_topic,
        tf=pair, audio=audio, labels=labels, skip=tuple(skip or ()), time=time,
        length_unit=length_unit, ros_length_unit=ros_length_unit, columns=_pairs(columns),
        time_unit=time_unit, rate=rate, angle_unit=angle_unit, orientation=orientation,
        quat_order=quat_order, matrix_order=matrix_order,
        csv_files=tuple(CsvFile.parse(c) for c in csv_file or ()),
        start_ns=parse_start(start), audio_channel=audio_channel, allow_partial=allow_partial,
        drop_nonfinite=drop_nonfinite, sort_time=sort_time, tool=tool)
    result = run_ingest(options, cli_reporter(quiet))
    _warn(list(result.warnings))
    if json_out:
        emit_json(result.to_json())
        return
    typer.echo(f"wrote {result.output}")
    for k, st in result.streams.items():
        typer.echo(f"  {k:<7} {st.count:>10}  {st.source}")


def register(app: typer.Typer) -> None:
    app.command("inspect")(inspect)
    app.command("ingest")(ingest)
