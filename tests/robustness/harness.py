"""Run one command on one damaged input in process and judge the outcome.

Outcomes: ``ok`` (exit 0, the same result as the intact input), ``partial`` (exit 0, less
than the intact input, stated by a ``warning:`` line or an inspect ``problems`` entry),
``refused(2)`` / ``refused(3)`` (one ``error:`` line on stderr, nothing written) and ``FAIL``
(a traceback, exit 1, a Python warning, a non-finite number, a leftover or partial output,
a changed input, or a silent change of the result). ``changed*``: a byte flip in a format
without checksums (WAV, ROS 1 bag, SQLite) read as another valid file, exit 0, all else
clean: no reader can tell, so it is counted apart, not failed.
"""

from __future__ import annotations

import hashlib
import io
import json
import signal
import sys
import traceback
import warnings
from collections import Counter
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

OUTCOMES = ("ok", "partial", "refused(2)", "refused(3)", "changed*", "FAIL")
# (kind, command) -> outcome -> count; filled by record(), printed by conftest's summary hook.
TABLE: dict[tuple[str, str], Counter[str]] = {}
FAILURES: list[str] = []


@dataclass
class Run:
    code: int
    stdout: str
    stderr: str
    error: str = ""  # a traceback, if the command raised
    py_warnings: list[str] = field(default_factory=list)


_COMMANDS: dict[int, Any] = {}


def _cached_command(typer_instance: Any) -> Any:
    """typer.main.get_command, once per app: typer rebuilds the click tree of every command
    from the signatures on each call (0.25 s of a 0.3 s ``lmaps map info``)."""
    key = id(typer_instance)
    if key not in _COMMANDS:
        _COMMANDS[key] = _ORIGINAL[0](typer_instance)
    return _COMMANDS[key]


_ORIGINAL: list[Any] = []  # typer.main.get_command itself, taken before it is patched


def run_lmaps(*args: str) -> Run:
    """``lmaps ARGS`` through the console entry point ``run()`` in this process (the click
    command tree built once)."""
    import typer.main

    from lmaps.cli.main import run
    from lmaps.formats._atomic import unprotect_all

    if not _ORIGINAL:
        _ORIGINAL.append(typer.main.get_command)
    out, err = io.StringIO(), io.StringIO()
    old = signal.getsignal(signal.SIGTERM)
    unprotect_all()
    code, error = 1, ""
    with (mock.patch.object(sys, "argv", ["lmaps", *args]), redirect_stdout(out),
          mock.patch.object(typer.main, "get_command", _cached_command),
          redirect_stderr(err), warnings.catch_warnings(record=True) as caught):
        warnings.simplefilter("always")
        try:
            run()
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
        except BaseException:
            error = traceback.format_exc()
    signal.signal(signal.SIGTERM, old)
    unprotect_all()
    return Run(code, out.getvalue(), err.getvalue(), error,
               [f"{w.category.__name__}: {w.message}" for w in caught])


def tree_hash(path: Path) -> str:
    """A hash of a file, or of a folder's names and contents (inputs must not change)."""
    h = hashlib.sha256()
    if path.is_dir():
        for p in sorted(path.rglob("*")):
            h.update(str(p.relative_to(path)).encode())
            if p.is_file():
                h.update(p.read_bytes())
    elif path.is_file():
        h.update(path.read_bytes())
    else:
        h.update(b"<missing>")
    return h.hexdigest()


def session_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every dataset of an HDF5 file by name (attributes of the audio group as arrays)."""
    import h5py

    out: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
        f.visititems(visit)
        if "audio" in f:
            for k in ("sample_rate", "t0_ns"):
                if k in f["audio"].attrs:
                    out[f"audio@{k}"] = np.asarray(f["audio"].attrs[k])
    return out


def _lines(text: str) -> list[str]:
    return [x for x in text.splitlines() if x.strip()]


def _rows_subset(got: dict[str, np.ndarray], ref: dict[str, np.ndarray], group: str) -> str:
    """'' if each row of a timed stream in ``got`` is a row of the reference stream."""
    t_key = f"{group}/t_ns"
    if t_key not in got:
        return ""
    if t_key not in ref:
        return f"{group}: a stream the intact input does not have"
    t, rt = got[t_key], ref[t_key]
    idx = np.searchsorted(rt, t)
    ok = (idx < rt.size) & (rt[np.minimum(idx, rt.size - 1)] == t)
    if not ok.all():
        return f"{group}: {int((~ok).sum())} time stamps the intact input does not have"
    for name, arr in got.items():
        if name.startswith(f"{group}/") and name != t_key and not np.array_equal(arr, ref[name][idx]):
            return f"{name}: values differ from the intact input's at the same times"
    return ""


def judge_ingest(r: Run, out: Path, ref: dict[str, np.ndarray], partial: bool,
                 checked: bool = True) -> tuple[str, str]:
    """Outcome and detail of ``lmaps ingest ... -o out`` against the intact input's arrays."""
    folder = out.parent
    leftovers = [p.name for p in folder.iterdir() if p.name.startswith(".") and p.name.endswith(".tmp")]
    if leftovers:
        return "FAIL", f"temp files left: {leftovers}"
    if r.code in (2, 3):
        return _refusal(r, [out])
    if r.code != 0:
        return "FAIL", f"exit {r.code}: {r.stderr.strip()[-300:]}"
    bad = [x for x in _lines(r.stderr) if not x.startswith("warning: ")]
    if bad:
        return "FAIL", f"stderr on success: {bad[:2]}"
    if not out.is_file():
        return "FAIL", "exit 0 and no session written"
    got = session_arrays(out)
    for name, arr in got.items():
        if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
            return "FAIL", f"non-finite values in {name}"
    if set(got) == set(ref) and all(np.array_equal(got[k], ref[k]) for k in ref):
        return "ok", ""
    warned = any(x.startswith("warning: ") for x in _lines(r.stderr))
    if not checked:
        return "changed*", "another valid file (no checksum in the format)"
    if not warned:
        return "FAIL", f"silent change: datasets {sorted(set(got) ^ set(ref))} or values differ, no warning"
    for group in ("force", "pose", "labels"):
        why = _rows_subset(got, ref, group)
        if why:
            return "FAIL", f"partial result not a part of the intact one: {why}"
    if "audio/samples" in got and got["audio/samples"].size > ref.get("audio/samples", np.zeros(0)).size:
        return "FAIL", "more audio samples than the intact input has"
    if not partial:
        shorter = [g for g in ("force", "pose", "labels", "audio")
                   if f"{g}/t_ns" in got and got[f"{g}/t_ns"].size < ref[f"{g}/t_ns"].size]
        if shorter:
            return "FAIL", f"streams {shorter} cut short without --allow-partial"
    return "partial", _lines(r.stderr)[0][:160]


def judge_inspect(r: Run, ref: dict[str, Any], checked: bool = True) -> tuple[str, str]:
    """Outcome of ``lmaps inspect --json`` against the intact input's JSON."""
    if r.code in (2, 3):
        return _refusal(r, [])
    if r.code != 0:
        return "FAIL", f"exit {r.code}: {r.stderr.strip()[-300:]}"
    bad = [x for x in _lines(r.stderr) if not x.startswith("warning: ")]
    if bad:
        return "FAIL", f"stderr on success: {bad[:2]}"
    try:
        doc = json.loads(r.stdout, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    except ValueError as err:
        return "FAIL", f"stdout is not strict JSON ({err})"

    def key(d: dict[str, Any]) -> list[tuple[Any, ...]]:
        return [(t["topic"], t["msgtype"], t["count"], t["start_ns"], t["end_ns"]) for t in d["topics"]]

    if key(doc) == key(ref) and not doc["problems"] and doc["format"] == ref["format"]:
        return "ok", ""
    if not checked:
        return "changed*", "another valid file (no checksum in the format)"
    if doc["problems"] or _lines(r.stderr):
        if not doc["topics"]:
            return "FAIL", "exit 0 with no topic at all (nothing read): should be refused"
        return "partial", (doc["problems"] or _lines(r.stderr))[0][:160]
    return "FAIL", "silent change: topics or counts differ from the intact input, no problem stated"


def _refusal(r: Run, outputs: list[Path]) -> tuple[str, str]:
    lines = _lines(r.stderr)
    if len(lines) != 1 or not lines[0].startswith("error: "):
        return "FAIL", f"exit {r.code} without one error line: {lines[:3]}"
    if r.stdout.strip():
        return "FAIL", f"exit {r.code} with stdout: {r.stdout[:100]!r}"
    written = [p.name for p in outputs if p.exists()]
    if written:
        return "FAIL", f"exit {r.code} and an output was written: {written}"
    return f"refused({r.code})", lines[0][:160]


def judge(r: Run, judged: tuple[str, str]) -> tuple[str, str]:
    """Failures that come before the per-command judgement: tracebacks and Python warnings."""
    if r.error:
        last = r.error.strip().splitlines()[-1]
        return "FAIL", f"traceback: {last}"
    if r.py_warnings:
        return "FAIL", f"Python warning printed: {r.py_warnings[0][:200]}"
    return judged


def record(kind: str, command: str, case_id: str, outcome: str, detail: str) -> None:
    TABLE.setdefault((kind, command), Counter())[outcome] += 1
    if outcome == "FAIL":
        FAILURES.append(f"{case_id} [{command}]: {detail}")


def table() -> str:
    """The outcome table (Markdown) of the cases run so far."""
    head = ["file kind", "command", "cases", *OUTCOMES]
    rows = [head, ["---"] * len(head)]
    total: Counter[str] = Counter()
    for (kind, cmd), c in sorted(TABLE.items()):
        rows.append([kind, cmd, str(sum(c.values())), *(str(c[o]) for o in OUTCOMES)])
        total.update(c)
    rows.append(["all", "", str(sum(total.values())), *(str(total[o]) for o in OUTCOMES)])
    return "\n".join("| " + " | ".join(r) + " |" for r in rows)


# -- commands on damaged artefacts --------------------------------------------------------------

@dataclass
class Reference:
    """The result of a command on the intact input: stdout (parsed JSON, or text) and the
    arrays of each output file."""

    stdout: Any
    outputs: dict[str, dict[str, np.ndarray]]


def strict_json(text: str) -> Any:
    """The JSON document of ``text``; ValueError for NaN/Infinity (not JSON) or bad syntax."""
    return json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


def parse_stdout(text: str) -> Any:
    """Parsed JSON when stdout is JSON, else the text itself."""
    try:
        return strict_json(text)
    except ValueError:
        return text


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
        return False
    if a.dtype.kind in "fc":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


def reference_of(r: Run, folder: Path, outputs: list[str]) -> Reference:
    assert r.code == 0 and not r.error, f"intact input refused: {r.stderr}{r.error}"
    return Reference(parse_stdout(r.stdout), {o: session_arrays(folder / o) for o in outputs})


_NON_FINITE = ("nan", "inf", "-inf", "infinity")


def judge_artefact(r: Run, folder: Path, outputs: list[str], ref: Reference, checked: bool) -> tuple[str, str]:
    """Outcome of a command on a damaged artefact, run in ``folder`` (outputs relative to it)
    against the intact input's result: one error line and nothing written, or exit 0 with
    the same stdout and outputs; a different result is a FAIL unless stated by a warning
    (partial) or the input is another valid file (changed*)."""
    leftovers = [str(p.relative_to(folder)) for p in folder.rglob(".*.tmp")]
    if leftovers:
        return "FAIL", f"temp files left: {leftovers}"
    if r.code in (2, 3):
        return _refusal(r, [folder / o for o in outputs])
    if r.code != 0:
        return "FAIL", f"exit {r.code}: {r.stderr.strip()[-300:]}"
    bad = [x for x in _lines(r.stderr) if not x.startswith("warning: ")]
    if bad:
        return "FAIL", f"stderr on success: {bad[:2]}"
    got_out = parse_stdout(r.stdout)
    if isinstance(ref.stdout, dict | list) and not isinstance(got_out, dict | list):
        return "FAIL", f"stdout is not strict JSON: {r.stdout[:120]!r}"
    if isinstance(got_out, str) and any(w in _NON_FINITE for w in got_out.lower().replace(",", " ").split()):
        return "FAIL", "a non-finite number in the output text"
    differs: list[str] = []
    for o in outputs:
        if not (folder / o).is_file():
            return "FAIL", f"exit 0 and {o} not written"
        got = session_arrays(folder / o)
        want = ref.outputs[o]
        for name, arr in got.items():
            if (arr.dtype.kind in "fc" and not np.all(np.isfinite(arr))
                    and (name not in want or np.all(np.isfinite(want[name])))):
                return "FAIL", f"non-finite values in {o}:{name}"
        differs += [f"{o}:{k}" for k in sorted(set(got) ^ set(want))]
        differs += [f"{o}:{k}" for k in sorted(set(got) & set(want)) if not _same(got[k], want[k])]
    if got_out != ref.stdout:
        differs.append("stdout")
    if not differs:
        return "ok", ""
    if not checked:
        return "changed*", f"another valid file (no checksum, or an optional member): {differs[:3]}"
    warned = [x for x in _lines(r.stderr) if x.startswith("warning: ")]
    if warned:
        return "partial", warned[0][:160]
    return "FAIL", f"silent change: {differs[:4]} differ from the intact input's, no warning"
