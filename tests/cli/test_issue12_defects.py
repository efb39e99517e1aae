"""Regression tests of the defects listed in issue 12 (bad input found by trying lmaps as a
new user would); each failed before its fix."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.cli.test_bad_input_lines import lmaps_here, one_error_line

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

_RUN = "import sys; from lmaps.cli.main import run; sys.argv = ['lmaps', *sys.argv[1:]]; run()"


@pytest.mark.parametrize("args", [(), ("map",), ("calibrate", "pivot")])
def test_help_into_a_closed_pipe_exits_quietly(args: tuple[str, ...], tmp_path: Path) -> None:
    """``lmaps ... --help | head -1``: no 'Broken pipe' message, exit 0 or 141 (SIGPIPE)."""
    cmd = shlex.join([sys.executable, "-c", _RUN, *args, "--help"])
    r = subprocess.run(["bash", "-c", f"{cmd} 2>err.txt | head -1 >/dev/null; "
                        "echo ${PIPESTATUS[0]}"], capture_output=True, text=True, cwd=tmp_path)
    err = (tmp_path / "err.txt").read_text()
    assert int(r.stdout.strip()) in (0, 141) and err == "", (r.stdout, err)


def test_ingest_of_a_csv_with_unknown_columns_explains_as_inspect_does(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    csv = tmp_path / "u.csv"
    csv.write_text("t,foo,bar\n0.0,1.0,2.0\n")
    out = tmp_path / "s.h5"
    ingest = lmaps_here(capsys, monkeypatch, "ingest", str(csv), "-o", str(out))
    inspect = lmaps_here(capsys, monkeypatch, "inspect", str(csv))
    one_error_line(ingest, 3, "no force (fx, fy, fz) or pose")
    assert ingest.stderr == inspect.stderr and "the header has t, foo, bar" in ingest.stderr
    assert not out.exists()


def test_ingest_refuses_a_decimal_comma_in_a_force_cell(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    csv = tmp_path / "f.csv"
    csv.write_text("t,fx,fy,fz\n0.0,1.0,2.0,3.0\n0.1,1.0,61,285,3.0\n")
    out = tmp_path / "s.h5"
    r = lmaps_here(capsys, monkeypatch, "ingest", str(csv), "-o", str(out))
    one_error_line(r, 3, "f.csv: line 3 has 5 cells, the header 4")
    assert not out.exists()


def test_inspect_of_a_wav_without_start_time_shows_its_duration(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np
    import soundfile as sf

    wav = tmp_path / "x.wav"
    sf.write(wav, np.zeros(8000 * 3 + 4000), 8000)
    r = lmaps_here(capsys, monkeypatch, "inspect", str(wav))
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0].endswith("duration 3.500 s") and "3.500 s, t0" in r.stdout


@pytest.fixture(scope="module")
def spot_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A map whose only entries (bone at t = 0 and 1 s) lie around (10.5, 10.5, 10.5) mm."""
    from lmaps.formats.map_file import write_map
    from lmaps.formats.provenance import Provenance
    from lmaps.mapping.grid import Grid
    from lmaps.mapping.voxel_map import VoxelMap

    path = tmp_path_factory.mktemp("m") / "m.h5"
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (21, 21, 21)))
    m.insert(2, 0.0, (10.5, 10.5, 10.5))
    m.insert(2, 1.0, (10.5, 10.5, 10.5))
    write_map(path, m, Provenance.capture({}))
    return path


@pytest.mark.parametrize("name", ["ptm.nrrd", "ptm.vtk", "ptm"])
def test_map_view_refuses_an_output_that_is_not_hdf5(
        spot_map: Path, tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / name
    r = lmaps_here(capsys, monkeypatch, "map", "view", str(spot_map), "--view", "ptm", "-o", str(out))
    one_error_line(r, 2, "map view writes an HDF5 volume; name it .h5 (or .hdf5)")
    assert not out.exists()
    ok = lmaps_here(capsys, monkeypatch, "map", "view", str(spot_map), "-o", str(tmp_path / "v.HDF5"))
    assert ok.returncode == 0, ok.stderr


def test_view_at_without_time_names_the_time_option(
        spot_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "v.h5"
    r = lmaps_here(capsys, monkeypatch, "map", "view", str(spot_map), "--view", "at", "-o", str(out))
    one_error_line(r, 2, "--view at needs --time T")
    assert not out.exists()


@pytest.mark.parametrize(("time", "label"), [("-1000", "unknown"), ("-0.5", "unknown"),
                                             ("0.5", "bone"), ("1000", "bone")])
def test_map_query_before_the_first_entry_is_unknown(
        spot_map: Path, time: str, label: str, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    r = lmaps_here(capsys, monkeypatch, "map", "query", str(spot_map), "--at", "10.5,10.5,10.5",
                   "--time", time)
    assert r.returncode == 0 and r.stdout.split()[0] == label, (r.stdout, r.stderr)


def test_experiment_paper_takes_o_like_every_other_command() -> None:
    import typer.main

    from lmaps.cli.main import app

    group = typer.main.get_command(app)
    paper = group.commands["experiment"].commands["paper"]  # type: ignore[attr-defined]
    out = next(p for p in paper.params if p.name == "out")
    assert "-o" in out.opts and "--out" in out.opts


def _right_edges(line: str) -> list[int]:
    """End positions of the cells of a table line (cells separated by 2+ spaces)."""
    import re

    return [m.end() for m in re.finditer(r"\S+(?: \S+)*", line)]


def test_classify_eval_tables_are_aligned(capsys: pytest.CaptureFixture[str]) -> None:
    from lmaps.cli.classify_extra_cmd import print_eval

    names = ["off", "a-rather-long-class", "bone"]
    doc = {"accuracy": 0.5, "samples": 123456789, "labels": names,
           "confusion": [[123456789, 0, 1], [2, 3, 4], [5, 6, 7]], "rejected": [0, 12345678901, 2],
           "per_class": {"off": {"precision": 0.5, "recall": None, "f1": None, "support": 1},
                         "a-rather-long-class": {"precision": 1.0, "recall": 0.25, "f1": 0.4,
                                                 "support": 123456789},
                         "bone": {"precision": None, "recall": 0.0, "f1": 0.0, "support": 3}}}
    print_eval(doc)
    lines = capsys.readouterr().out.splitlines()
    for block in (lines[1:5], lines[5:9]):
        edges = [_right_edges(x) for x in block]
        assert all(e[1:] == edges[0][1:] for e in edges), "\n".join(block)
    assert lines[6].split()[2:4] == ["-", "-"]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from typer.testing import CliRunner

    from lmaps.cli.main import app

    path = tmp_path_factory.mktemp("sim") / "sim.h5"
    r = CliRunner().invoke(app, ["simulate", "--path", "brownian", "--seed", "1",
                                 "--max-steps", "40", "-o", str(path)])
    assert r.exit_code == 0, r.output
    return path


def test_score_says_correct_share_and_known_share_and_prints_confusion(
        simulated: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import json
    import re

    text = lmaps_here(capsys, monkeypatch, "score", str(simulated))
    doc = json.loads(lmaps_here(capsys, monkeypatch, "score", str(simulated), "--json").stdout)
    assert text.returncode == 0, text.stderr
    lines = text.stdout.splitlines()
    for view in ("ptm", "tfm"):
        s = doc[view]
        i = next(k for k, x in enumerate(lines) if x.startswith(view.upper() + ":"))
        share = 100 * s["correct"] / s["known"]
        assert re.search(rf"{s['correct']} correct, {s['incorrect']} incorrect of {s['known']} "
                         rf"known voxels \({share:.1f} % correct\); known: {s['known']} of "
                         rf"{s['total']} voxels \({100 * s['known_share']:.1f} %\)", lines[i])
        table = lines[i + 1:i + 5]
        assert table[0].split()[-3:] == ["empty", "bone", "dura"]
        names = s["labels"]
        for row in table[1:]:
            cells = row.split()
            r = names.index(cells[0])
            assert [int(c) for c in cells[1:]] == s["confusion"][r][1:]
        edges = [_right_edges(x) for x in table]
        assert all(e[1:] == edges[0][1:] for e in edges)


@pytest.fixture(scope="module")
def no_rate_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sample pivot recording ingested, plus an audio group without its sample_rate."""
    import h5py
    import numpy as np
    from typer.testing import CliRunner

    from lmaps.cli.main import app

    out = tmp_path_factory.mktemp("s") / "no-rate.h5"
    sample = Path(__file__).parents[2] / "sample_data" / "pivot" / "recording.mcap"
    r = CliRunner().invoke(app, ["ingest", str(sample), "-o", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    with h5py.File(out, "a") as f:
        f.create_group("audio").create_dataset("samples", data=np.zeros(100, np.float32))
    return out


def test_build_and_calibrate_pivot_ignore_audio_without_sample_rate(
        no_rate_session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np

    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.timeline_file import write_timeline
    from lmaps.sensing.timeline import Timeline

    t = read_session(no_rate_session, streams=("force",)).force.t_ns  # type: ignore[union-attr]
    classes = tmp_path / "classes.h5"
    write_timeline(classes, Timeline(t, np.full(t.size, 1, np.int16), np.ones(t.size, np.float32),
                                     ("unknown", "empty", "bone", "dura")), "force",
                   Provenance.capture({}))
    r = lmaps_here(capsys, monkeypatch, "calibrate", "pivot", str(no_rate_session), "-o",
                   str(tmp_path / "tool.h5"))
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    r = lmaps_here(capsys, monkeypatch, "build", str(no_rate_session), "--classes", str(classes),
                   "--tip-offset", "0,0,180", "-o", str(tmp_path / "m.h5"))
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert (tmp_path / "m.h5").is_file() and (tmp_path / "tool.h5").is_file()
