"""What the reports say, checked without a browser: numbers for a reader, cells with notes,
the map's coverage over time and where the map's errors lie, the experiment's table layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lmaps.formats.experiment_report import TABLE_HEAD, table_rows
from lmaps.formats.map_file import write_map, write_volume
from lmaps.formats.provenance import Provenance
from lmaps.formats.report_doc import Cell, ReportDoc, sig
from lmaps.mapping.grid import Grid
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.workflow.pipeline_milling import map_coverage
from lmaps.workflow.truth_eval import map_errors


@pytest.mark.parametrize(("x", "text"), [
    (0.007188975199322738, "0.00719"), (41.93, "41.9"), (0.05, "0.0500"), (1.992, "1.99"), (2403, "2403"),
    (0.99999, "1.00"), (99.96, "100"), (-1.106, "-1.11"), (0.0, "0"), (1e-7, "1.00e-07"), (None, "–"),
])
def test_sig_gives_three_significant_figures(x: float | None, text: str) -> None:
    assert sig(x) == text


def test_cells_notes_are_smaller_and_command_lines_wrap(tmp_path: Path) -> None:
    doc = ReportDoc("t")
    doc.table(["view", "Opt 1"], [["PTM", Cell("9404 / 653", "± 2061 / ± 64")], ["", "12261 / 3362"],
                                  ["model", Cell("a" * 64, kind="code")]])
    doc.code("lmaps build " + "x" * 400)
    doc.write(tmp_path / "r.md", tmp_path / "r.html")
    page = (tmp_path / "r.html").read_text()
    assert "<td class='num'>9404 / 653<br><small>± 2061 / ± 64</small></td>" in page
    assert "<td class='num'>12261 / 3362</td>" in page and f"<td class='code'>{'a' * 64}</td>" in page
    assert "pre{" in page and "white-space:pre-wrap" in page and "word-break:break-all" in page
    assert "| PTM | 9404 / 653 <small>(± 2061 / ± 64)</small> |" in (tmp_path / "r.md").read_text()


@pytest.fixture
def hand_map(tmp_path: Path) -> tuple[Path, VoxelMap]:
    m = VoxelMap(Grid((100.0, -5.0, 20.0), 1.0, (12, 12, 12)))
    m.insert(1, 0.0, (106.5, 1.5, 26.5), (1, 0, 0))
    m.insert(2, 1.0, (107.5, 1.5, 26.5), (1, 0, 0))
    m.insert(3, 3.0, (108.5, 1.5, 26.5), (1, 0, 0))
    write_map(tmp_path / "m.h5", m, Provenance.capture({}))
    return tmp_path / "m.h5", m


def test_coverage_counts_each_voxel_from_its_first_run(hand_map: tuple[Path, VoxelMap]) -> None:
    path, m = hand_map
    c = map_coverage(path, points=31)
    h = m.histories()
    first = {}  # the slow way: every run, the earliest start per voxel
    for v, t, lab in zip(h.voxel.tolist(), h.t_first.tolist(), h.label.tolist(), strict=True):
        if v not in first or t < first[v][0]:
            first[v] = (t, lab)
    for t, k in zip(c.t_s, c.known, strict=True):
        assert k == sum(1 for s, _ in first.values() if s <= t)
    for name, counts in c.by_first_label.items():
        code = m.labels.code(name)
        assert counts[-1] == sum(1 for _, lab in first.values() if lab == code)
    assert c.known[-1] == int(h.known().sum()) and c.n_voxels == 12**3 and c.t_s[-1] == pytest.approx(3.0)
    assert c.time_to(1.0) == pytest.approx(3.0) and c.time_to(0.5) == 0.0  # the first entry: most voxels


def test_map_errors_name_the_commonest_disagreement_and_where(hand_map: tuple[Path, VoxelMap],
                                                              tmp_path: Path) -> None:
    path, m = hand_map
    ptm = project(m.histories(), "ptm").reshape(m.grid.shape)
    tfm = project(m.histories(), "tfm").reshape(m.grid.shape)
    initial = ptm.copy()
    dura = np.argwhere(ptm == 3)[:4]  # four voxels the map calls dura are bone in truth
    initial[tuple(dura.T)] = 2
    initial[initial == 0] = 1
    write_volume(tmp_path / "t.h5", m.grid, m.labels, {"initial": initial, "final": tfm}, Provenance.capture({}))
    ptm_errors, tfm_errors = map_errors(path, tmp_path / "t.h5")
    e = ptm_errors[0]
    assert (e.truth, e.shown, e.voxels, e.share) == ("bone", "dura", 4, 1.0)
    origin = np.asarray(m.grid.origin_mm)  # 1 mm voxels: index i spans origin + [i, i + 1)
    assert e.lo_mm == pytest.approx(origin + dura.min(axis=0))
    assert e.hi_mm == pytest.approx(origin + dura.max(axis=0) + 1)
    assert tfm_errors == ()  # the final volume is the TFM itself


def _row(path: str, expl: str, level: str, view: str, **kw: float) -> dict[str, object]:
    return {"path": path, "exploration": expl, "level": level, "view": view, "correct": 9404.2, "incorrect": 653.0,
            "paper_correct": 12261, "paper_incorrect": 3362, **kw}


def test_experiment_tables_give_ours_and_the_papers_on_separate_lines() -> None:
    rows = [_row("brownian", e, lv, v, correct_sd=2061.0, incorrect_sd=64.0)
            for e in ("partial", "complete") for lv in ("none", "opt1", "opt2", "opt1+2") for v in ("ptm", "tfm")]
    out = table_rows(rows, "brownian")
    assert len(out) == 8 and all(len(r) == len(TABLE_HEAD) for r in out)
    ours, paper = out[0], out[1]
    assert ours[:2] == ["PTM (partial)", "ours"] and paper[:2] == ["", "paper"]
    assert ours[2] == Cell("9404 / 653", "± 2061 / ± 64 (sd)") and paper[2] == "12261 / 3362"


@pytest.mark.slow
def test_report_without_truth_names_given_models_and_never_claims_training(tmp_path: Path) -> None:
    """Without truth the report still shows the classifier timelines (session plot), the map's
    coverage over time and which models were used: a given model by path and SHA-256."""
    import shutil

    from lmaps.formats.provenance import sha256_file
    from lmaps.workflow.pipeline import PipelineOptions, run_pipeline

    bare = tmp_path / "study"
    samples = Path(__file__).resolve().parents[2] / "sample_data"
    shutil.copytree(samples, bare, ignore=shutil.ignore_patterns("truth.h5"))
    first = run_pipeline(PipelineOptions(bare, tmp_path / "run1"))
    md = (tmp_path / "run1" / "report.md").read_text()
    assert "trained by this run on milling-raster" in md and "given model" not in md
    force = first.session("milling-brownian").sensors[0].model
    audio = first.session("milling-brownian").sensors[1].model
    given = run_pipeline(PipelineOptions(bare, tmp_path / "given", force_model=force, audio_model=audio))
    md = (tmp_path / "given" / "report.md").read_text()
    assert "trained" not in md.split("## Steps")[0].replace("not trained by this run", "")
    assert md.count("given model (not trained by this run)") == 4
    assert sha256_file(force) in md and sha256_file(audio) in md and str(force) in md
    for s in given.sessions:
        assert (tmp_path / "given" / f"fig-{s.name}-session.png").is_file()
        assert (tmp_path / "given" / f"fig-{s.name}-coverage.png").is_file()
        assert s.coverage is not None and s.coverage.known[-1] == s.build.voxels_known
    assert "how the map grew" in md and "session labels" in md
