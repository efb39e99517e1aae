"""Every exported file records where it came from: the lmaps version, the export's command
line and the SHA-256 of the map it was made from (read back with each format's own reader)."""

from __future__ import annotations

import json
from pathlib import Path

import nrrd
import pytest
from mcap.reader import make_reader

from lmaps.formats.provenance import sha256_file
from lmaps.workflow.export import ExportOptions, export_map
from tests.export_fixtures import history_map


@pytest.fixture
def source(tmp_path: Path) -> Path:
    path = tmp_path / "m.h5"
    history_map(path)
    return path


def _run(source: Path, name: str) -> tuple[Path, str, str]:
    options = ExportOptions(map=source, output=source.parent / name)
    export_map(options)
    return source.parent / name, options.command_line(), sha256_file(source)


@pytest.mark.parametrize("name", ["m.nrrd", "m.seg.nrrd", "m.seq.nrrd"])
def test_nrrd_exports_record_their_provenance(source: Path, name: str) -> None:
    out, command, sha = _run(source, name)
    _, header = nrrd.read(str(out))
    assert header["lmaps_command_line"] == command and header["lmaps_source_sha256"] == sha


def test_vti_export_records_its_provenance(source: Path) -> None:
    import vtk

    out, command, sha = _run(source, "m.vti")
    reader = vtk.vtkXMLImageDataReader()
    reader.SetFileName(str(out))
    reader.Update()
    prov = reader.GetOutput().GetFieldData().GetAbstractArray("lmaps_provenance")
    assert [prov.GetValue(i) for i in range(1, 3)] == [command, sha]


def test_ply_export_records_its_provenance(source: Path) -> None:
    out, command, sha = _run(source, "m.ply")
    head = out.read_bytes().split(b"end_header")[0].decode()
    assert f"comment source sha256 {sha}" in head and " ".join(command.split()) in head


def test_mcap_export_records_its_provenance(source: Path) -> None:
    out, command, sha = _run(source, "m.mcap")
    with out.open("rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert meta["lmaps"]["command_line"] == command and meta["lmaps"]["source_sha256"] == sha
    assert json.loads(meta["lmaps"]["grid_shape"])
