"""navigate replay on a hand-made recording whose path descends through bone into dura."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.decisions_file import read_decisions
from lmaps.formats.map_file import write_volume
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.formats.timeline_file import write_timeline
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.navigation import PowerState, Reason
from lmaps.sensing.timeline import Timeline
from lmaps.types import PoseLog

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()
SPEED = 5.0  # mm/s, straight down -z
DURA_TOP = 3.0  # mm: bone above, dura from 1 to 3 mm
RATE = 250


def _recording(tmp: Path, feel_dura: bool = True) -> tuple[Path, Path]:
    n = int(2.0 * RATE) + 1  # z from 12 to 2 mm in 2 s
    t = (np.arange(n) * (1e9 / RATE)).astype(np.int64) + 10**12
    pos = np.zeros((n, 3))
    pos[:, 2] = 12.0 - SPEED * (t - t[0]) * 1e-9
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    prov = Provenance.capture({}, command_line="test")
    write_session(tmp / "s.h5", Session(pose=PoseLog(t, pos, quat)), prov)
    # the sensor says bone until the tool's sphere (radius 2.25 mm) reaches the dura, then dura
    tt = t[::5]
    z = 12.0 - SPEED * (tt - t[0]) * 1e-9
    names = ("unknown", "empty", "bone", "dura")
    codes = np.where((z - 2.25 <= DURA_TOP) & feel_dura, 3, 2).astype(np.int16)
    write_timeline(tmp / "c.h5", Timeline(tt, codes, np.full(tt.size, np.nan, np.float32), names), "fused", prov)
    return tmp / "s.h5", tmp / "c.h5"


def _replay(tmp: Path, plan: str, *extra: str, feel_dura: bool = True) -> dict[str, object]:
    s, c = _recording(tmp, feel_dura)
    argv = [
        "navigate",
        "replay",
        str(s),
        "--classes",
        str(c),
        "--plan",
        plan,
        "--tip-offset",
        "0,0,0",
        "-o",
        str(tmp / "d.h5"),
        "--voxel",
        "0.5",
        "--json",
        "--quiet",
        *extra,
    ]
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    out: dict[str, object] = json.loads(r.stdout)
    return out


def test_box_plan_the_map_learns_the_dura_only_by_touching_it(tmp_path: Path) -> None:
    out = _replay(tmp_path, "box:-8,-8,-2,8,8,16")
    assert set(out) >= {
        "states_s",
        "cutoffs",
        "min_risk_distance_mm",
        "risk_entries",
        "risk_entries_prevented",
        "decision_ms",
    }
    assert set(out["states_s"]) == {"FULL", "REDUCED", "OFF"}  # type: ignore[arg-type]
    # the dura is met once, and the map knew nothing of it before: not prevented; then OFF
    assert out["risk_entries"] == 1 and out["risk_entries_prevented"] == 0
    d, summary = read_decisions(tmp_path / "d.h5")
    assert summary["cutoffs"] == out["cutoffs"]
    first_dura = int(np.flatnonzero(np.isfinite(d.risk_clearance_mm))[0])
    assert np.all(d.state[first_dura + 1 :] == PowerState.OFF)
    # the sensor's active shape (5.5 mm) reaches beyond the tool (4.5 mm) and its 20 ms sweep:
    # the ground ahead is known as the tool descends, so power stays FULL until the dura
    z = d.tip_mm[:, 2]
    assert np.all(d.state[(z > 9) & (z < 11)] == PowerState.FULL)


def test_box_plan_looking_further_ahead_than_the_map_knows_reduces(tmp_path: Path) -> None:
    _replay(tmp_path, "box:-8,-8,-2,8,8,16", "--latency-ms", "400")  # 2 mm ahead
    d, _ = read_decisions(tmp_path / "d.h5")
    z = d.tip_mm[:, 2]
    descent = (z > 8) & (z < 11)
    assert np.all(d.state[descent] == PowerState.REDUCED)


def test_volume_plan_with_the_dura_stops_the_tool_at_margin_plus_lookahead(tmp_path: Path) -> None:
    grid = Grid((-8.0, -8.0, -2.0), 0.5, (32, 32, 36))  # z -2 .. 16 mm
    table = LabelTable.default()
    zc = grid.all_centres()[:, 2].reshape(grid.shape)
    vol = np.full(grid.shape, table.code("empty"), np.uint8)
    vol[zc < 10.0] = table.code("bone")
    vol[(zc >= 1.0) & (zc < DURA_TOP)] = table.code("dura")
    write_volume(tmp_path / "plan.h5", grid, table, {"initial": vol}, Provenance.capture({}, command_line="test"))
    # the sensor never feels the dura here: the plan's dura is the only risk
    out = _replay(tmp_path, str(tmp_path / "plan.h5"), "--working", "bone,empty", "--dwell", "0", feel_dura=False)
    assert out["risk_entries"] == 1 and out["risk_entries_prevented"] == 1
    d, _ = read_decisions(tmp_path / "d.h5")
    # the nearest dura centres lie at z = 2.75 mm, 0.25 mm off the path along x and y: OFF once
    # the distance from the sweep's end to them is at most safety + r
    z = d.tip_mm[:, 2]
    lateral2 = 2 * 0.25**2
    at = 2.75 + np.sqrt((2.0 + 2.25) ** 2 - lateral2) + SPEED * 0.02
    off = d.state == PowerState.OFF
    assert np.all(off[z <= at - 1e-9]) and not np.any(off[z > at + 1e-9])
    # the entry: the first pose whose tool sphere holds such a centre, and OFF before it
    entry = 2.75 + np.sqrt(2.25**2 - lateral2)
    assert z[d.entry_pose[0]] <= entry < z[d.entry_pose[0] - 1] and d.entry_prevented.all()


def test_entries_count_the_dura_the_map_attributes_ahead_of_the_tool(tmp_path: Path) -> None:
    # with the sensor feeling the dura, the map labels its active shape ahead (Opt 1) as dura
    # from the first dura reading (tip at 5.25 mm): the tool sphere reaches those voxels
    # before the plan's margin (OFF from 7.1 mm) can stop it, so the entry is not prevented
    grid = Grid((-8.0, -8.0, -2.0), 0.5, (32, 32, 36))
    table = LabelTable.default()
    zc = grid.all_centres()[:, 2].reshape(grid.shape)
    vol = np.where(zc < 10.0, table.code("bone"), table.code("empty")).astype(np.uint8)
    vol[(zc >= 1.0) & (zc < DURA_TOP)] = table.code("dura")
    write_volume(tmp_path / "plan.h5", grid, table, {"initial": vol}, Provenance.capture({}, command_line="test"))
    out = _replay(tmp_path, str(tmp_path / "plan.h5"), "--working", "bone,empty")
    assert out["risk_entries"] == 1 and out["risk_entries_prevented"] == 0


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (("--latency-ms", "-1"), "latency"),
        (("--latency-ms", "1e12"), "at most 10000 ms"),  # swept segments without end: it hung
        (("--safety", "-1"), "safety"),
        (("--safety", "9", "--warning", "9"), "margin"),
    ],
)
def test_bad_values_one_line_exit_2(tmp_path: Path, extra: tuple[str, ...], words: str) -> None:
    s, c = _recording(tmp_path)
    argv = [
        "navigate",
        "replay",
        str(s),
        "--classes",
        str(c),
        "--plan",
        "box:-1,-1,0,1,1,14",
        "--tip-offset",
        "0,0,0",
        "-o",
        str(tmp_path / "d.h5"),
        "--voxel",
        "0.5",
        "--grid-margin",
        "3",
        *extra,
    ]
    r = runner.invoke(app, argv)
    assert r.exit_code == 2, r.output
    assert words in r.output and "Traceback" not in r.output
    assert not (tmp_path / "d.h5").exists()


def test_poses_outside_the_plans_grid_are_refused(tmp_path: Path) -> None:
    s, c = _recording(tmp_path)
    argv = [
        "navigate",
        "replay",
        str(s),
        "--classes",
        str(c),
        "--plan",
        "box:-1,-1,5,1,1,8",
        "--tip-offset",
        "0,0,0",
        "-o",
        str(tmp_path / "d.h5"),
        "--grid-margin",
        "1",
    ]
    r = runner.invoke(app, argv)
    assert r.exit_code == 2 and "outside the plan's grid" in r.output
    assert not (tmp_path / "d.h5").exists()


def test_outside_off_decides_the_approach_off(tmp_path: Path) -> None:
    out = _replay(tmp_path, "box:-6,-6,-1,6,6,9", "--grid-margin", "1", "--outside-off")
    d, _ = read_decisions(tmp_path / "d.h5")
    z = d.tip_mm[:, 2]
    beyond = z >= 10.0  # the grid ends at 9 + 1 mm
    assert beyond.any() and np.all(d.state[beyond] == PowerState.OFF)
    assert np.all(d.reason[beyond] == Reason.OUTSIDE)
    assert out["poses"] == z.size
