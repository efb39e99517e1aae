"""The data lines of a CSV file in blocks: bounded memory for a log of any length.

A block is the lines of about ``block_bytes`` of the file (whole lines, at least one), blank
lines left out, each with its 1-based file line (the header is line 1), checked for the
header's number of cells. Lines end at ``\\n`` (a ``\\r`` before it is dropped), as a
spreadsheet's export or a robot's logger writes them.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError

__all__ = ["BLOCK_BYTES", "Rows", "row_blocks"]

#: bytes of text per block: about 60,000 lines of a force log, ~40 MB while parsed
BLOCK_BYTES = 1 << 22


@dataclass(frozen=True)
class Rows:
    """Data lines of a CSV file (blank lines left out) and their 1-based file lines."""

    lines: list[str]
    line_no: NDArray[np.int64]


def row_blocks(path: Path, n_cells: int, delimiter: str, block_bytes: int | None = None
               ) -> Iterator[Rows]:
    """The data lines below the header, a block (of ``block_bytes``, default
    :data:`BLOCK_BYTES`) at a time, refusing a line with more (or
    fewer) cells than the header's ``n_cells``: a decimal comma in a comma-separated file
    would otherwise shift every later column. Empty cells at the end of a line (a trailing
    delimiter) are not counted."""
    size = block_bytes or BLOCK_BYTES
    with path.open("rb") as fh:
        offset = len(fh.readline())  # the header (read_header has checked it)
        line = 2
        while True:
            chunk = fh.readlines(size)
            if not chunk:
                return
            raw = b"".join(chunk)
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as err:
                raise FormatError(f"{path}: not UTF-8 text (byte {offset + err.start}); save the "
                                  "CSV as UTF-8") from None
            offset += len(raw)
            got = _rows(path, text.split("\n")[:len(chunk)], line, n_cells, delimiter)
            line += len(chunk)
            if got.lines:
                yield got


def _rows(path: Path, raw: list[str], first_line: int, n: int, delimiter: str) -> Rows:
    arr = np.char.rstrip(np.asarray(raw, dtype=str), "\r")
    keep = np.flatnonzero(np.char.str_len(np.char.strip(arr)) > 0)
    arr = arr[keep]
    line_no = (keep + first_line).astype(np.int64)
    if not arr.size:
        return Rows([], line_no)
    if '"' in "".join(arr[:1000].tolist()):  # quoted cells may hold the delimiter
        counts = np.asarray([len(r) for r in csv.reader(arr.tolist(), delimiter=delimiter)])
        trimmed = counts
    else:
        counts = np.char.count(arr, delimiter) + 1
        stripped = np.char.rstrip(arr, delimiter + " \t")
        trimmed = np.char.count(stripped, delimiter) + 1
    bad = np.flatnonzero((trimmed > n) | (counts < n))
    if bad.size:
        i = int(bad[0])
        got = int(counts[i])
        hint = " (a decimal comma? write 1.5, not 1,5)" if got > n and delimiter == "," else ""
        raise FormatError(f"{path}: line {int(line_no[i])} has {got} cells, the header {n}{hint}")
    return Rows(arr.tolist(), line_no)
