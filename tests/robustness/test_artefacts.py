"""The corruption harness over every lmaps HDF5 artefact (session, model, timeline, classes,
tool, compliance, map, volume, truth): each damaged copy through every command that reads
that kind (tests.robustness.artefacts.COMMANDS). The default suite runs a seeded sample;
``-m slow`` runs every mutation of every artefact."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from tests.robustness import harness
from tests.robustness.artefacts import COMMANDS, FAMILIES, FILES, ArtCase, argv_of, mutate_h5, mutations, outputs_of
from tests.robustness.conftest import ArtefactReferences

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

BASES = tuple(COMMANDS)


def check_artefact_case(case: ArtCase, artefacts: dict[str, str], refs: ArtefactReferences,
                        tmp_path: Path) -> list[str]:
    """Run every command of the case's artefact kind on its damaged copy; record each outcome;
    the failures."""
    src = Path(artefacts[case.base])
    (tmp_path / "in").mkdir()
    damaged = tmp_path / "in" / src.name
    mutate_h5(src, damaged, case.mutation)
    before = harness.tree_hash(tmp_path / "in")
    shared = harness.tree_hash(src.parent)
    fails = []
    old = Path.cwd()
    os.chdir(tmp_path)
    try:
        for name, template in COMMANDS[case.base]:
            shutil.rmtree(tmp_path / "out", ignore_errors=True)
            (tmp_path / "out").mkdir()
            argv = argv_of(template, f"in/{src.name}", artefacts)
            outputs = outputs_of(argv)
            ref = refs.get(case.base, name, argv, outputs)
            r = harness.run_lmaps(*argv)
            outcome, detail = harness.judge(r, harness.judge_artefact(r, tmp_path, outputs, ref, case.checked))
            harness.record(case.kind, name, case.id, outcome, detail)
            if outcome == "FAIL":
                fails.append(f"{name}: {detail}")
    finally:
        os.chdir(old)
    if harness.tree_hash(tmp_path / "in") != before or harness.tree_hash(src.parent) != shared:
        harness.record(case.kind, "inputs unchanged", case.id, "FAIL", "an input changed")
        fails.append("an input changed")
    return fails


def _cases(artefacts: dict[str, str], base: str, family: str) -> list[ArtCase]:
    return [ArtCase(base, m) for m in mutations(Path(artefacts[base]), family)]


def _run_all(cases: list[ArtCase], artefacts: dict[str, str], refs: ArtefactReferences,
             tmp_path: Path) -> None:
    fails = []
    for i, case in enumerate(cases):
        folder = tmp_path / f"c{i}"
        folder.mkdir()
        fails += [f"{case.id} [{f}" for f in check_artefact_case(case, artefacts, refs, folder)]
    assert not fails, "\n".join(fails)


#: Cases per artefact in the default suite (drawn with a seed from all its mutations).
DEFAULT_PER_BASE = 4


@pytest.mark.parametrize("base", BASES)
def test_damaged_artefact_sample(base: str, artefacts: dict[str, str], artefact_references: ArtefactReferences,
                                 tmp_path: Path) -> None:
    import random

    every = [c for fam in FAMILIES for c in _cases(artefacts, base, fam)]
    rng = random.Random(f"{base}-12")
    _run_all(rng.sample(every, min(DEFAULT_PER_BASE, len(every))), artefacts, artefact_references, tmp_path)


def _full_params() -> list[object]:
    return [pytest.param(b, f, id=f"{b}-{f}") for b in BASES for f in FAMILIES]


@pytest.mark.slow
@pytest.mark.parametrize(("base", "family"), _full_params())
def test_damaged_artefact_full(base: str, family: str, artefacts: dict[str, str],
                               artefact_references: ArtefactReferences, tmp_path: Path) -> None:
    _run_all(_cases(artefacts, base, family), artefacts, artefact_references, tmp_path)


def test_every_artefact_is_made(artefacts: dict[str, str]) -> None:
    assert all(Path(artefacts[b]).is_file() for b in FILES)
