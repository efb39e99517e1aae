"""CSV cases of the corruption harness: a force CSV, a pose CSV (docs/ingest.md) and a CSV of
label intervals (``--labels``), each damaged by one spreadsheet or export mistake.

A mutation names what it does to the text (lines numbered as in the file, the header 1):
``bom``, ``crlf``, ``blank:L`` / ``blankws:L`` (an empty / whitespace line inserted before
line L), ``trailing`` (a delimiter at the end of every line), ``extra:L`` / ``missing:L``
(a cell added / the last cell removed), ``comma:L:C`` (a decimal comma in cell C),
``nan:L:C``, ``inf:L:C``, ``-inf:L:C``, ``text:L:C``, ``emptycell:L:C``, ``duphead:C`` (the
header name of column C repeated from column C-1), ``backwards:L`` (the times of lines L
and L+1 swapped), ``duptime:L`` (line L's time repeated from line L-1), ``empty``,
``headeronly`` and ``dir``.

Each mutation has its *expected* text: the clean CSV of what the damaged file says, when it
still says something valid (a BOM, CRLF, blank lines, trailing delimiters: the intact file,
which must be read the same; a repeated time: that table), else None (the file must be
refused). The harness runs the command on the expected text as its reference.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path

import numpy as np

KINDS = ("csv-force", "csv-pose", "csv-intervals")
FILES = {"csv-force": "force.csv", "csv-pose": "pose.csv", "csv-intervals": "intervals.csv"}
#: Mutations whose file the docs say is read transparently (a refusal is a failure).
TRANSPARENT = ("bom", "crlf", "blank", "blankws", "trailing")


def force_text(rows: int = 30, seed: int = 1) -> str:
    rng = np.random.default_rng(seed)
    lines = ["t,fx,fy,fz,tx,ty,tz"]
    for i in range(rows):
        v = rng.normal(0, 5, 6)
        lines.append(",".join([f"{i / 100:.2f}", *(f"{x:.3f}" for x in v)]))
    return "\n".join(lines) + "\n"


def pose_text(rows: int = 30, seed: int = 2) -> str:
    rng = np.random.default_rng(seed)
    lines = ["t,x,y,z,qx,qy,qz,qw"]
    for i in range(rows):
        p = 400 + rng.normal(0, 10, 3)
        q = rng.normal(0, 1, 4)
        q /= np.linalg.norm(q)
        lines.append(",".join([f"{i / 250:.3f}", *(f"{x:.3f}" for x in p), *(f"{x:.7f}" for x in q)]))
    return "\n".join(lines) + "\n"


def intervals_text(starts_ns: np.ndarray, ends_ns: np.ndarray, labels: list[str]) -> str:
    """Intervals in decimal seconds (exact: ns / 1e9 as a decimal)."""
    lines = ["t_start,t_end,label"]
    for s, e, name in zip(starts_ns.tolist(), ends_ns.tolist(), labels, strict=True):
        lines.append(f"{Decimal(s).scaleb(-9)},{Decimal(e).scaleb(-9)},{name}")
    return "\n".join(lines) + "\n"


def intervals_from_truth(truth: Path, session: Path, channel: str = "force_state") -> str:
    """The truth channel's intervals that overlap the session's pose time range, as CSV."""
    from lmaps.formats.labels_file import read_truth_h5
    from lmaps.formats.session import read_session

    iv = read_truth_h5(truth, channel)
    pose = read_session(session, ("pose",)).pose
    assert pose is not None
    keep = (iv.t_end_ns > pose.t_ns[0]) & (iv.t_start_ns < pose.t_ns[-1])
    return intervals_text(iv.t_start_ns[keep], iv.t_end_ns[keep], [iv.names[c] for c in iv.codes[keep]])


def _cells(line: str) -> list[str]:
    return line.split(",")


def apply(text: str, mutation: str) -> str | None:
    """The damaged text (None for ``dir``: a folder instead of the file)."""
    lines = text.rstrip("\n").split("\n")
    parts = mutation.split(":")
    op, args = parts[0], [int(x) for x in parts[1:]]
    if op == "empty":
        return ""
    if op == "dir":
        return None
    if op == "headeronly":
        return lines[0] + "\n"
    if op == "bom":
        return "\ufeff" + text
    if op == "crlf":
        return text.replace("\n", "\r\n")
    if op == "trailing":
        return "\n".join(x + "," for x in lines) + "\n"
    if op in ("blank", "blankws"):
        lines.insert(args[0] - 1, "" if op == "blank" else "  \t")
    elif op == "extra":
        lines[args[0] - 1] += ",1.5"
    elif op == "missing":
        lines[args[0] - 1] = ",".join(_cells(lines[args[0] - 1])[:-1])
    elif op == "duphead":
        head = _cells(lines[0])
        head[args[0]] = head[args[0] - 1]
        lines[0] = ",".join(head)
    elif op in ("backwards", "duptime"):
        a, b = _cells(lines[args[0] - 1]), _cells(lines[args[0] - 2 if op == "duptime" else args[0]])
        if op == "backwards":
            a[0], b[0] = b[0], a[0]
            lines[args[0]] = ",".join(b)
        else:
            a[0] = b[0]
        lines[args[0] - 1] = ",".join(a)
    else:
        line, col = args
        cells = _cells(lines[line - 1])
        cells[col] = {"comma": cells[col].replace(".", ","), "nan": "nan", "inf": "inf", "-inf": "-inf",
                      "text": "abc", "emptycell": ""}[op]
        lines[line - 1] = ",".join(cells)
    return "\n".join(lines) + "\n"


def expected(text: str, mutation: str) -> str | None:
    """The clean CSV of what the damaged file validly says, or None (must be refused)."""
    op = mutation.split(":")[0]
    if op in TRANSPARENT:
        return text
    if op in ("duptime", "backwards"):  # a table still; the reference run decides
        return apply(text, mutation)
    return None


@dataclass(frozen=True)
class CsvCase:
    kind: str
    mutation: str

    @property
    def id(self) -> str:
        return f"{self.kind}:{self.mutation}"

    @property
    def transparent(self) -> bool:
        return self.mutation.split(":")[0] in TRANSPARENT


def cases_of(kind: str) -> list[CsvCase]:
    """Every mutation of one CSV kind (numeric columns: all for force and pose, the two
    times for intervals)."""
    cols = {"csv-force": range(7), "csv-pose": range(8), "csv-intervals": range(2)}[kind]
    muts = ["bom", "crlf", "trailing", "blank:2", "blank:7", "blankws:5", "empty", "headeronly", "dir",
            "extra:2", "extra:6", "missing:3", "missing:6", "backwards:3", "duptime:4"]
    for c in cols:
        muts += [f"comma:5:{c}", f"nan:4:{c}", f"inf:6:{c}", f"-inf:3:{c}", f"text:5:{c}", f"emptycell:4:{c}"]
        if c:
            muts.append(f"duphead:{c}")
    return [CsvCase(kind, m) for m in muts]


def all_csv_cases() -> list[CsvCase]:
    return [c for k in KINDS for c in cases_of(k)]


def csv_sample(n: int = 30, seed: int = 12) -> list[CsvCase]:
    """The default suite's CSV cases: the transparent ones of the force CSV and ``n`` drawn."""
    every = all_csv_cases()
    picked = [c for c in every if c.kind == "csv-force" and c.transparent][:3]
    rest = [c for c in every if c not in picked]
    return picked + random.Random(seed).sample(rest, n)
