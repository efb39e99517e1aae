"""The main job on recordings as users have them: no truth.h5 anywhere (MCAP + FLAC folders
without a manifest; vendor CSV logs + WAV with a manifest), a manifest with errors, and the
shipped sample data giving the same summary as before the workflow layer."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import soundfile as sf
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.map_file import read_map
from lmaps.formats.session import read_session
from lmaps.formats.truth_file import read_truth
from lmaps.workflow import IngestOptions, PipelineOptions, ingest, run_pipeline

pytestmark = pytest.mark.slow  # whole pipelines: several seconds each

SAMPLES = Path(__file__).resolve().parents[2] / "sample_data"
runner = CliRunner()


def _no_truth_copy(dest: Path) -> Path:
    for folder in ("pivot", "compliance", "milling-raster", "milling-brownian"):
        (dest / folder).mkdir(parents=True)
        for f in (SAMPLES / folder).iterdir():
            if f.name != "truth.h5":
                shutil.copy(f, dest / folder / f.name)
    return dest


def test_mcap_and_flac_without_truth_or_manifest(tmp_path: Path) -> None:
    folder = _no_truth_copy(tmp_path / "study")
    out = tmp_path / "out"
    r = runner.invoke(app, ["pipeline", str(folder), "-o", str(out), "--quiet", "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert {"report.html", "report.md", "map.h5", "tool.h5", "compliance.h5"} <= {p.name for p in out.iterdir()}
    assert summary["recordings"]["pivot"] == {"role": "pivot", "role_from": "folder name"}
    assert summary["recordings"]["compliance"]["role"] == "compliance"
    # The calibration is checked against the truth the pipeline never saw.
    true_tip = read_truth(SAMPLES / "pivot" / "truth.h5").tip_offset_mm
    assert np.linalg.norm(np.asarray(summary["tip_offset_mm"]) - true_tip) < 0.05
    for name in ("milling-raster", "milling-brownian"):
        s = summary["sessions"][name]
        assert s["scored_against"] is None and "ptm" not in s and s["not_evaluated"]
        assert s["trained_on"] == [n for n in ("milling-brownian", "milling-raster") if n != name]
        assert s["voxels_known"] > 1000
        # no truth anywhere: no removal law to fit, said rather than guessed
        assert s["removal"] == {"skipped": "no other milling recording has a truth to fit the removal law on"}
        assert not (out / name / "map-removal.h5").exists()
    page = (out / "report.html").read_text()
    assert "Not scored: this recording has no ground truth" in page and "No recording has a ground truth" in page
    assert "No removal view (the PTM with the cut bone the force does not account for emptied): no other" in page
    # The main map is the raster one, built on an automatic 0.5 mm grid.
    m = read_map(out / "map.h5").map
    assert m.grid.voxel_mm == 0.5
    assert m.histories().equals(read_map(out / "milling-raster" / "map.h5").map.histories())


def test_a_recording_without_truth_gets_the_removal_law_of_one_with_it(tmp_path: Path) -> None:
    # a phantom with its initial environment known (milling-brownian, truth.h5) beside a
    # recording without one: the law is fitted on the phantom and views the other's map
    from lmaps.formats.map_file import read_volumes
    from lmaps.formats.removal_file import read_removal_law
    from lmaps.mapping.views import project

    folder = _no_truth_copy(tmp_path / "study")
    shutil.copy(SAMPLES / "milling-brownian" / "truth.h5", folder / "milling-brownian" / "truth.h5")
    out = tmp_path / "out"
    r = runner.invoke(app, ["pipeline", str(folder), "-o", str(out), "--quiet", "--json"])
    assert r.exit_code == 0, r.output
    sessions = json.loads((out / "summary.json").read_text())["sessions"]
    raster, phantom = sessions["milling-raster"], sessions["milling-brownian"]
    assert raster["removal"]["fitted_on"] == ["milling-brownian"] and "ptm_removal" not in raster
    assert phantom["removal"] == {"skipped": "no other milling recording has a truth to fit the removal law on"}
    law = read_removal_law(out / "milling-raster" / "removal-law.h5")
    inputs = [Path(p).name for p, _ in law.provenance.inputs]
    assert inputs == ["map.h5", "session.h5", "truth.h5"] and "milling-brownian" in law.provenance.inputs[2][0]
    assert law.fit.law.p == pytest.approx(raster["removal"]["p"])
    _, labels, vols = read_volumes(out / "milling-raster" / "map-removal.h5")
    view = vols["removal"].reshape(-1)
    ptm = project(read_map(out / "milling-raster" / "map.h5").map.histories(), "ptm")
    changed = view != ptm  # only bone readings, and only to empty
    assert changed.sum() == raster["removal"]["emptied"] > 0
    assert (ptm[changed] == labels.code("bone")).all() and (view[changed] == labels.code("empty")).all()


def test_recordings_without_truth_take_a_given_removal_law(tmp_path: Path) -> None:
    # a law fitted elsewhere (here: written from an exact one) views every milling map; a
    # damaged law is refused before anything is written
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.removal_file import write_removal_law
    from lmaps.mapping.removal import fit_law

    rate = np.geomspace(1.0, 300.0, 50)
    law = tmp_path / "law.h5"
    write_removal_law(law, fit_law(rate, 2.0 * rate**0.5), Provenance.capture({}))
    folder = _no_truth_copy(tmp_path / "study")
    cut = tmp_path / "cut.h5"
    cut.write_bytes(law.read_bytes()[:2000])
    r = runner.invoke(app, ["pipeline", str(folder), "-o", str(tmp_path / "bad"), "--removal-law", str(cut), "--quiet"])
    assert r.exit_code == 3 and "cut.h5" in r.output and not (tmp_path / "bad").exists()
    out = tmp_path / "out"
    r = runner.invoke(app, ["pipeline", str(folder), "-o", str(out), "--removal-law", str(law), "--quiet", "--json"])
    assert r.exit_code == 0, r.output
    for name, s in json.loads((out / "summary.json").read_text())["sessions"].items():
        assert s["removal"]["fitted_on"] == [] and s["removal"]["law"] == str(law), name
        assert s["removal"]["c_n"] == pytest.approx(2.0) and s["removal"]["p"] == pytest.approx(0.5)
        assert s["removal"]["emptied"] > 0 and (out / name / "map-removal.h5").is_file()
        assert not (out / name / "removal-law.h5").exists()  # nothing fitted
    assert "given (" in (out / "report.md").read_text()


def _csv_recording(src: Path, dest: Path, session: Path) -> tuple[float, ...]:
    """A recording as a robot controller and a DAQ write it: a KUKA-style pose log (epoch ms,
    X, Y, Z in m, A, B, C in degrees), a force log in seconds, a WAV, label intervals."""
    ingest(IngestOptions(inputs=(src / "recording.mcap", src / "audio.flac"), output=session, audio="audio.flac"))
    s = read_session(session)
    assert s.pose is not None and s.force is not None and s.audio is not None and s.labels is not None
    dest.mkdir(parents=True)
    abc = Rotation.from_quat(s.pose.orientation).as_euler("ZYX", degrees=True)
    with (dest / "robot.csv").open("w") as fh:
        fh.write("timestamp,X,Y,Z,A,B,C\n")
        for t, p, e in zip(s.pose.t_ns.tolist(), s.pose.position / 1000.0, abc, strict=True):
            fh.write(f"{t // 1_000_000}.{t % 1_000_000:06d},{p[0]:.12f},{p[1]:.12f},{p[2]:.12f},"
                     f"{e[0]:.12f},{e[1]:.12f},{e[2]:.12f}\n")
    with (dest / "ft.csv").open("w") as fh:
        fh.write("t,fx,fy,fz,tx,ty,tz\n")
        for t, f, q in zip(s.force.t_ns.tolist(), s.force.force, s.force.torque, strict=True):
            fh.write(f"{t // 10**9}.{t % 10**9:09d}," + ",".join(f"{x:.9f}" for x in (*f, *q)) + "\n")
    sf.write(dest / "audio.wav", s.audio.samples, s.audio.sample_rate, subtype="FLOAT")
    ends = [*s.labels.t_ns[1:].tolist(), int(s.force.t_ns[-1])]
    with (dest / "labels.csv").open("w") as fh:
        fh.write("t_start_ns,t_end_ns,label\n")
        for a, b, c in zip(s.labels.t_ns.tolist(), ends, s.labels.codes.tolist(), strict=True):
            fh.write(f"{a},{b},{s.labels.names[c]}\n")
    return (float(s.audio.t0_ns),)


def test_csv_and_wav_logs_with_a_manifest(tmp_path: Path) -> None:
    study = tmp_path / "study"
    starts = {}
    for name in ("milling-raster", "milling-brownian"):
        starts[name] = int(_csv_recording(SAMPLES / name, study / name, tmp_path / f"{name}.h5")[0])
    blueprint = read_truth(SAMPLES / "pivot" / "truth.h5").blueprint_offset_mm
    entries = "".join(
        f"""
[[recording]]
name = "{name}"
role = "milling"
inputs = ["{name}/robot.csv", "{name}/ft.csv", "{name}/audio.wav"]
labels = "{name}/labels.csv"
main = {"true" if name == "milling-raster" else "false"}
[recording.ingest]
start_ns = {starts[name]}
csv_files = ["{name}/robot.csv;columns=t=timestamp,x=X,y=Y,z=Z,a=A,b=B,c=C;time-unit=ms;length-unit=m"]
"""
        for name in starts
    )
    (study / "lmaps.toml").write_text(f"[pipeline]\nblueprint = {list(map(float, blueprint))}\n{entries}")
    out = tmp_path / "out"
    result = run_pipeline(PipelineOptions(study, out))
    assert result.manifest == study / "lmaps.toml"
    assert any("no pivot recording" in w for w in result.warnings)
    assert any("no compliance recording" in w for w in result.warnings)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tip_offset_from"] == "blueprint"
    for name in starts:
        s = summary["sessions"][name]
        assert s["scored_against"] is None and s["voxels_known"] > 1000
        # The CSV session holds the MCAP session's poses (ms decimals, m, KUKA angles).
        ours = read_session(out / name / "session.h5", streams=("pose", "labels"))
        ref = read_session(tmp_path / f"{name}.h5", streams=("pose", "labels"))
        assert ours.pose is not None and ref.pose is not None
        assert np.array_equal(ours.pose.t_ns, ref.pose.t_ns)
        assert np.abs(ours.pose.position - ref.pose.position).max() < 1e-6
        dq = Rotation.from_quat(ours.pose.orientation) * Rotation.from_quat(ref.pose.orientation).inv()
        assert dq.magnitude().max() < 1e-8
    assert (out / "report.html").is_file() and read_map(out / "map.h5").map.grid.voxel_mm == 0.5
    # Each listed step re-runs alone: the provenance names the command a user would type.
    with h5py.File(out / "milling-raster" / "session.h5") as f:
        assert str(f.attrs["command_line"]).startswith("lmaps ingest ")


def test_a_manifest_with_errors_writes_nothing(tmp_path: Path) -> None:
    study = _no_truth_copy(tmp_path / "study")
    (study / "lmaps.toml").write_text(
        '[[recording]]\nname = "p"\nrole = "pivot"\ninputs = ["pivot/recording.mcap"]\n'
        '[[recording]]\nname = "c"\nrole = "pivot"\ninputs = ["compliance/recording.mcap"]\n'
        '[[recording]]\nname = "m"\nrole = "milling"\ninputs = ["milling-raster/recording.mcap"]\n'
    )
    out = tmp_path / "out"
    r = runner.invoke(app, ["pipeline", str(study), "-o", str(out)])
    assert r.exit_code == 2
    assert "recording[1] 'c': a second pivot recording" in r.output and len(r.output.strip().splitlines()) == 1
    assert not out.exists()


def test_a_failing_step_names_the_recording_and_leaves_nothing(tmp_path: Path) -> None:
    study = _no_truth_copy(tmp_path / "study")
    (study / "lmaps.toml").write_text(
        '[pipeline]\nblueprint = [0.0, 0.0, 180.0]\n'
        '[[recording]]\nname = "m"\nrole = "milling"\ninputs = ["milling-raster/recording.mcap"]\n'
        'label_topic = "/no/such/topic"\n'
    )
    out = tmp_path / "out"
    r = runner.invoke(app, ["pipeline", str(study), "-o", str(out)])
    assert r.exit_code in (2, 3), r.output
    assert "lmaps.toml: recording[0] 'm'" in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_sample_data_gives_the_summary_of_before(tmp_path: Path) -> None:
    """The same scores as the pipeline before the workflow layer (values recorded from it)."""
    expected = json.loads((Path(__file__).parent / "data" / "sample_summary.json").read_text())
    got = run_pipeline(PipelineOptions(SAMPLES, tmp_path / "out")).summary()

    def same(a: object, b: object, where: str) -> None:
        if isinstance(a, dict):
            assert isinstance(b, dict)
            for k in a:
                same(a[k], b[k], f"{where}/{k}")
        elif isinstance(a, list):
            assert isinstance(b, list) and len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                same(x, y, f"{where}[{i}]")
        elif isinstance(a, float):
            assert b == pytest.approx(a, rel=1e-9, abs=1e-12), where
        else:
            assert a == b, where

    same(expected, got, "summary")
    for s in got["sessions"].values():
        assert s["scored_against"].endswith("truth.h5")
