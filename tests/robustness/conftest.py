"""Fixtures of the corruption harness: the intact base inputs and their reference results;
the outcome table in pytest's terminal summary (paste it into the issue note)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from tests.robustness import harness
from tests.robustness.cases import SAMPLES, audio_wav


def _build(folder: Path) -> dict[str, Path]:
    from tests.formats.ros_fixtures import random_stream, write_rosbag

    t, force, torque, pos, quat = random_stream(200, seed=3)
    data = {"t": t, "force": force, "torque": torque, "pos": pos, "quat": quat}
    out: dict[str, Path] = {}
    for name in ("pivot", "compliance", "milling-brownian", "milling-raster"):
        out[name] = SAMPLES / name / "recording.mcap"
    (folder / "flac").mkdir()
    for f in ("audio.flac", "audio.flac.json"):
        shutil.copy(SAMPLES / "milling-brownian" / f, folder / "flac" / f)
    out["flac"] = folder / "flac" / "audio.flac"
    (folder / "wav").mkdir()
    out["wav"] = folder / "wav" / "audio.wav"
    audio_wav(out["wav"])
    out["rosbag1"] = folder / "rec.bag"
    write_rosbag(out["rosbag1"], data, ros1=True)
    for storage in ("sqlite", "mcap"):
        (folder / storage).mkdir()
        out[f"rosbag2-{storage}"] = folder / storage / "bag"
        write_rosbag(out[f"rosbag2-{storage}"], data, ros1=False,
                     storage="mcap" if storage == "mcap" else "sqlite3")
    for p in out.values():
        p.exists() or pytest.fail(f"base input {p} was not written")
    return out


@pytest.fixture(scope="session")
def bases(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Base input name -> intact file or folder."""
    return _build(tmp_path_factory.mktemp("bases"))


class References:
    """The results of the intact inputs (computed once each, on first use)."""

    def __init__(self, bases: dict[str, Path], folder: Path) -> None:
        self.bases, self.folder = bases, folder
        self._ingest: dict[str, dict[str, Any]] = {}
        self._inspect: dict[str, dict[str, Any]] = {}

    def ingest(self, base: str) -> dict[str, Any]:
        if base not in self._ingest:
            out = self.folder / f"{base}.h5"
            r = harness.run_lmaps("ingest", str(self.bases[base]), "-o", str(out), "--quiet")
            assert r.code == 0 and not r.error, f"intact {base}: {r.stderr}{r.error}"
            self._ingest[base] = harness.session_arrays(out)
        return self._ingest[base]

    def inspect(self, base: str) -> dict[str, Any]:
        if base not in self._inspect:
            r = harness.run_lmaps("inspect", "--json", str(self.bases[base]))
            assert r.code == 0 and not r.error, f"intact {base}: {r.stderr}{r.error}"
            doc = json.loads(r.stdout)
            assert not doc["problems"], doc["problems"]
            self._inspect[base] = doc
        return self._inspect[base]


@pytest.fixture(scope="session")
def references(bases: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> References:
    return References(bases, tmp_path_factory.mktemp("refs"))


@pytest.fixture(scope="session")
def artefacts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Every lmaps HDF5 artefact, made once (tests.robustness.artefacts.make_artefacts)."""
    from tests.robustness.artefacts import make_artefacts

    return make_artefacts(tmp_path_factory.mktemp("artefacts"))


class ArtefactReferences:
    """The result of each command on each intact artefact (computed once, on first use), run
    in a folder laid out as the damaged runs are (``in/<file>``, ``out/``)."""

    def __init__(self, artefacts: dict[str, str], folder: Path) -> None:
        self.artefacts, self.folder = artefacts, folder
        self._done: dict[tuple[str, str], harness.Reference] = {}

    def get(self, base: str, command: str, argv: list[str], outputs: list[str]) -> harness.Reference:
        import os

        if (base, command) not in self._done:
            where = self.folder / f"{base}-{len(self._done)}"
            (where / "in").mkdir(parents=True)
            (where / "out").mkdir()
            src = Path(self.artefacts[base])
            shutil.copy(src, where / "in" / src.name)
            old = Path.cwd()
            os.chdir(where)
            try:
                r = harness.run_lmaps(*argv)
            finally:
                os.chdir(old)
            self._done[(base, command)] = harness.reference_of(r, where, outputs)
        return self._done[(base, command)]


@pytest.fixture(scope="session")
def artefact_references(artefacts: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> ArtefactReferences:
    return ArtefactReferences(artefacts, tmp_path_factory.mktemp("artefact-refs"))


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if not harness.TABLE:
        return
    terminalreporter.section("corruption harness")
    terminalreporter.write_line(harness.table())
    for line in harness.FAILURES[:60]:
        terminalreporter.write_line(f"FAIL {line}")
    if len(harness.FAILURES) > 60:
        terminalreporter.write_line(f"... and {len(harness.FAILURES) - 60} more failures")
