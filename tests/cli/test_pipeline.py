"""The main job end to end on the shipped sample data, and `lmaps build` on bad input."""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.map_file import read_map
from lmaps.formats.provenance import Provenance
from lmaps.formats.timeline_file import write_timeline
from lmaps.sensing.timeline import Timeline

pytestmark = pytest.mark.slow  # the whole pipeline on sample_data: about 10 s

SAMPLES = Path(__file__).resolve().parents[2] / "sample_data"
runner = CliRunner()


@pytest.fixture(scope="module")
def pipeline_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pipeline")
    r = runner.invoke(app, ["pipeline", str(SAMPLES), "-o", str(out), "--quiet", "--json"])
    assert r.exit_code == 0, r.output
    return out


def test_pipeline_summary_has_the_scripted_fields(pipeline_out: Path) -> None:
    summary = json.loads((pipeline_out / "summary.json").read_text())
    assert set(summary["sessions"]) == {"milling-raster", "milling-brownian"}
    for name, s in summary["sessions"].items():
        assert name not in s["trained_on"]  # classifiers are tested on a held-out recording
        for view in ("ptm", "tfm"):
            assert s[view]["correct"] > 0 and s[view]["incorrect"] >= 0
        assert s["tip_error_mm"]["mean"] < 0.2 and s["tip_error_mm"]["max"] < 1.0
        # The ablation: the blueprint is off by about 2 mm, no deflection correction errs by up to ~2 mm.
        assert 1.5 < s["ablation"]["blueprint tip offset"]["tip_error_mm"]["mean"] < 2.5
        assert s["ablation"]["no deflection correction"]["tip_error_mm"]["max"] > 2 * s["tip_error_mm"]["max"]
    assert summary["calibration_error_mm"] < 0.1
    main = read_map(pipeline_out / "map.h5")
    raster = read_map(pipeline_out / "milling-raster" / "map.h5")
    assert main.map.histories().equals(raster.map.histories())


def test_the_raster_map_scores_close_to_the_ground_truth_sensor(pipeline_out: Path) -> None:
    s = json.loads((pipeline_out / "summary.json").read_text())["sessions"]["milling-raster"]
    ours = s["tfm"]["correct"] / (s["tfm"]["correct"] + s["tfm"]["incorrect"])
    ref = s["reference"]["tfm"]["correct"] / (s["reference"]["tfm"]["correct"] + s["reference"]["tfm"]["incorrect"])
    assert ours > ref - 0.1


def test_the_maps_keep_their_reading_votes_and_the_report_scores_them(pipeline_out: Path) -> None:
    # the pipeline builds with --votes: the votes' view of the stored counts is the one the
    # map's /timeline gives, and the report's score table has its PTM beside the paper's
    from lmaps.formats.map_file import read_timeline, read_votes
    from lmaps.mapping.votes import count_votes, vote_labels
    from lmaps.scoring import score

    path = pipeline_out / "milling-raster" / "map.h5"
    m, stored = read_map(path).map, read_votes(path)
    tl = read_timeline(path)
    assert stored is not None and stored.entries == tl["labels"].size
    counted = count_votes(m.stencils, len(m.labels.names), tl["labels"], tl["positions_mm"],
                          tl["directions"] if m.settings.directional else None)
    np.testing.assert_array_equal(vote_labels(stored, m.labels), vote_labels(counted, m.labels))
    # the cut entries kept for the removal view are the timeline rows that cut, counted again
    # by the numpy path (the compiled counter's oracle)
    from lmaps.mapping.votes import VoteCounter

    oracle = VoteCounter(m.stencils, len(m.labels.names))
    oracle.add(tl["labels"], tl["positions_mm"], tl["directions"], method="numpy")
    assert stored.cut_entry is not None
    np.testing.assert_array_equal(stored.cut_entry, oracle.cut_entries())
    assert (stored.cut_entry >= 0).sum() > 1000
    summary = json.loads((pipeline_out / "summary.json").read_text())["sessions"]["milling-raster"]
    with h5py.File(SAMPLES / "milling-raster" / "truth.h5") as f:
        truth = f["volumes/initial"][()]
    want = score(vote_labels(stored, m.labels).reshape(m.grid.shape), truth, m.labels)
    assert summary["ptm_votes"] == {"correct": want.correct, "incorrect": want.incorrect}
    report = (pipeline_out / "report.md").read_text()
    assert f"PTM by reading votes (beyond the paper) | {want.correct} / {want.incorrect}" in report


def test_the_reference_sensors_map_keeps_its_reading_votes(pipeline_out: Path) -> None:
    # issue 17's "the reference sensor's map the same way": the ground-truth sensor's map holds
    # its votes, counted again here from the truth's path by the numpy path (the build's oracle)
    from lmaps.formats.map_file import read_votes
    from lmaps.formats.truth_file import read_truth
    from lmaps.mapping.votes import VoteCounter, vote_labels
    from lmaps.scoring import score
    from lmaps.simulation.paths import motion_directions

    path = pipeline_out / "milling-raster" / "reference-map.h5"
    m, stored = read_map(path).map, read_votes(path)
    truth = SAMPLES / "milling-raster" / "truth.h5"
    p = read_truth(truth, arrays=("path",)).arrays["path"]
    assert stored is not None and stored.entries == p["reading"].size
    counter = VoteCounter(m.stencils, len(m.labels.names))
    counter.add(p["reading"], p["tip_mm"], motion_directions(p["tip_mm"]), method="numpy")
    np.testing.assert_array_equal(stored.counts, counter.result().counts)
    with h5py.File(truth) as f:
        initial = f["volumes/initial"][()]
    want = score(vote_labels(stored, m.labels).reshape(m.grid.shape), initial, m.labels)
    summary = json.loads((pipeline_out / "summary.json").read_text())["sessions"]["milling-raster"]
    assert summary["reference"]["ptm_votes"] == {"correct": want.correct, "incorrect": want.incorrect}
    report = (pipeline_out / "report.md").read_text()
    assert f"the same sensor, PTM by reading votes | {want.correct} / {want.incorrect}" in report


def test_the_removal_view_is_fitted_on_the_other_recording_and_scored(pipeline_out: Path, tmp_path: Path) -> None:
    # issue 17: the force's removal law, fitted on the other recording's truth only (as the
    # classifiers are trained), views the map; its score is the view's against this truth
    from scipy.stats import linregress

    from lmaps.formats.map_file import read_volumes
    from lmaps.formats.removal_file import read_removal_law
    from lmaps.scoring import score

    summary = json.loads((pipeline_out / "summary.json").read_text())["sessions"]
    report = (pipeline_out / "report.md").read_text()
    for name, other in (("milling-raster", "milling-brownian"), ("milling-brownian", "milling-raster")):
        s = summary[name]
        assert s["removal"]["fitted_on"] == [other]
        law = read_removal_law(pipeline_out / name / "removal-law.h5")
        truths = [p for p, _ in law.provenance.inputs if p.endswith("truth.h5")]
        assert truths == [str(SAMPLES / other / "truth.h5")]
        # the least-squares fit in log-log, against scipy on the windows the file keeps
        ref = linregress(np.log(law.fit.rate_mm3_s), np.log(law.fit.force_n))
        assert law.fit.law.p == pytest.approx(ref.slope) and np.log(law.fit.law.c_n) == pytest.approx(ref.intercept)
        _, labels, vols = read_volumes(pipeline_out / name / "map-removal.h5")
        with h5py.File(SAMPLES / name / "truth.h5") as f:
            initial = f["volumes/initial"][()]
        want = score(vols["removal"], initial, labels)
        assert s["ptm_removal"] == {"correct": want.correct, "incorrect": want.incorrect}
        assert f"PTM by the force's removal law (beyond the paper) | {want.correct} / {want.incorrect}" in report
        assert (pipeline_out / f"fig-{name}-removal-law.png").is_file() and f"fig-{name}-removal-law.png" in report
        # measured: the removal view is more correct than the paper's PTM on both recordings
        assert want.correct > s["ptm"]["correct"] and want.incorrect < s["ptm"]["incorrect"]
    # the listed command reruns alone to the same view
    steps = report.split("```")[-2].strip().splitlines()
    line = next(x for x in steps if x.startswith("lmaps removal view") and "milling-raster/map.h5" in x)
    args = shlex.split(line)[1:]
    args[args.index("-o") + 1] = str(tmp_path / "again.h5")
    r = runner.invoke(app, [*args, "--quiet"])
    assert r.exit_code == 0, r.output
    again = read_volumes(tmp_path / "again.h5")[2]["removal"]
    np.testing.assert_array_equal(again, read_volumes(pipeline_out / "milling-raster" / "map-removal.h5")[2]["removal"])
    # and the fit, listed too, reruns to the same law (its figure on request)
    line = next(x for x in steps if x.startswith("lmaps removal fit") and "milling-raster/removal-law.h5" in x)
    args = shlex.split(line)[1:]
    args[args.index("-o") + 1] = str(tmp_path / "law.h5")
    r = runner.invoke(app, [*args, "--plot", str(tmp_path / "law.png"), "--quiet"])
    assert r.exit_code == 0, r.output
    refit = read_removal_law(tmp_path / "law.h5").fit.law
    assert refit == read_removal_law(pipeline_out / "milling-raster" / "removal-law.h5").fit.law
    assert (tmp_path / "law.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_removal_entries_do_not_depend_on_the_blocks(pipeline_out: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the timeline and the session's streams are read in blocks: any sizes give the same forces
    import lmaps.formats.map_file as map_file
    import lmaps.formats.session_blocks as session_blocks
    from lmaps.workflow.removal import map_entries

    d = pipeline_out / "milling-raster"
    m = read_map(d / "map.h5").map
    whole = map_entries(d / "map.h5", m, d / "session.h5", 0.5)
    timeline, streams = map_file.timeline_blocks, session_blocks.stream_blocks
    monkeypatch.setattr(map_file, "timeline_blocks", lambda p, names, rows=0: timeline(p, names, rows=97))
    monkeypatch.setattr(session_blocks, "stream_blocks", lambda p, s, block=0: streams(p, s, block=31))
    blocks = map_entries(d / "map.h5", m, d / "session.h5", 0.5)
    np.testing.assert_array_equal(blocks.force_n, whole.force_n)
    np.testing.assert_array_equal(blocks.cut_at, whole.cut_at)
    np.testing.assert_array_equal(blocks.times_s, whole.times_s)
    assert whole.times_s.size > 10 * 97
    # the cuts the map keeps (build --votes) are those counted again from its timeline
    monkeypatch.setattr(map_file, "read_cut_entries", lambda p: None)
    np.testing.assert_array_equal(map_entries(d / "map.h5", m, d / "session.h5", 0.5).cut_at, whole.cut_at)


def test_removal_refuses_bad_inputs_in_one_line(pipeline_out: Path, tmp_path: Path) -> None:
    from lmaps.formats.map_file import write_volume
    from lmaps.mapping.grid import Grid
    from lmaps.mapping.labels import LabelTable

    raster, brownian = pipeline_out / "milling-raster", pipeline_out / "milling-brownian"
    law = raster / "removal-law.h5"
    elsewhere = tmp_path / "elsewhere.h5"  # an initial environment on another grid
    write_volume(elsewhere, Grid((0.0, 0.0, 0.0), 1.0, (4, 4, 4)), LabelTable.default(),
                 {"initial": np.zeros((4, 4, 4), np.uint8)}, Provenance.capture({}))
    cases = [
        (["removal", "view", str(raster / "map.h5"), str(brownian / "session.h5"), "--law", str(law)], 3,
         "not the session"),
        (["removal", "view", str(raster / "map.h5"), str(raster / "session.h5"), "--law", str(raster / "map.h5")], 3,
         "map.h5"),
        (["removal", "fit", "--map", str(raster / "map.h5"), "--session", str(raster / "session.h5")], 2,
         "one --map, --session and --truth per recording"),
        (["removal", "fit", "--map", str(raster / "map.h5"), "--session", str(raster / "session.h5"), "--truth",
          str(elsewhere)], 2, "grid"),
        (["removal", "fit", "--map", str(raster / "map.h5"), "--session", str(raster / "session.h5"), "--truth",
          str(raster / "map.h5")], 3, "holds no label volumes"),
        (["removal", "fit", "--map", str(raster / "map.h5"), "--session", str(raster / "session.h5"), "--truth",
          str(SAMPLES / "milling-raster" / "truth.h5"), "--window", "0"], 2, "window must be a positive number"),
        (["removal", "fit", "--map", str(raster / "map.h5"), "--session", str(raster / "session.h5"), "--truth",
          str(SAMPLES / "milling-raster" / "truth.h5"), "--plot", str(tmp_path / "f.jpg")], 2, "name it .png"),
    ]
    # a map without the motion's direction has no cuts: refused, not a view equal to the PTM
    steps = (pipeline_out / "report.md").read_text().split("```")[-2].strip().splitlines()
    build_args = shlex.split(next(x for x in steps if x.startswith("lmaps build") and "milling-raster/map.h5" in x))[1:]
    build_args[build_args.index("-o") + 1] = str(tmp_path / "opt2.h5")
    assert runner.invoke(app, [*build_args, "--opt", "2", "--quiet"]).exit_code == 0
    cases.append((["removal", "view", str(tmp_path / "opt2.h5"), str(raster / "session.h5"), "--law", str(law)], 3,
                  "without the motion's direction"))
    for args, code, text in cases:
        out = tmp_path / "x.h5"
        r = runner.invoke(app, [*args, "-o", str(out), "--quiet"])
        assert r.exit_code == code and text in r.output, (args, r.output)
        assert len([x for x in r.output.splitlines() if x.strip()]) == 1 and "Traceback" not in r.output
        assert not out.exists()


def test_report_is_self_contained(pipeline_out: Path) -> None:
    page = (pipeline_out / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 8 and "src='fig" not in page
    assert "blueprint tip offset" in page and "lmaps build" in page


def test_a_listed_step_reruns_alone_to_the_same_map(pipeline_out: Path, tmp_path: Path) -> None:
    steps = (pipeline_out / "report.md").read_text().split("```")[-2].strip().splitlines()
    line = next(s for s in steps if s.startswith("lmaps build") and "milling-raster/map.h5" in s)
    args = shlex.split(line)[1:]
    args[args.index("-o") + 1] = str(tmp_path / "again.h5")
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert (
        read_map(tmp_path / "again.h5")
        .map.histories()
        .equals(read_map(pipeline_out / "milling-raster" / "map.h5").map.histories())
    )
    prov = read_map(pipeline_out / "milling-raster" / "map.h5").provenance
    assert prov.command_line.startswith("lmaps build") and len(prov.inputs) >= 4


def test_build_refuses_bad_inputs(pipeline_out: Path, tmp_path: Path) -> None:
    d = pipeline_out / "milling-raster"
    base = ["build", str(d / "session.h5"), "--classes", str(d / "classes.h5"), "-o", str(tmp_path / "m.h5")]
    r = runner.invoke(app, [*base, "--tool", str(pipeline_out / "tool.h5"), "--voxel", "0.01", "--max-memory", "100"])
    assert r.exit_code == 2 and "MB" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, base)
    assert r.exit_code == 2 and "--tool" in r.output
    bad = tmp_path / "c.h5"
    bad.write_bytes((pipeline_out / "compliance.h5").read_bytes())
    with h5py.File(bad, "a") as f:
        f["matrix_mm_per_n"].attrs["units"] = "m/N"
    r = runner.invoke(app, [*base, "--tip-offset", "0,0,180", "--compliance", str(bad)])
    assert r.exit_code == 3 and "m/N" in r.output
    empty = tmp_path / "empty.h5"
    write_timeline(
        empty,
        Timeline(np.zeros(0, np.int64), np.zeros(0, np.int16), np.zeros(0, np.float32), ("unknown", "empty")),
        "fused",
        Provenance.capture({}),
    )
    r = runner.invoke(
        app,
        [
            "build",
            str(d / "session.h5"),
            "--classes",
            str(empty),
            "--tip-offset",
            "0,0,180",
            "-o",
            str(tmp_path / "m.h5"),
        ],
    )
    assert r.exit_code == 2 and "empty" in r.output
    assert not (tmp_path / "m.h5").exists()


def test_the_force_share_study_runs_on_the_pipeline_output(pipeline_out: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # benchmarks/study_force_share.py (docs/maps-beyond-the-paper.md): its oracle row keeps the
    # true bone first, so no other ranking with the same counts can be more correct
    import importlib.util

    spec = importlib.util.spec_from_file_location("study", SAMPLES.parent / "benchmarks" / "study_force_share.py")
    assert spec is not None and spec.loader is not None
    study = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "study", study)  # its dataclass looks its module up
    spec.loader.exec_module(study)
    r = study.load(pipeline_out, "milling-raster")
    counts = study.material_cut(r).astype(np.int64)
    best = study.apply(r, counts, "truth")
    summary = json.loads((pipeline_out / "summary.json").read_text())["sessions"]["milling-raster"]
    assert best[0] > summary["ptm"]["correct"] and sum(best) == summary["ptm"]["correct"] + summary["ptm"]["incorrect"]
    for ranking in ("down", "force"):
        assert study.apply(r, counts, ranking)[0] <= best[0]
    law = study.fit(study.load(pipeline_out, "milling-brownian"), 0.05)
    assert 0 < law.p < 1 and law.c_n > 0  # the force grows with the removal rate, less than in proportion


def test_the_removal_sensitivity_study_reproduces_the_pipeline(pipeline_out: Path, tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    # benchmarks/study_removal_sensitivity.py: with no reading made wrong it rebuilds the
    # pipeline's maps and views exactly; with 20 % wrong the view still beats the PTM
    import importlib.util

    spec = importlib.util.spec_from_file_location("sensitivity",
                                                  SAMPLES.parent / "benchmarks" / "study_removal_sensitivity.py")
    assert spec is not None and spec.loader is not None
    study = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "sensitivity", study)
    spec.loader.exec_module(study)
    summary = json.loads((pipeline_out / "summary.json").read_text())["sessions"]
    rows = study.study(pipeline_out, [0.0, 0.2], 7, tmp_path)
    for p, name, ptm, removal in rows:
        if p == 0.0:
            assert list(ptm) == [summary[name]["ptm"]["correct"], summary[name]["ptm"]["incorrect"]]
            assert list(removal) == [summary[name]["ptm_removal"]["correct"], summary[name]["ptm_removal"]["incorrect"]]
        else:
            assert removal[0] > ptm[0] and removal[1] < ptm[1]

