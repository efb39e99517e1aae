"""Bad input through the real entry point: one line on stderr, the documented exit code."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from lmaps.formats.map_file import write_map
from lmaps.formats.provenance import Provenance
from lmaps.mapping.grid import Grid
from lmaps.mapping.voxel_map import VoxelMap

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)


def lmaps(*args: str) -> subprocess.CompletedProcess[str]:
    """The console entry point in a fresh interpreter."""
    code = "import sys; from lmaps.cli.main import run; sys.argv = ['lmaps', *sys.argv[1:]]; run()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)


def lmaps_here(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, *args: str
               ) -> subprocess.CompletedProcess[str]:
    """The console entry point ``run()`` in this process (fast; same error handling)."""
    from lmaps.cli.main import run
    from lmaps.formats._atomic import unprotect_all

    monkeypatch.setattr(sys, "argv", ["lmaps", *args])
    unprotect_all()
    with pytest.raises(SystemExit) as exit_info:
        run()
    unprotect_all()
    out = capsys.readouterr()
    code = exit_info.value.code
    return subprocess.CompletedProcess(args, code if isinstance(code, int) else 1, out.out, out.err)


@pytest.fixture(scope="module")
def a_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("m") / "m.h5"
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (12, 12, 12)))
    m.insert(2, 0.0, (6.5, 6.5, 6.5), (1, 0, 0))
    write_map(path, m, Provenance.capture({}))
    return path


def one_error_line(r: subprocess.CompletedProcess[str], code: int, text: str) -> None:
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == code, r.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and text in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


@pytest.mark.parametrize(
    ("args", "code", "text"),
    [
        (("map", "query", "{map}", "--at", "1,2"), 2, "expected 3 comma-separated numbers"),
        (("map", "query", "{map}", "--at", "6,6,6", "--direction", "nan,0,0"), 2, "finite"),
        (("map", "query", "{map}", "--at", "6,6,6", "--direction", "0,0,0"), 2, "must not be zero"),
        (("map", "query", "{map}", "--at", "6,6,6", "--time", "inf"), 2, "finite number of seconds"),
        (("map", "query", "{map}", "--at", "900,900,900"), 2, "outside the map's grid"),
        (("map", "query", "{map}", "--at", "6,6,6", "--fusion", "mean"), 2, "unknown fusion"),
        (("map", "info", "{dir}"), 3, "is a folder"),
        (("map", "info", "{dir}/missing.h5"), 3, "no such file"),
        (("map", "view", "{map}", "-o", "{dir}"), 3, "is a folder"),
        (("map", "view", "{map}", "-o", "{map}"), 3, "overwrite an input"),
        (("simulate", "-o", "{dir}/s.h5", "--voxel", "0"), 2, "voxel_mm must be a positive number"),
        (("simulate", "-o", "{dir}/s.h5", "--seed", "-1"), 2, "--seed"),
        (("simulate", "-o", "{dir}/s.h5", "--misclassify", "nan"), 2, "--misclassify"),
        (("experiment", "paper", "--out", "{map}"), 2, "not a folder"),
        (("nonsense",), 2, "No such command"),
    ],
)
def test_bad_input_gives_one_line(
    a_map: Path, args: tuple[str, ...], code: int, text: str, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    argv = [a.format(map=a_map, dir=a_map.parent) for a in args]
    one_error_line(lmaps_here(capsys, monkeypatch, *argv), code, text)
    assert not list(a_map.parent.glob(".*.tmp"))


def test_the_installed_entry_point_gives_one_line(a_map: Path) -> None:
    one_error_line(lmaps("map", "query", str(a_map), "--at", "1,2"), 2, "expected 3 comma-separated numbers")
    one_error_line(lmaps("map", "info", str(a_map.parent / "missing.h5")), 3, "no such file")


def test_json_output_is_strict_json(a_map: Path) -> None:
    import json

    r = lmaps("map", "info", str(a_map), "--json")
    assert r.returncode == 0
    json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
