"""The ingest and inspect steps called from Python: several inputs of one recording, per-file
CSV conventions, refusals, and the equivalence of ``options.to_argv()`` with the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import soundfile as sf
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import FormatError, InputError
from lmaps.formats.csv_conventions import CsvConventions, CsvFile
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import read_session
from lmaps.workflow.ingest import IngestOptions, InspectOptions, ingest, inspect
from tests.formats.ros_fixtures import write_basic_mcap

runner = CliRunner()
T0_MS = 1_700_000_000_000


def kuka_csv(path: Path, n: int = 50, seed: int = 0) -> tuple[np.ndarray, Rotation, np.ndarray]:
    rng = np.random.default_rng(seed)
    p_m = rng.uniform(-0.5, 0.5, (n, 3))
    rot = Rotation.random(n, random_state=seed)
    abc = rot.as_euler("ZYX", degrees=True)
    t_ms = T0_MS + np.arange(n) * 12
    rows = [";".join([str(int(t)), *(repr(float(v)) for v in (*p, *a))])
            for t, p, a in zip(t_ms, p_m, abc, strict=True)]
    path.write_text("timestamp;X;Y;Z;A;B;C\n" + "\n".join(rows) + "\n")
    return p_m, rot, t_ms * 1_000_000


KUKA = CsvConventions(columns=(("t", "timestamp"), ("x", "X"), ("y", "Y"), ("z", "Z"), ("a", "A"), ("b", "B"),
                               ("c", "C")), time_unit="ms", length_unit="m")


def test_ingest_mcap_csv_and_wav_of_one_recording(tmp_path: Path) -> None:
    """Force from MCAP, pose from a KUKA CSV with its own conventions, audio from WAV."""
    mcap = tmp_path / "rec.mcap"
    truth = write_basic_mcap(mcap, n=80)
    kuka = tmp_path / "kuka.csv"
    p_m, rot, t_ns = kuka_csv(kuka)
    wav = tmp_path / "mic.wav"
    sf.write(wav, np.zeros(4000), 8000, subtype="PCM_16")
    options = IngestOptions(inputs=(mcap, kuka, wav), output=tmp_path / "s.h5", pose_topic=str(kuka),
                            start_ns=int(t_ns[0]), csv_files=(CsvFile(kuka, KUKA),))
    result = ingest(options)
    assert result.output == tmp_path / "s.h5" and result.output.is_file()
    assert {k: v.count for k, v in result.streams.items()} == {"force": 80, "pose": 50, "audio": 4000, "labels": 3}
    s = read_session(result.output)
    np.testing.assert_array_equal(s.force.force, truth["force"])
    np.testing.assert_array_equal(s.pose.t_ns, t_ns)
    np.testing.assert_allclose(s.pose.position, p_m * 1000, atol=1e-9)
    assert (Rotation.from_quat(s.pose.orientation) * rot.inv()).magnitude().max() < 1e-6
    assert s.audio is not None and s.audio.t0_ns == t_ns[0]
    assert result.session.pose is not None and result.chosen["pose"].startswith(str(kuka))
    with h5py.File(result.output) as f:
        prov = Provenance.from_attrs(f.attrs)
    assert prov.command_line == options.command_line()
    assert "--csv-file" in prov.command_line and "time-unit=ms" in prov.command_line
    assert [p for p, _ in prov.inputs] == [str(mcap), str(kuka), str(wav)]
    # the command line the provenance records gives the same session
    out2 = tmp_path / "cli.h5"
    argv = IngestOptions(**{**options.__dict__, "output": out2}).to_argv()
    r = runner.invoke(app, [*argv[1:], "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert isinstance(doc.pop("peak_rss_mb"), float)  # ingest reports its memory
    assert doc == {**result.to_json(), "output": str(out2)}
    s2 = read_session(out2)
    np.testing.assert_array_equal(s2.pose.orientation, s.pose.orientation)
    np.testing.assert_array_equal(s2.force.t_ns, s.force.t_ns)


def test_csv_options_apply_to_every_csv_without_an_entry(tmp_path: Path) -> None:
    ft = tmp_path / "ft.csv"
    ft.write_text("stamp,fx,fy,fz\n" + "".join(f"{T0_MS + 10 * i},{i},0,0\n" for i in range(30)))
    kuka = tmp_path / "kuka.csv"
    kuka_csv(kuka)
    options = IngestOptions(inputs=(ft, kuka), output=tmp_path / "s.h5", columns=(("t", "stamp"),), time_unit="ms",
                            csv_files=(CsvFile(kuka, KUKA),))
    r = ingest(options)
    assert r.streams["force"].count == 30 and r.streams["pose"].count == 50
    assert "time t (ms)" in r.streams["force"].source and "KUKA A B C in deg" in r.streams["pose"].source
    assert r.to_json()["warnings"] == [f"{ft}: no torque columns (tx, ty, tz); torque set to zero"]
    argv = options.to_argv()
    assert argv[:3] == ("lmaps", "ingest", str(ft))
    assert argv[argv.index("--columns"):][:2] == ("--columns", "t=stamp")


def test_ingest_refusals_write_nothing(tmp_path: Path) -> None:
    kuka = tmp_path / "kuka.csv"
    kuka_csv(kuka)
    out = tmp_path / "s.h5"
    no_orientation = CsvConventions(columns=(("t", "timestamp"), ("x", "X"), ("y", "Y"), ("z", "Z")),
                                    time_unit="ms")
    with pytest.raises(InputError, match=r"kuka\.csv: pose columns x, y, z have no orientation"):
        ingest(IngestOptions(inputs=(kuka,), output=out, csv_files=(CsvFile(kuka, no_orientation),)))
    with pytest.raises(InputError, match=r"line 2 has time '1700000000000', which read as seconds .*--time-unit ms"):
        ingest(IngestOptions(inputs=(kuka,), output=out,
                             csv_files=(CsvFile(kuka, CsvConventions(columns=KUKA.columns, length_unit="m")),)))
    with pytest.raises(InputError, match=r"--csv-file .*other\.csv: not one of the inputs"):
        ingest(IngestOptions(inputs=(kuka,), output=out, csv_files=(CsvFile(tmp_path / "other.csv", KUKA),)))
    with pytest.raises(InputError, match="--orientation: expected one of"):
        ingest(IngestOptions(inputs=(kuka,), output=out, orientation="euler-xyz"))
    with pytest.raises(InputError, match="overwrite an input"):
        ingest(IngestOptions(inputs=(kuka,), output=kuka))
    with pytest.raises(InputError, match="--rate must be a positive"):
        ingest(IngestOptions(inputs=(kuka,), output=out, rate=0.0))
    with pytest.raises(FormatError, match="no such file"):
        ingest(IngestOptions(inputs=(tmp_path / "absent.csv",), output=out))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kuka.csv"]


def test_inspect_step_matches_cli_json(tmp_path: Path) -> None:
    kuka = tmp_path / "kuka.csv"
    _, _, t_ns = kuka_csv(kuka)
    options = InspectOptions(file=kuka, columns=KUKA.columns, time_unit="ms", length_unit="m")
    result = inspect(options)
    assert result.format == "csv" and [t.kind for t in result.topics] == ["pose"]
    assert result.start_ns == t_ns[0] and result.end_ns == t_ns[-1]
    assert result.topics[0].rate_hz is not None and abs(result.topics[0].rate_hz[1] - 1000 / 12) < 1e-9
    r = runner.invoke(app, [*options.to_argv()[1:], "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert isinstance(doc.pop("peak_rss_mb"), float)  # inspect reports its memory
    assert doc == json.loads(json.dumps(result.to_json()))
    mcap = tmp_path / "rec.mcap"
    write_basic_mcap(mcap, n=40)
    doc = inspect(InspectOptions(file=mcap)).to_json()
    assert list(doc) == ["path", "format", "topics", "problems", "start_ns", "end_ns", "duration_s"]
    assert {t["topic"]: t["count"] for t in doc["topics"]} == {"/ft": 40, "/tool_pose": 40, "/label": 3}


def test_to_argv_spells_tf_columns_and_flags(tmp_path: Path) -> None:
    o = IngestOptions(inputs=(Path("a.mcap"), Path("b.csv")), output=Path("s.h5"), tf=("base", "tool0"),
                      columns=(("x", "#9"), ("t", "time")), skip=("audio",), sort_time=True, rate=100.0,
                      start_ns=5)
    assert o.to_argv() == ("lmaps", "ingest", "a.mcap", "b.csv", "--rate", "100.0", "-o", "s.h5", "--skip", "audio",
                           "--start", "5", "--sort-time", "--columns", "x=#9,t=time", "--tf", "base:tool0")
    assert IngestOptions(inputs=(Path("a.mcap"),), output=Path("s.h5")).to_argv() == (
        "lmaps", "ingest", "a.mcap", "-o", "s.h5")


def test_options_from_a_manifest_table_keep_their_types() -> None:
    o = IngestOptions(inputs=["a.mcap", "k.csv"], output="s.h5", columns={"t": "timestamp"},  # type: ignore[arg-type]
                      tf=["base", "tool0"], skip=["audio"], csv_files=["k.csv;time-unit=ms"])  # type: ignore[arg-type]
    assert o.inputs == (Path("a.mcap"), Path("k.csv")) and o.output == Path("s.h5")
    assert o.columns == (("t", "timestamp"),) and o.tf == ("base", "tool0") and o.skip == ("audio",)
    assert o.csv_files == (CsvFile(Path("k.csv"), CsvConventions(time_unit="ms")),)
