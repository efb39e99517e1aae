"""Ground-truth label intervals: from a truth HDF5, a CSV of intervals, or a label topic.

Truth HDF5 (written by the synthetic recordings, docs/synthetic-data.md)::

    /intervals/<channel>/t_start_ns  (M,) int64     /intervals/<channel>/t_end_ns (M,) int64
    /intervals/<channel>/label       (M,) int16     attrs names: JSON list of label names

CSV: a header row, then one interval per row; columns ``t_start, t_end`` (seconds) or
``t_start_ns, t_end_ns`` (integer nanoseconds), and ``label`` (a name). The name table is
the labels in order of first appearance. Seconds are parsed as exact decimals (not through
a float, whose 53 bits hold epoch times only to about 0.2 microseconds), so
``1700000000.123456789`` is 1700000000123456789 ns; digits below the nanosecond are rounded
half to even. As for force and pose CSVs (docs/ingest.md), a UTF-8 byte-order mark, CRLF
line ends, blank lines and trailing delimiters are read transparently; a line with more or
fewer cells than the header (a decimal comma) and a file without any interval are refused.

A session's label topic (``/labels``): each event holds until the next one; the last until
the end of the recording.
"""

from __future__ import annotations

import csv
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import open_h5, read_array, read_attr
from lmaps.sensing.timeline import Intervals
from lmaps.types import LabelLog


def truth_channels(path: str | Path) -> list[str]:
    """The channels of a truth HDF5 (``/intervals/<channel>``)."""
    path = Path(path)
    with open_h5(path) as f:
        if "intervals" not in f:
            raise FormatError(f"{path}: no /intervals group; not a ground-truth file")
        return sorted(f["intervals"].keys())


def read_truth_h5(path: str | Path, channel: str | None = None) -> Intervals:
    path = Path(path)
    with open_h5(path) as f:
        if "intervals" not in f:
            raise FormatError(f"{path}: no /intervals group; not a ground-truth file")
        chans = sorted(f["intervals"].keys())
        if channel is None:
            if len(chans) != 1:
                raise InputError(f"{path}: choose a label channel with --channel, one of {chans}")
            channel = chans[0]
        if channel not in chans:
            raise InputError(f"{path}: no label channel {channel!r}; channels: {chans}")
        g = f["intervals"][channel]
        return _channel(g, path, channel)


def _channel(g: Any, path: Path, channel: str) -> Intervals:
    """One /intervals/<channel> group, checked: int64 starts and ends and int16 codes of one
    length, a JSON list of names that every code indexes."""
    what = f"ground truth /intervals/{channel}"
    names = read_attr(g, "names", path, what, "json")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise FormatError(f"{path}: /intervals/{channel} attribute 'names' is not a JSON list of label names")
    start = read_array(g, "t_start_ns", path, what, "int", (None,), np.int64)
    n = (start.size,)
    try:
        return Intervals(start, read_array(g, "t_end_ns", path, what, "int", n, np.int64),
                         read_array(g, "label", path, what, "int", n, np.int16), tuple(names))
    except InputError as err:
        raise FormatError(f"{path}: /intervals/{channel}: {err}") from err


def seconds_to_ns(text: str) -> int:
    """Decimal seconds (``"1700000000.123456789"``, ``"-0.5"``, ``"1e-3"``) -> integer ns,
    exactly; below a nanosecond rounded half to even. ValueError for anything else."""
    try:
        value = Decimal(text.strip())
    except InvalidOperation:
        raise ValueError(f"not a number of seconds: {text!r}") from None
    if not value.is_finite():
        raise ValueError(f"not a finite number of seconds: {text!r}")
    return int((value.scaleb(9)).to_integral_value(rounding=ROUND_HALF_EVEN))


def read_intervals_csv(path: str | Path) -> Intervals:
    path = Path(path)
    try:
        # utf-8-sig: the byte-order mark spreadsheets write is not part of the first name
        with path.open(newline="", encoding="utf-8-sig") as fh:
            lines = [(i, row) for i, row in enumerate(fh, start=1) if row.strip() and not row.startswith("#")]
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"{path}: cannot read the CSV of intervals ({err})") from err
    if not lines:
        raise FormatError(f"{path}: empty CSV; expected a header t_start,t_end,label")
    rows = [next(csv.reader([row])) for _, row in lines]  # one row per line: line numbers stay exact
    while rows[0] and not rows[0][-1].strip():  # a trailing delimiter names no column
        rows[0].pop()
    head = [h.strip().lower() for h in rows[0]]
    if {"t_start_ns", "t_end_ns"} <= set(head):
        a, b, seconds = head.index("t_start_ns"), head.index("t_end_ns"), False
    elif {"t_start", "t_end"} <= set(head):
        a, b, seconds = head.index("t_start"), head.index("t_end"), True
    else:
        raise FormatError(f"{path}: header {head} lacks t_start,t_end (s) or t_start_ns,t_end_ns")
    if "label" not in head:
        raise FormatError(f"{path}: header {head} lacks a 'label' column")
    c = head.index("label")
    names: list[str] = []
    starts, ends, codes = [], [], []
    if len(rows) < 2:
        raise FormatError(f"{path}: no interval below the header {rows[0]}")
    for (i, _), row in zip(lines[1:], rows[1:], strict=True):
        while len(row) > len(head) and not row[-1].strip():  # trailing delimiters
            row.pop()
        if len(row) != len(head):
            hint = " (a decimal comma? write 1.5, not 1,5)" if len(row) > len(head) else ""
            raise FormatError(f"{path}: line {i} has {len(row)} cells, the header {len(head)}{hint}")
        try:
            s, e = row[a].strip(), row[b].strip()
            starts.append(seconds_to_ns(s) if seconds else int(s))
            ends.append(seconds_to_ns(e) if seconds else int(e))
            name = row[c].strip()
        except (IndexError, ValueError):
            raise FormatError(f"{path}: line {i}: cannot read an interval from {row}") from None
        if name not in names:
            names.append(name)
        codes.append(names.index(name))
    try:
        return Intervals(
            np.asarray(starts, np.int64), np.asarray(ends, np.int64), np.asarray(codes, np.int16), tuple(names)
        )
    except InputError as err:
        raise FormatError(f"{path}: {err}") from err


def read_intervals(path: str | Path, channel: str | None = None) -> Intervals:
    """Intervals from a truth HDF5 (a channel of it) or a CSV, chosen by content."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file")
    with path.open("rb") as fh:
        magic = fh.read(8)
    if magic == b"\x89HDF\r\n\x1a\n":
        return read_truth_h5(path, channel)
    return read_intervals_csv(path)


def intervals_from_labels(labels: LabelLog, end_ns: int) -> Intervals:
    """A label topic as intervals: each event holds until the next, the last until end_ns."""
    return Intervals.from_events(labels.t_ns, labels.codes, labels.names, end_ns)


def write_intervals_csv(path: str | Path, iv: Intervals) -> None:
    """Write intervals as CSV (t_start_ns, t_end_ns, label), atomically."""
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_start_ns", "t_end_ns", "label"])
        for s, e, c in zip(iv.t_start_ns.tolist(), iv.t_end_ns.tolist(), iv.codes.tolist(), strict=True):
            w.writerow([s, e, iv.names[c]])
