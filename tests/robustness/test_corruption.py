"""The corruption harness: every recording kind lmaps reads, damaged, through ``inspect`` and
``ingest`` (with and without ``--allow-partial``). The default suite runs a seeded sample;
``pytest -m slow tests/robustness`` runs every case. The outcome table is printed in the
terminal summary (conftest)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.robustness import harness
from tests.robustness.cases import Case, all_cases, default_sample, materialise
from tests.robustness.conftest import References

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

ALL = all_cases()
SAMPLE = default_sample(ALL, n=12)


def check_case(case: Case, bases: dict[str, Path], references: References, tmp_path: Path) -> None:
    """Run the case's commands; record each outcome; fail on any FAIL."""
    inputs = tmp_path / "in"
    inputs.mkdir()
    damaged = materialise(case, bases[case.base], inputs)
    before = harness.tree_hash(inputs)
    fails = []
    r = harness.run_lmaps("inspect", "--json", str(damaged))
    outcome, detail = harness.judge(r, harness.judge_inspect(r, references.inspect(case.base), case.checked))
    harness.record(case.kind, "inspect", case.id, outcome, detail)
    if outcome == "FAIL":
        fails.append(f"inspect: {detail}")
    for partial in (False, True):
        out_dir = tmp_path / f"out-{partial}"
        out_dir.mkdir()
        out = out_dir / "session.h5"
        argv = ["ingest", str(damaged), "-o", str(out), "--quiet", *(["--allow-partial"] * partial)]
        r = harness.run_lmaps(*argv)
        outcome, detail = harness.judge(r, harness.judge_ingest(r, out, references.ingest(case.base),
                                                                partial, case.checked))
        command = "ingest --allow-partial" if partial else "ingest"
        harness.record(case.kind, command, case.id, outcome, detail)
        if outcome == "FAIL":
            fails.append(f"{command}: {detail}")
    if harness.tree_hash(inputs) != before:
        harness.record(case.kind, "inputs unchanged", case.id, "FAIL", "an input changed")
        fails.append("an input changed")
    assert not fails, "\n".join(fails)


@pytest.mark.parametrize("case", SAMPLE, ids=lambda c: c.id)
def test_damaged_input_sample(case: Case, bases: dict[str, Path], references: References,
                              tmp_path: Path) -> None:
    check_case(case, bases, references, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("case", ALL, ids=lambda c: c.id)
def test_damaged_input_full(case: Case, bases: dict[str, Path], references: References,
                            tmp_path: Path) -> None:
    check_case(case, bases, references, tmp_path)
