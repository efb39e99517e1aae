"""The export step from Python and through the CLI: the format table, what the writers are
given, every refusal of the issue's "Bad input" list (one line, nothing written), the time
origin (absolute times give the answers of relative seconds) and version-1 map files."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import nrrd
import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import InputError
from lmaps.formats.export_request import ExportRequest, ExportSummary
from lmaps.formats.map_file import read_map, read_time_origin, read_volumes
from lmaps.mapping.views import project
from lmaps.workflow import export as export_module
from lmaps.workflow.export import (
    DEFAULT_MAX_FRAMES,
    EXPORTERS,
    ExportOptions,
    export_map,
    format_of,
    frame_times,
    writer_for,
)
from lmaps.workflow.map_time import TIME_HELP, MapTime
from lmaps.workflow.maps import MapQueryOptions, MapViewOptions, map_query, map_view
from tests.cli.test_bad_input_lines import lmaps_here, one_error_line
from tests.export_fixtures import T0_NS, TIMES, TIPS, history_map

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()


@pytest.fixture
def a_map(tmp_path: Path) -> Path:
    path = tmp_path / "m.h5"
    history_map(path)
    return path


# ---------------------------------------------------------------------------- the table


def test_every_format_of_the_table_resolves_to_a_writer() -> None:
    assert set(EXPORTERS) == {"seg.nrrd", "seq.nrrd", "nrrd", "vti", "pvd", "ply", "mcap"}
    for fmt in EXPORTERS:
        assert callable(writer_for(fmt)), fmt


@pytest.mark.parametrize(
    ("name", "fmt", "expected"),
    [
        ("a.seg.nrrd", None, "seg.nrrd"),
        ("A.SEQ.NRRD", None, "seq.nrrd"),
        ("a.b.nrrd", None, "nrrd"),
        ("run.mcap", None, "mcap"),
        ("x.dat", "vti", "vti"),
        ("x.dat", ".seg.nrrd", "seg.nrrd"),
    ],
)
def test_the_format_is_the_longest_known_suffix_or_format(name: str, fmt: str | None, expected: str) -> None:
    assert format_of(Path(name), fmt) == expected


captured: list[ExportRequest] = []


def capture_writer(request: ExportRequest) -> ExportSummary:
    """A writer for the dispatcher test: keeps the request, writes one byte."""
    captured.append(request)
    request.path.write_bytes(b"x")
    return ExportSummary(1, 1, (str(request.path),), ("captured",))


def test_the_dispatcher_gives_the_writer_the_map_time_origin_frame_and_tool(
    a_map: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(EXPORTERS, "nrrd", "tests.workflow.test_export_step:capture_writer")
    captured.clear()
    r = export_map(ExportOptions(map=a_map, output=tmp_path / "x.nrrd", view="at", time=2.5, labels=("bone",)))
    (req,) = captured
    assert (req.view, req.time_s, req.labels, req.frame_times_s) == ("at", 2.5, ("bone",), None)
    assert (req.t0_ns, req.clock, req.frame_id) == (T0_NS, "recording", "base_link")
    assert req.tool_t_s is not None and req.tool_mm is not None and req.tool_labels is not None
    np.testing.assert_array_equal(req.tool_t_s, TIMES)
    np.testing.assert_array_equal(req.tool_mm, TIPS)
    assert req.tool_diameter_mm == 4.5 and np.array_equal(req.transform, np.eye(4))
    assert r.notes[-1] == "captured" and r.to_json()["t0_ns"] == T0_NS


def test_history_frames_default_to_the_change_times_thinned_to_a_cap() -> None:
    starts = np.array([0.0, 0.0, 1.0, 4.0])
    np.testing.assert_array_equal(frame_times(starts, 5.0, None), [0.0, 1.0, 4.0])
    many = np.arange(3000) * 0.01
    thinned = frame_times(many, 30.0, None)
    assert thinned.size == DEFAULT_MAX_FRAMES and thinned[0] == 0.0 and thinned[-1] == many[-1]
    np.testing.assert_allclose(frame_times(starts, 5.0, 2.0), [0.0, 2.0, 4.0, 5.0])
    np.testing.assert_allclose(frame_times(starts, 4.0, 2.0), [0.0, 2.0, 4.0])
    with pytest.raises(InputError, match="at most 100000"):
        frame_times(starts, 5.0, 1e-6)


# ---------------------------------------------------------------------------- the command line


def test_options_to_argv_through_the_cli_gives_the_same_result(a_map: Path, tmp_path: Path) -> None:
    rot = (0.0, -1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 1.0)
    options = ExportOptions(
        map=a_map, output=tmp_path / "a.seg.nrrd", view="as_of", time=MapTime.parse("@1700000002.75"),
        labels=("bone", "dura"), transform=rot,
    )
    argv = options.to_argv()
    assert argv[:4] == ("lmaps", "map", "export", str(a_map)) and "@1700000002.75" in argv
    assert argv[argv.index("--labels") + 1] == "bone,dura"
    direct = export_map(options).to_json()
    data, _ = nrrd.read(str(tmp_path / "a.seg.nrrd"))
    (tmp_path / "a.seg.nrrd").unlink()
    r = runner.invoke(app, [*argv[1:], "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout) == json.loads(json.dumps(direct)) and direct["time_s"] == 2.5
    again, _ = nrrd.read(str(tmp_path / "a.seg.nrrd"))
    np.testing.assert_array_equal(again, data)
    text = runner.invoke(app, ["map", "export", str(a_map), "-o", str(tmp_path / "h.seq.nrrd"), "--every", "1"])
    assert text.exit_code == 0 and "6 frames" in text.stdout and "note: coordinates" in text.stdout


def test_the_cli_help_names_the_time_forms() -> None:
    from lmaps.cli import map_cmd

    assert map_cmd.TIME_HELP == TIME_HELP
    for cmd in ("query", "view", "export"):
        out = runner.invoke(app, ["map", cmd, "--help"], env={"COLUMNS": "400"}).stdout
        assert "@EPOCH_SECONDS" in out and "ISO 8601" in out, cmd


ROT_SCALED = ",".join(str(x) for x in (2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 1))
SHEAR = ",".join(str(x) for x in (1, 0.1, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1))
MIRROR = ",".join(str(x) for x in (-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1))
PROJECTIVE = ",".join(str(x) for x in (1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0.5, 1))


@pytest.mark.parametrize(
    ("args", "code", "text"),
    [
        (("-o", "{dir}/out.xyz"), 2, "unknown export suffix; name it one of .seg.nrrd"),
        (("-o", "{dir}/out.nrrd", "--format", "tiff"), 2, "unknown export format"),
        (("-o", "{dir}/out.nrrd", "--view", "at", "--time", "99"), 2, "outside the map's history (0 .. 5 s"),
        (("-o", "{dir}/out.nrrd", "--view", "at", "--time", "-0.5"), 2, "outside the map's history"),
        (("-o", "{dir}/out.nrrd", "--view", "at", "--time", "@1600000000"), 2, "outside the map's history"),
        (("-o", "{dir}/out.nrrd", "--view", "at", "--time", "2023-11-14T22:13:20"), 2, "needs a zone"),
        (("-o", "{dir}/out.nrrd", "--view", "at", "--time", "soon"), 2, "not a time"),
        (("-o", "{dir}/out.seg.nrrd", "--view", "at"), 2, "--view at needs --time T"),
        (("-o", "{dir}/out.vti", "--view", "as_of"), 2, "--view as_of needs --time T"),
        (("-o", "{dir}/out.nrrd", "--time", "2"), 2, "--time is for --view at or as_of"),
        (("-o", "{dir}/out.nrrd", "--view", "sideways"), 2, "unknown projection"),
        (("-o", "{dir}/out.seq.nrrd", "--view", "ptm"), 2, "a history export (.seq.nrrd) holds as_of frames"),
        (("-o", "{dir}/out.seq.nrrd", "--every", "0"), 2, "--every must be a positive number"),
        (("-o", "{dir}/out.nrrd", "--every", "1"), 2, "--every is for history exports"),
        (("-o", "{dir}/out.nrrd", "--transform", ROT_SCALED), 2, "not rigid"),
        (("-o", "{dir}/out.nrrd", "--transform", SHEAR), 2, "not rigid"),
        (("-o", "{dir}/out.nrrd", "--transform", MIRROR), 2, "det R = -1"),
        (("-o", "{dir}/out.nrrd", "--transform", PROJECTIVE), 2, "last row must be 0 0 0 1"),
        (("-o", "{dir}/out.nrrd", "--transform", "1,0,0"), 2, "expected 16 numbers"),
        (("-o", "{dir}/out.nrrd", "--transform", "{dir}/missing.txt"), 2, "no such file"),
        (("-o", "{dir}/out.nrrd", "--transform", "{dir}/reg.tfm"), 2, "not read; give the 4x4"),
        (("-o", "{dir}/out.nrrd", "--transform", "{dir}/bad.txt"), 2, "'one' is not a number"),
        (("-o", "{dir}/out.nrrd", "--labels", "bone,marrow"), 2, "--labels marrow: no such label"),
        (("-o", "{dir}/out.nrrd", "--labels", "unknown"), 2, "the background"),
        (("-o", "{dir}/nowhere/out.nrrd"), 2, "does not exist"),
        (("-o", "{dir}/m.nrrd"), 3, "would overwrite an input"),
    ],
)
def test_every_bad_export_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
    args: tuple[str, ...], code: int, text: str,
) -> None:
    # the map under an export name: the output-over-input case (and HDF5 under .nrrd must not fool it)
    path = tmp_path / "m.nrrd"
    history_map(path)
    (tmp_path / "reg.tfm").write_text("#Insight Transform File V1.0\n")
    (tmp_path / "bad.txt").write_text("one 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    before = sorted(p.name for p in tmp_path.iterdir())
    argv = [a.replace("{dir}", str(tmp_path)) for a in args]
    r = lmaps_here(capsys, monkeypatch, "map", "export", str(path), *argv)
    one_error_line(r, code, text)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_a_transform_file_of_sixteen_numbers_is_read(a_map: Path, tmp_path: Path) -> None:
    reg = tmp_path / "reg.csv"
    reg.write_text("# CT <- base\n0,-1,0,1\n1,0,0,2\n0,0,1,3\n0,0,0,1\n")
    r = export_map(ExportOptions(map=a_map, output=tmp_path / "a.nrrd", transform=reg))
    _, header = nrrd.read(str(tmp_path / "a.nrrd"))
    np.testing.assert_allclose(header["space directions"], [[0, 0.5, 0], [-0.5, 0, 0], [0, 0, 0.5]])
    assert "moved by --transform" in r.notes[0]
    assert ExportOptions(map=a_map, output=tmp_path / "a.nrrd", transform=reg).to_argv()[-2:] == (
        "--transform", str(reg)
    )


# ---------------------------------------------------------------------------- time origin


@pytest.mark.parametrize(
    ("text", "ns"),
    [
        ("@1700000000.25", 1_700_000_000_250_000_000),
        ("@1700000000.123456789", 1_700_000_000_123_456_789),
        ("@-1.5", -1_500_000_000),
        ("2023-11-14T22:13:20.25Z", 1_700_000_000_250_000_000),
        ("2023-11-14T23:13:20.123456789+01:00", 1_700_000_000_123_456_789),
        ("2023-11-14 22:13:20+00:00", 1_700_000_000_000_000_000),
    ],
)
def test_absolute_times_parse_to_the_nanosecond_and_print_back(text: str, ns: int) -> None:
    t = MapTime.parse(text)
    assert t.absolute_ns == ns and t.is_absolute and MapTime.parse(str(t)) == t
    assert t.seconds(ns - 2_500_000_000) == 2.5


def test_relative_times_are_seconds_from_the_origin() -> None:
    t = MapTime.parse(" -1.25 ")
    assert t == MapTime(relative_s=-1.25) and t.seconds(T0_NS) == -1.25 and str(t) == "-1.25"
    with pytest.raises(InputError, match="finite number of seconds"):
        MapTime.parse("nan")
    with pytest.raises(InputError, match="not epoch seconds"):
        MapTime.parse("@noon")


def test_absolute_times_give_the_answers_of_relative_seconds(a_map: Path, tmp_path: Path) -> None:
    spellings = ("2.5", "@1700000002.75", "2023-11-14T22:13:22.75Z", "2023-11-14T17:13:22.750-05:00")
    times = [MapTime.parse(s) for s in spellings]
    assert {t.seconds(T0_NS) for t in times} == {2.5}
    labels = {map_query(MapQueryOptions(map=a_map, at=tuple(TIPS[2]), time=t)).label for t in times}
    assert labels == {"bone"}
    vols = []
    for k, t in enumerate(times):
        map_view(MapViewOptions(map=a_map, view="as_of", time=t, output=tmp_path / f"v{k}.h5"))
        vols.append(read_volumes(tmp_path / f"v{k}.h5")[2]["as_of"])
        export_map(ExportOptions(map=a_map, output=tmp_path / f"e{k}.nrrd", view="at", time=t))
        vols.append(nrrd.read(str(tmp_path / f"e{k}.nrrd"))[0])
    m = read_map(a_map).map
    for v in vols[0::2]:
        np.testing.assert_array_equal(v.ravel(), project(m.histories(), "as_of", 2.5))
    for v in vols[1::2]:
        np.testing.assert_array_equal(v.ravel(), project(m.histories(), "at", 2.5))
    for t in spellings[1:]:  # and through the command line
        r = runner.invoke(app, ["map", "query", str(a_map), "--at", "2,7,14", "--time", t, "--json"])
        assert r.exit_code == 0 and json.loads(r.stdout)["time_s"] == 2.5, r.output


def test_a_version_1_map_file_still_reads_without_a_time_origin(tmp_path: Path) -> None:
    path = tmp_path / "old.h5"
    m = history_map(path, version1=True)
    mf = read_map(path)
    assert (mf.t0_ns, mf.clock, mf.frame_id) == (0, "unknown", "base") and read_time_origin(path) == (0, "unknown")
    assert mf.map.histories().equals(m.histories())
    r = export_map(ExportOptions(map=path, output=tmp_path / "old.seg.nrrd", view="at", time=2.5))
    _, header = nrrd.read(str(tmp_path / "old.seg.nrrd"))
    assert (r.clock, r.t0_ns, header["lmaps_clock"], header["lmaps_frame"]) == ("unknown", 0, "unknown", "base")
    with pytest.raises(InputError, match="records no time origin"):
        map_query(MapQueryOptions(map=path, at=(2.0, 7.0, 14.0), time=MapTime.parse("@1700000002.75")))
    assert map_query(MapQueryOptions(map=path, at=(2.0, 7.0, 14.0), time=2.5)).label == "bone"


def test_new_map_files_record_the_origin_and_clock(a_map: Path, tmp_path: Path) -> None:
    import h5py

    assert read_time_origin(a_map) == (T0_NS, "recording")
    with h5py.File(a_map) as f:
        assert f.attrs["lmaps_format_version"] == 2 and f.attrs["t0_ns"].dtype == np.int64


@pytest.mark.slow
def test_build_stores_the_first_entry_time_as_origin(tmp_path: Path) -> None:
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.session import read_session
    from lmaps.formats.timeline_file import write_timeline
    from lmaps.sensing.timeline import Timeline
    from lmaps.workflow.build import BuildOptions, build

    session = tmp_path / "s.h5"
    sample = Path(__file__).parents[2] / "sample_data" / "pivot" / "recording.mcap"
    assert runner.invoke(app, ["ingest", str(sample), "-o", str(session), "--quiet"]).exit_code == 0
    t = read_session(session, streams=("pose",)).require("pose", session).t_ns[::50]
    classes = tmp_path / "c.h5"
    names = ("unknown", "empty", "bone", "dura")
    write_timeline(classes, Timeline(t, np.full(t.size, 1, np.int16), np.ones(t.size, np.float32), names),
                   "fused", Provenance.capture({}))
    build(BuildOptions(session=session, classes=classes, output=tmp_path / "m.h5", tip_offset=(0.0, 0.0, 180.0)))
    from lmaps.formats.map_file import read_timeline

    mf = read_map(tmp_path / "m.h5")
    tl = read_timeline(tmp_path / "m.h5")
    t_ns = np.asarray(tl["t_ns"])
    assert mf.clock == "recording" and mf.t0_ns == int(t_ns[0]) and mf.frame_id != ""
    at = ",".join(repr(float(x)) for x in tl["positions_mm"][3])
    absolute = f"@{t_ns[3] // 10**9}.{t_ns[3] % 10**9:09d}"
    r = runner.invoke(app, ["map", "query", str(tmp_path / "m.h5"), "--at", at, "--time", absolute, "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["time_s"] == float(tl["times_s"][3])


def test_the_cli_refusal_of_an_absolute_time_without_origin_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "old.h5"
    history_map(path, version1=True)
    r: subprocess.CompletedProcess[str] = lmaps_here(
        capsys, monkeypatch, "map", "view", str(path), "--view", "at", "--time", "@5", "-o", str(tmp_path / "v.h5")
    )
    one_error_line(r, 2, "records no time origin")
    assert not (tmp_path / "v.h5").exists()
    assert export_module.MAX_FRAMES >= 3600  # an hour at 1 s fits
