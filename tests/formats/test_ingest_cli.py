"""`lmaps inspect` and `lmaps ingest` through CliRunner, and once as a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.provenance import Provenance, sha256_file
from lmaps.formats.session import read_session
from tests.formats.ros_fixtures import write_basic_mcap

runner = CliRunner()


def test_inspect_table_and_json(tmp_path: Path) -> None:
    src = tmp_path / "rec.mcap"
    write_basic_mcap(src, n=100)
    r = runner.invoke(app, ["inspect", str(src)])
    assert r.exit_code == 0, r.output
    assert "/ft" in r.stdout and "geometry_msgs/msg/WrenchStamped" in r.stdout
    assert "ft_sensor" in r.stdout
    r = runner.invoke(app, ["inspect", str(src), "--json"])
    doc = json.loads(r.stdout)
    counts = {t["topic"]: t["count"] for t in doc["topics"]}
    assert counts == {"/ft": 100, "/tool_pose": 100, "/label": 3}
    assert doc["duration_s"] > 0


def test_ingest_json_summary_and_session_provenance(tmp_path: Path) -> None:
    src = tmp_path / "rec.mcap"
    truth = write_basic_mcap(src, n=100)
    before = sha256_file(src)
    out = tmp_path / "s.h5"
    r = runner.invoke(app, ["ingest", str(src), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert {k: v["count"] for k, v in doc["streams"].items()} == {
        "force": 100, "pose": 100, "labels": 3}
    s = read_session(out)
    np.testing.assert_array_equal(s.force.force, truth["force"])
    import h5py

    with h5py.File(out) as f:
        prov = Provenance.from_attrs(f.attrs)
        assert f["pose/position"].attrs["units"] == "mm"
        assert "m -> mm" in f["pose"].attrs["source"]
    assert prov.inputs == ((str(src), before),)
    assert sha256_file(src) == before  # inputs are never modified


def test_ingest_errors_are_one_line_and_leave_nothing(tmp_path: Path) -> None:
    src = tmp_path / "rec.mcap"
    write_basic_mcap(src, n=20)
    out = tmp_path / "s.h5"
    r = runner.invoke(app, ["ingest", str(src), "-o", str(out), "--force-topic", "/nope"])
    assert r.exit_code == 2
    assert r.stderr.startswith("error: --force-topic /nope") and r.stderr.count("\n") == 1
    assert "Traceback" not in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.mcap"]
    r = runner.invoke(app, ["ingest", str(src), "-o", str(src)])
    assert r.exit_code != 0 and "overwrite an input" in r.stderr


def test_csv_metres_hint_and_columns_option(tmp_path: Path) -> None:
    rows = ["time,X,Y,Z,qx,qy,qz,qw"] + [f"{i / 10},{i * 1e-3},0,0,0,0,0,1" for i in range(20)]
    src = tmp_path / "pose.csv"
    src.write_text("\n".join(rows) + "\n")
    out = tmp_path / "s.h5"
    r = runner.invoke(app, ["ingest", str(src), "-o", str(out), "--columns", "t=time,x=X,y=Y,z=Z"])
    assert r.exit_code == 0, r.output
    assert "--length-unit m" in r.stderr  # positions look like metres
    r = runner.invoke(app, ["ingest", str(src), "-o", str(out), "--columns", "t=time,x=X,y=Y,z=Z",
                            "--length-unit", "m"])
    assert r.exit_code == 0
    np.testing.assert_allclose(read_session(out).pose.position[:, 0], np.arange(20) * 1.0)


@pytest.mark.slow
def test_subprocess_ingest_keeps_stdout_clean(tmp_path: Path) -> None:
    src = tmp_path / "rec.mcap"
    write_basic_mcap(src, n=30)
    exe = Path(sys.executable).with_name("lmaps")
    out = tmp_path / "s.h5"
    p = subprocess.run([str(exe), "ingest", str(src), "-o", str(out), "--json"],
                       capture_output=True, text=True, check=False, timeout=60)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["streams"]["force"]["count"] == 30
    p = subprocess.run([str(exe), "ingest", str(tmp_path / "missing.mcap"), "-o", str(out)],
                       capture_output=True, text=True, check=False, timeout=60)
    assert p.returncode == 3 and p.stdout == ""
    assert p.stderr.strip().startswith("error:") and "missing.mcap" in p.stderr
