"""lmaps navigate skip on a hand-made map whose known-empty regions are slabs built voxel by voxel.

The map (voxel 0.5 mm, 40 x 20 x 10 mm), along x:

- x < 15 mm: only ever seen empty (air), except the pocket y >= 12 mm, never seen (unknown);
- 15 <= x < 25 mm: bone, then milled out (empty): the PTM keeps bone, the TFM says empty;
- x >= 25 mm: bone.

With a 3 mm active diameter a segment is skippable when it stays more than
1.5 + 0.5 * sqrt(3) / 2 = 1.933 mm from every voxel centre that is not known empty
(beyond the grid counts as not empty). The plans below keep every segment either at least
0.8 mm beyond that bound or well inside it, so the expected flags follow from the geometry
alone (the check is a lower bound that may refuse a segment grazing the bound).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from lmaps.formats.map_file import write_map
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.formats.skip_file import read_skip
from lmaps.mapping.grid import Grid
from lmaps.mapping.histories import Histories
from lmaps.mapping.labels import EMPTY, LabelTable
from lmaps.mapping.voxel_map import MapSettings, VoxelMap
from lmaps.types import PoseLog
from tests.cli.test_bad_input_lines import lmaps_here

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

GRID = Grid((0.0, 0.0, 0.0), 0.5, (80, 40, 20))
BONE = LabelTable.default().code("bone")
DIAMETER, FEED, RAPID = 3.0, 2.0, 20.0  # mm, mm/s, mm/s

# y = z = 5 mm; x out along the slabs and back (segment lengths 4, 4, 4, 4, 3, 5, 5, 3 mm)
PLAN_X = [3.0, 7.0, 11.0, 15.0, 19.0, 22.0, 27.0, 22.0, 19.0]
LENGTHS = np.array([4, 4, 4, 4, 3, 5, 5, 3], dtype=float)
# PTM: not empty from the bone centre at x = 15.25 (and the grid's edge at x = -0.25);
# [11, 15] ends 0.25 mm from it. TFM: not empty from x = 25.25; [19, 22] ends 3.25 mm from it.
EXPECT = {
    "ptm": [True, True, False, False, False, False, False, False],
    "tfm": [True, True, True, True, True, False, False, True],
}
RUNS = {"ptm": [[0, 2]], "tfm": [[0, 5], [7, 8]]}
JSON_KEYS = {
    "segments",
    "skippable",
    "length_mm",
    "time_s",
    "runs",
    "points",
    "points_off_grid",
    "view",
    "active_diameter_mm",
    "feed_mm_s",
    "rapid_mm_s",
    "output",
}


def _histories() -> Histories:
    """Runs per voxel: air-only x < 15 (unknown where y >= 12), bone then empty for 15 <= x < 25,
    bone beyond."""
    ix, iy, _ = np.unravel_index(np.arange(GRID.n_voxels), GRID.shape)
    x, y = (ix + 0.5) * 0.5, (iy + 0.5) * 0.5
    air = (x < 15) & (y < 12)
    milled = (x >= 15) & (x < 25)
    bone = x >= 25
    vox, lab, t0, t1 = [], [], [], []
    for sel, label, t in ((air, EMPTY, 0.0), (milled, BONE, 0.0), (bone, BONE, 0.0), (milled, EMPTY, 2.0)):
        v = np.flatnonzero(sel)
        vox.append(v)
        lab.append(np.full(v.size, label, np.uint8))
        t0.append(np.full(v.size, t))
        t1.append(np.full(v.size, t + 1.0))
    voxel = np.concatenate(vox)
    order = np.lexsort((np.concatenate(t0), voxel))  # by voxel, then time
    return Histories(
        voxel[order],
        np.concatenate(lab)[order],
        np.concatenate(t0)[order],
        np.concatenate(t1)[order],
        np.ones(voxel.size, np.uint32),
        GRID.n_voxels,
    )


@pytest.fixture(scope="module")
def a_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("skipmap") / "map.h5"
    m = VoxelMap.from_histories(GRID, LabelTable.default(), MapSettings(), _histories())
    write_map(path, m, Provenance.capture({}, command_line="test"))
    return path


def write_plan(path: Path, xs: list[float], y: float = 5.0, z: float = 5.0, header: str = "x,y,z") -> Path:
    lines = [f"# a milling plan, mm\n{header}"] + [f"{x:g},{y:g},{z:g}  # point {i}" for i, x in enumerate(xs)]
    path.write_text("\n".join(lines) + "\n")
    return path


def skip_json(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, plan: Path, a_map: Path, out: Path, *extra: str
) -> dict[str, object]:
    argv = ["navigate", "skip", str(plan), "--map", str(a_map), "-o", str(out), "--json"]
    r = lmaps_here(
        capsys,
        monkeypatch,
        *argv,
        "--active-diameter",
        str(DIAMETER),
        "--feed",
        str(FEED),
        "--rapid",
        str(RAPID),
        *extra,
    )
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    result: dict[str, object] = json.loads(r.stdout)
    return result


@pytest.mark.parametrize("view", ["ptm", "tfm"])
def test_the_segments_in_known_empty_voxels_are_skipped_with_the_time_saved(
    a_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, view: str
) -> None:
    plan = write_plan(tmp_path / "plan.csv", PLAN_X)
    out = skip_json(capsys, monkeypatch, plan, a_map, tmp_path / "skip.h5", "--view", view)
    flags = np.array(EXPECT[view])
    skipped, milled = float(LENGTHS[flags].sum()), float(LENGTHS[~flags].sum())
    assert set(out) == JSON_KEYS
    assert out["segments"] == 8 and out["points"] == 9 and out["points_off_grid"] == 0
    assert out["skippable"] == int(flags.sum()) and out["runs"] == len(RUNS[view])
    assert out["view"] == view and out["output"] == str(tmp_path / "skip.h5")
    assert out["active_diameter_mm"] == DIAMETER and out["feed_mm_s"] == FEED and out["rapid_mm_s"] == RAPID
    assert out["length_mm"] == pytest.approx({"milled": milled, "skipped": skipped})
    # by hand: ptm skips 8 of 32 mm, tfm 22 of 32 mm; saved = length / feed - length / rapid
    assert skipped == {"ptm": 8.0, "tfm": 22.0}[view]
    assert out["time_s"] == pytest.approx(
        {
            "milling": 32 / FEED,
            "with_skipping": milled / FEED + skipped / RAPID,
            "saved": skipped / FEED - skipped / RAPID,
        }
    )
    assert out["time_s"]["saved"] == pytest.approx({"ptm": 3.6, "tfm": 9.9}[view])  # type: ignore[index]

    # the file, read by h5py alone
    with h5py.File(tmp_path / "skip.h5", "r") as f:
        assert f.attrs["lmaps_format"] == "skip" and int(f.attrs["lmaps_format_version"]) == 1
        seg = f["segments"]
        assert seg["skippable"].dtype == np.bool_
        assert seg["skippable"][()].tolist() == EXPECT[view]
        np.testing.assert_allclose(seg["length_mm"][()], LENGTHS)
        pts = np.array([[x, 5.0, 5.0] for x in PLAN_X])
        np.testing.assert_array_equal(seg["start_mm"][()], pts[:-1])
        np.testing.assert_array_equal(seg["end_mm"][()], pts[1:])
        runs = np.stack([f["runs/first"][()], f["runs/stop"][()]], axis=1)
        assert runs.tolist() == RUNS[view]
        assert int(f.attrs["segments"]) == 8 and int(f.attrs["skippable_segments"]) == int(flags.sum())
        assert float(f.attrs["skipped_length_mm"]) == pytest.approx(skipped)
        assert float(f.attrs["milled_length_mm"]) == pytest.approx(milled)
        assert float(f.attrs["milling_time_s"]) == pytest.approx(16.0)
        assert float(f.attrs["time_saved_s"]) == pytest.approx(skipped * (1 / FEED - 1 / RAPID))
        assert float(f.attrs["time_with_skipping_s"]) == pytest.approx(milled / FEED + skipped / RAPID)
        assert (float(f.attrs["feed_mm_s"]), float(f.attrs["rapid_mm_s"])) == (FEED, RAPID)
        assert float(f.attrs["active_diameter_mm"]) == DIAMETER
        view_attr = f.attrs["view"]
        assert (view_attr.decode() if isinstance(view_attr, bytes) else view_attr) == view
        summary = json.loads(f.attrs["summary"])
    assert summary == {k: v for k, v in out.items() if k != "output"}
    # and through our reader
    s, summary2, prov = read_skip(tmp_path / "skip.h5")
    assert s.skippable.tolist() == EXPECT[view] and s.runs.tolist() == RUNS[view] and summary2 == summary
    assert prov.parameters["view"] == view and prov.parameters["path_source"] == "csv"


def test_ptm_never_skips_a_voxel_once_bone_tfm_does(
    a_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = write_plan(tmp_path / "milled.csv", [17.0, 19.0, 21.0, 23.0])  # inside the milled slab only
    ptm = skip_json(capsys, monkeypatch, plan, a_map, tmp_path / "p.h5")  # the default view
    tfm = skip_json(capsys, monkeypatch, plan, a_map, tmp_path / "t.h5", "--view", "tfm")
    assert ptm["view"] == "ptm" and ptm["skippable"] == 0 and ptm["time_s"]["saved"] == 0.0  # type: ignore[index]
    assert tfm["skippable"] == 3 and tfm["time_s"]["saved"] == pytest.approx(6 * (1 / FEED - 1 / RAPID))  # type: ignore[index]


def test_unknown_is_not_empty(
    a_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # in the air slab: at y = 8 mm 4.25 mm from the unknown pocket (y >= 12 mm), at y = 11 mm 1.25 mm,
    # at y = 15 mm inside it
    got = {}
    for y in (8.0, 11.0, 15.0):
        plan = write_plan(tmp_path / f"y{y:g}.csv", [3.0, 7.0, 11.0], y=y)
        got[y] = skip_json(capsys, monkeypatch, plan, a_map, tmp_path / f"y{y:g}.h5", "--view", "tfm")["skippable"]
    assert got == {8.0: 2, 11.0: 0, 15.0: 0}


def test_a_t_column_and_no_header_give_the_same_segments(
    a_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    rows = "\n".join(f"{0.5 * i:g}, {x:g}, 5, 5" for i, x in enumerate(PLAN_X))
    (tmp_path / "t.csv").write_text("T,X,Y,Z\n" + rows + "\n")
    (tmp_path / "bare.csv").write_text("\n".join(f"{x:g},5,5" for x in PLAN_X) + "\n\n")
    for name in ("t.csv", "bare.csv"):
        out = skip_json(capsys, monkeypatch, tmp_path / name, a_map, tmp_path / f"{name}.h5", "--view", "tfm")
        assert out["skippable"] == sum(EXPECT["tfm"]) and out["segments"] == 8


def test_points_beyond_the_grid_are_never_skipped_however_far(
    a_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    far = 1e7  # mm: sampling this segment at the grid's resolution would take gigabytes
    plan = write_plan(tmp_path / "far.csv", [3.0, 7.0, far, 7.0, 3.0])
    out = skip_json(capsys, monkeypatch, plan, a_map, tmp_path / "far.h5", "--view", "tfm")
    assert out["points_off_grid"] == 1 and out["skippable"] == 2 and out["runs"] == 2
    s, _, _ = read_skip(tmp_path / "far.h5")
    assert s.skippable.tolist() == [True, False, False, True]
    assert out["length_mm"] == pytest.approx({"milled": 2 * (far - 7), "skipped": 8.0})  # type: ignore[arg-type]


def test_the_text_summary_is_one_line(
    a_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = write_plan(tmp_path / "plan.csv", PLAN_X)
    out = tmp_path / "skip.h5"
    r = lmaps_here(
        capsys, monkeypatch, "navigate", "skip", str(plan), "--map", str(a_map), "-o", str(out), "--view", "tfm",
        "--active-diameter", "3", "--feed", "2", "--rapid", "20",
    )  # fmt: skip
    assert r.returncode == 0 and r.stderr == ""
    assert r.stdout.count("\n") == 1 and r.stdout.startswith(
        f"{out}: 6 of 8 segments skippable in 2 runs, 22.0 of 32.0"
    )
    assert "9.9 s saved" in r.stdout


def _session(path: Path, frame_id: str = "base") -> Path:
    """Flange poses 0.5 s apart (sparser than any interpolation gap), turned 180 degrees about x:
    the tip offset (0, 0, 2) mm points down, the flange 2 mm above the plan's tips."""
    n = len(PLAN_X)
    t = (np.arange(n) * 5e8).astype(np.int64) + 10**15
    pos = np.array([[x, 5.0, 7.0] for x in PLAN_X])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    write_session(path, Session(pose=PoseLog(t, pos, quat, frame_id=frame_id)), Provenance.capture({}))
    return path


def test_a_session_as_the_plan(
    a_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    s = _session(tmp_path / "s.h5")
    out = skip_json(capsys, monkeypatch, s, a_map, tmp_path / "s_skip.h5", "--view", "tfm", "--tip-offset", "0,0,2")
    assert out["segments"] == 8 and out["points"] == 9
    _, _, prov = read_skip(tmp_path / "s_skip.h5")
    assert prov.parameters["path_source"] == "session" and prov.parameters["tip_offset_mm"] == [0.0, 0.0, 2.0]
    with h5py.File(tmp_path / "s_skip.h5", "r") as f:
        assert f["segments/skippable"][()].tolist() == EXPECT["tfm"]
        np.testing.assert_allclose(f["segments/start_mm"][()][:, 2], 5.0)  # the tips, not the flange
    assert out["time_s"]["saved"] == pytest.approx(9.9)  # type: ignore[index]


PLAN_ERRORS = [
    ("nonnum.csv", "x,y,z\n1,2,abc\n3,4,5\n", 2, "line 2: 'abc' is not a number"),
    ("ragged.csv", "1,2,3\n1,2\n", 2, "line 2 has 2 cells"),
    ("nan.csv", "1,2,3\nnan,2,3\n", 2, "line 2"),
    ("inf.csv", "1,2,3\n2,inf,3\n", 2, "NaN or inf"),
    ("back.csv", "t,x,y,z\n0,1,2,3\n2,1,2,3\n1,1,2,3\n", 2, "line 4: t = 1.0 s goes back"),
    ("one.csv", "x,y,z\n1,2,3\n", 2, "1 point"),
    ("empty.csv", "", 2, "0 points"),
    ("header.csv", "a,b,c\n1,2,3\n2,3,4\n", 2, "header 'a,b,c'"),
    ("two.csv", "x,y\n1,2\n3,4\n", 2, "line 1 has 2 cells"),
    ("huge.csv", "1,2,3\n1e200,2,3\n", 2, "too long"),
]


@pytest.mark.parametrize(("name", "text", "code", "message"), PLAN_ERRORS, ids=[e[0] for e in PLAN_ERRORS])
def test_a_bad_csv_plan_is_one_line_naming_the_file(
    a_map: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    name: str,
    text: str,
    code: int,
    message: str,
) -> None:
    (tmp_path / name).write_text(text)
    refused(
        capsys,
        monkeypatch,
        tmp_path,
        [str(tmp_path / name), "--map", str(a_map)],
        code,
        [str(tmp_path / name), message],
    )


def refused(
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
    args: list[str],
    code: int,
    texts: list[str],
    out: Path | None = None,
) -> None:
    out = out or tmp_path / "out.h5"
    before = sorted(p.name for p in tmp_path.iterdir())
    r = lmaps_here(capsys, monkeypatch, "navigate", "skip", *args, "-o", str(out))
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == code, r.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert all(t in lines[0] for t in texts), lines[0]
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no temp file left


def test_bad_plans_options_and_outputs_are_refused(
    a_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = str(write_plan(tmp_path / "plan.csv", PLAN_X))
    m = str(a_map)
    (tmp_path / "bin.csv").write_bytes(b"\x89HDF\r\n\x1a\n\x00\x00\xff\xfe\x80")
    (tmp_path / "nul.csv").write_bytes(b"1,2,3\n\x00\x00\n")
    session = str(_session(tmp_path / "s.h5"))
    tracker = str(_session(tmp_path / "tracker.h5", frame_id="tracker"))
    cases: list[tuple[list[str], int, list[str]]] = [
        ([str(tmp_path / "bin.csv"), "--map", m], 3, ["bin.csv", "not a text CSV"]),
        ([str(tmp_path / "nul.csv"), "--map", m], 3, ["nul.csv", "not a text CSV"]),
        ([str(tmp_path / "missing.csv"), "--map", m], 3, ["missing.csv", "no such file"]),
        ([str(tmp_path), "--map", m], 3, [str(tmp_path), "folder"]),
        ([m, "--map", m], 3, [m, "not an lmaps 'map' file"]),
        ([plan, "--map", str(tmp_path / "missing.h5")], 3, ["missing.h5", "no such file"]),
        ([plan, "--map", plan], 3, [plan, "not a readable HDF5"]),
        ([plan, "--map", session], 3, [session, "expected an lmaps 'map' file"]),
        ([plan, "--map", m, "--rapid", "5", "--feed", "10"], 2, ["--rapid", "slower than --feed"]),
        ([plan, "--map", m, "--feed", "0"], 2, ["--feed"]),
        ([plan, "--map", m, "--feed", "nan"], 2, ["--feed"]),
        ([plan, "--map", m, "--active-diameter", "-1"], 2, ["--active-diameter"]),
        ([plan, "--map", m, "--view", "first"], 2, ["--view", "ptm, tfm"]),
        ([plan, "--map", m, "--tip-offset", "0,0,1"], 2, [plan, "--tool and --tip-offset apply to a session"]),
        ([plan, "--map", m, "--tool", m], 2, [plan, "--tool and --tip-offset apply to a session"]),
        ([session, "--map", m], 2, [session, "needs --tool"]),
        ([session, "--map", m, "--tip-offset", "0,0"], 2, ["--tip-offset", "3 comma-separated"]),
        ([session, "--map", m, "--tool", m], 3, [m, "expected an lmaps 'tool' file"]),
        ([tracker, "--map", m, "--tip-offset", "0,0,2"], 2, [tracker, "'tracker'", "'base'", "map's frame"]),
    ]
    for args, code, texts in cases:
        refused(capsys, monkeypatch, tmp_path, args, code, texts)
    # the output is one of the inputs: refused before any work, the input untouched
    digest = hashlib.sha256(a_map.read_bytes()).hexdigest()
    refused(capsys, monkeypatch, tmp_path, [plan, "--map", m], 3, [m, "overwrite an input"], out=a_map)
    refused(capsys, monkeypatch, tmp_path, [plan, "--map", m], 3, [plan, "overwrite an input"], out=Path(plan))
    assert hashlib.sha256(a_map.read_bytes()).hexdigest() == digest
    assert (tmp_path / "plan.csv").read_text().startswith("# a milling plan")


def test_the_installed_entry_point_gives_one_line(a_map: Path, tmp_path: Path) -> None:
    (tmp_path / "ragged.csv").write_text("1,2,3\n4,5\n")
    code = "import sys; from lmaps.cli.main import run; sys.argv = ['lmaps', *sys.argv[1:]]; run()"
    argv = ["navigate", "skip", str(tmp_path / "ragged.csv"), "--map", str(a_map), "-o", str(tmp_path / "o.h5")]
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"error: {tmp_path / 'ragged.csv'}: line 2 has 2 cells, the first line 3"]
    assert not (tmp_path / "o.h5").exists()


def test_the_active_diameter_defaults_to_the_maps_own(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from lmaps.mapping.shapes import ShapeSpec

    path = tmp_path / "map3.h5"
    settings = MapSettings(shapes=ShapeSpec(tool_diameter_mm=2.0, active_diameter_mm=DIAMETER))
    write_map(path, VoxelMap.from_histories(GRID, LabelTable.default(), settings, _histories()), Provenance.capture({}))
    plan = write_plan(tmp_path / "plan.csv", PLAN_X)
    argv = ["navigate", "skip", str(plan), "--map", str(path), "-o", str(tmp_path / "s.h5"), "--json"]
    r = lmaps_here(capsys, monkeypatch, *argv, "--feed", str(FEED), "--rapid", str(RAPID))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    # the same skippable segments as with --active-diameter 3 on the hand-built slabs
    assert out["active_diameter_mm"] == DIAMETER and out["skippable"] == sum(EXPECT["ptm"])
