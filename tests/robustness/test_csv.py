"""The corruption harness over CSV inputs: force and pose CSVs through ``inspect`` and
``ingest``, a CSV of label intervals through ``classify force train/eval --labels``. Each
damaged file is judged against the command's result on the clean text of what it still
validly says (tests.robustness.csv_cases.expected): the same result, or one error line; a
file the docs say is read transparently (BOM, CRLF, blank lines, trailing delimiters) must
be read; a file that says nothing valid must be refused."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

from tests.robustness import harness
from tests.robustness.artefacts import argv_of, outputs_of
from tests.robustness.csv_cases import (
    FILES,
    CsvCase,
    all_csv_cases,
    apply,
    csv_sample,
    expected,
    force_text,
    intervals_from_truth,
    pose_text,
)

COMMANDS = {
    "csv-force": [("inspect", ["inspect", "--json", "{M}"]),
                  ("ingest", ["ingest", "{M}", "-o", "out/s.h5", "--quiet"])],
    "csv-pose": [("inspect", ["inspect", "--json", "{M}"]), ("ingest", ["ingest", "{M}", "-o", "out/s.h5", "--quiet"])],
    "csv-intervals": [
        ("classify train --labels", ["classify", "force", "train", "{session}", "--labels", "{M}", "-o", "out/m.h5",
                                     "--json"]),
        ("classify eval --labels", ["classify", "force", "eval", "{model-force}", "{session}", "--labels", "{M}",
                                    "--json"]),
    ],
}


@pytest.fixture(scope="session")
def csv_texts(artefacts: dict[str, str]) -> dict[str, str]:
    return {"csv-force": force_text(), "csv-pose": pose_text(),
            "csv-intervals": intervals_from_truth(Path(artefacts["truth"]), Path(artefacts["session"]))}


_REFS: dict[tuple[str, str], tuple[harness.Run, harness.Reference | None]] = {}


def _in_folder(folder: Path, argv: list[str]) -> harness.Run:
    old = Path.cwd()
    os.chdir(folder)
    try:
        return harness.run_lmaps(*argv)
    finally:
        os.chdir(old)


def _reference(text: str, name: str, command: str, argv: list[str], outputs: list[str],
               folder: Path) -> harness.Reference | None:
    """The command's result on a clean CSV text (None: the clean text is refused too)."""
    key = (command, hashlib.sha256(text.encode()).hexdigest())
    if key not in _REFS:
        where = folder / f"ref-{len(_REFS)}"
        (where / "in").mkdir(parents=True)
        (where / "out").mkdir()
        (where / "in" / name).write_text(text, newline="")
        r = _in_folder(where, argv)
        ref = harness.reference_of(r, where, outputs) if r.code == 0 else None
        assert r.code in (0, 2, 3) and not r.error, f"clean text: {r.stderr}{r.error}"
        _REFS[key] = (r, ref)
    return _REFS[key][1]


def check_csv_case(case: CsvCase, texts: dict[str, str], artefacts: dict[str, str], tmp_path: Path) -> list[str]:
    name = FILES[case.kind]
    (tmp_path / "in").mkdir()
    damaged = tmp_path / "in" / name
    text = texts[case.kind]
    bad = apply(text, case.mutation)
    if bad is None:
        damaged.mkdir()
    else:
        damaged.write_bytes(bad.encode())
    want = expected(text, case.mutation)
    before = harness.tree_hash(tmp_path / "in")
    fails = []
    for command, template in COMMANDS[case.kind]:
        shutil.rmtree(tmp_path / "out", ignore_errors=True)
        (tmp_path / "out").mkdir()
        argv = argv_of(template, f"in/{name}", artefacts)
        outputs = outputs_of(argv)
        ref = None if want is None else _reference(want, name, command, argv, outputs, tmp_path.parent)
        r = _in_folder(tmp_path, argv)
        if ref is None and r.code == 0:  # must be refused
            outcome, detail = "FAIL", f"accepted (exit 0) a CSV that must be refused: {r.stderr.strip()[:120]}"
        elif ref is None:
            outcome, detail = harness.judge_artefact(r, tmp_path, outputs, harness.Reference(None, {}), True)
        else:
            outcome, detail = harness.judge_artefact(r, tmp_path, outputs, ref, True)
            if case.transparent and outcome.startswith("refused"):
                outcome, detail = "FAIL", f"refused a CSV that docs/ingest.md reads transparently: {detail}"
        outcome, detail = harness.judge(r, (outcome, detail))
        harness.record(case.kind, command, case.id, outcome, detail)
        if outcome == "FAIL":
            fails.append(f"{command}: {detail}")
    if harness.tree_hash(tmp_path / "in") != before:
        harness.record(case.kind, "inputs unchanged", case.id, "FAIL", "an input changed")
        fails.append("an input changed")
    return fails


@pytest.mark.parametrize("case", csv_sample(), ids=lambda c: c.id)
def test_damaged_csv_sample(case: CsvCase, csv_texts: dict[str, str], artefacts: dict[str, str],
                            tmp_path: Path) -> None:
    fails = check_csv_case(case, csv_texts, artefacts, tmp_path)
    assert not fails, "\n".join(fails)


@pytest.mark.slow
@pytest.mark.parametrize("case", all_csv_cases(), ids=lambda c: c.id)
def test_damaged_csv_full(case: CsvCase, csv_texts: dict[str, str], artefacts: dict[str, str],
                          tmp_path: Path) -> None:
    fails = check_csv_case(case, csv_texts, artefacts, tmp_path)
    assert not fails, "\n".join(fails)
