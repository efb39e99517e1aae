"""The batch: the task graph, --jobs 2 against --jobs 1, a failing recording, a resumed run."""

from __future__ import annotations

import contextlib
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.workflow.batch import graph
from lmaps.workflow.manifest import discover
from lmaps.workflow.pipeline import PipelineOptions, run_pipeline

SAMPLES = Path(__file__).resolve().parents[2] / "sample_data"
FOLDERS = ("pivot", "compliance", "milling-raster", "milling-brownian")


def _copy(dest: Path, truth: bool = False) -> Path:
    for folder in FOLDERS:
        (dest / folder).mkdir(parents=True)
        for f in (SAMPLES / folder).iterdir():
            if truth or f.name != "truth.h5":
                shutil.copy(f, dest / folder / f.name)
    return dest


def _datasets(path: Path) -> dict[str, Any]:
    """Every dataset's values and every attribute of an HDF5 file, by name."""
    got: dict[str, Any] = {}
    with h5py.File(path, "r") as f:
        got["/"] = dict(f.attrs)

        def visit(name: str, obj: Any) -> None:
            got[name + "@"] = dict(obj.attrs)
            if isinstance(obj, h5py.Dataset):
                got[name] = obj[()]

        f.visititems(visit)
    return got


def _unhashed(text: str) -> str:
    return re.sub(r'"sha256": "[0-9a-f]{64}"', '"sha256": "-"', text)


def assert_same_outputs(a: Path, b: Path) -> None:
    """The HDF5 artefacts of two runs agree dataset by dataset, summary.json apart from 'seconds'."""
    files = sorted(p.relative_to(a) for p in a.rglob("*.h5"))
    assert files and files == sorted(p.relative_to(b) for p in b.rglob("*.h5"))
    for rel in files:
        da, db = _datasets(a / rel), _datasets(b / rel)
        assert da.keys() == db.keys(), rel
        for k in da:
            if isinstance(da[k], dict):
                # paths inside the output folder differ by the folder's name, so do the hashes of files
                # that record them (the datasets are compared above and below)
                same = {x: _unhashed(str(v).replace(str(a), str(b))) for x, v in da[k].items()}
                assert same == {x: _unhashed(str(v)) for x, v in db[k].items()}, (rel, k)
            else:
                nan = np.asarray(da[k]).dtype.kind in "fc"
                assert np.array_equal(da[k], db[k], equal_nan=nan), (rel, k)
    sa, sb = (json.loads((p / "summary.json").read_text()) for p in (a, b))
    sa.pop("seconds"), sb.pop("seconds")
    assert json.loads(json.dumps(sa).replace(str(a), str(b))) == sb
    ca, cb = ((p / "summary.csv").read_text().replace(str(p), "OUT") for p in (a, b))
    assert [r.rsplit(",", 1)[0] for r in ca.splitlines()] == [r.rsplit(",", 1)[0] for r in cb.splitlines()]


def test_graph_lists_the_shared_steps_first_and_one_task_per_milling_recording() -> None:
    tasks = graph(discover(SAMPLES))
    keys = [t.key for t in tasks]
    assert keys[:4] == [f"ingest:{n}" for n in ("compliance", "milling-brownian", "milling-raster", "pivot")]
    by_key = {t.key: t for t in tasks}
    assert by_key["calibrate"].needs == ("ingest:pivot",)
    assert by_key["compliance"].needs == ("ingest:compliance", "calibrate")
    m = by_key["milling:milling-raster"]
    assert set(m.needs) == {"ingest:milling-raster", "train:milling-raster", "calibrate", "compliance"}
    assert "ingest:milling-brownian" in m.after and "milling:milling-brownian" not in (*m.needs, *m.after)
    assert by_key["report:milling-raster"].needs == ("ingest:milling-raster", "milling:milling-raster")
    for t in tasks:  # dependencies come first
        assert all(keys.index(d) < keys.index(t.key) for d in (*t.needs, *t.after))


def test_jobs_below_one_is_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="--jobs 0"):
        run_pipeline(PipelineOptions(SAMPLES, tmp_path / "out", jobs=0))
    assert not (tmp_path / "out").exists()


def test_options_spell_the_batch_flags() -> None:
    argv = PipelineOptions(SAMPLES, Path("out"), jobs=2, fail_fast=True, force=True).to_argv()
    assert {"--jobs", "2", "--fail-fast", "--force"} <= set(argv)


@pytest.mark.slow
def test_jobs_2_equals_jobs_1_and_a_rerun_skips_every_step(tmp_path: Path) -> None:
    folder = _copy(tmp_path / "study")
    serial = run_pipeline(PipelineOptions(folder, tmp_path / "one", jobs=1))
    run_pipeline(PipelineOptions(folder, tmp_path / "two", jobs=2))
    trainings = sum(1 for line in serial.steps if " classify " in line and " train " in line)
    # the milling tasks find complete the trainings their own batch ran as tasks before them
    assert not serial.failed and trainings == 4 and serial.skipped_steps == trainings
    assert_same_outputs(tmp_path / "one", tmp_path / "two")
    assert any("milling:milling-raster <- " in t for t in serial.tasks)
    again = run_pipeline(PipelineOptions(folder, tmp_path / "two", jobs=2))
    written = sum(1 for line in again.steps if " -o " in line or " --output " in line)
    assert again.skipped_steps == written + trainings  # every step that writes an artefact was complete
    assert_same_outputs(tmp_path / "one", tmp_path / "two")
    forced = run_pipeline(PipelineOptions(folder, tmp_path / "two", jobs=1, force=True))
    assert forced.skipped_steps == trainings  # --force re-runs all but this batch's own trainings


@pytest.mark.slow
def test_a_failing_recording_leaves_the_others_complete(tmp_path: Path) -> None:
    folder = _copy(tmp_path / "study")
    mcap = folder / "milling-brownian" / "recording.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 3])
    out = tmp_path / "out"
    bar = _Bar()

    class Bars:
        @contextlib.contextmanager
        def task(self, description: str, total: float | None) -> Iterator[_Bar]:
            yield bar

    result = run_pipeline(PipelineOptions(folder, out, jobs=2), Bars())
    assert [name for name, _ in result.failed] == ["milling-brownian"]
    assert bar.descriptions[-1] == "pipeline (1 failed)" and bar.done == len(graph(discover(folder)))
    summary = json.loads((out / "summary.json").read_text())
    assert "milling-brownian" in summary["sessions"]["milling-brownian"]["failed"]
    assert summary["sessions"]["milling-raster"]["voxels_known"] > 1000
    assert (out / "milling-raster" / "map.h5").is_file() and (out / "map.h5").is_file()
    assert "Failed recordings" in (out / "report.md").read_text()
    rows = (out / "summary.csv").read_text().splitlines()
    assert rows[0].startswith("recording,failed") and any(r.startswith("milling-brownian,") for r in rows)
    with pytest.raises(Exception, match="milling-brownian"):
        run_pipeline(PipelineOptions(folder, tmp_path / "fast", jobs=1, fail_fast=True))
    assert not (tmp_path / "fast").exists()


@pytest.mark.slow
def test_a_report_section_that_cannot_be_drawn_fails_no_recording(tmp_path: Path, monkeypatch: Any) -> None:
    import lmaps.workflow.report as report

    drawn = report.milling_section

    def flaky(out: Path, session: Path | None, s: Any, removal: Any = None) -> Any:
        if s.name == "milling-brownian":
            raise ValueError("no room left for the figure")
        return drawn(out, session, s, removal)

    monkeypatch.setattr(report, "milling_section", flaky)  # jobs=1: the tasks run in this process
    result = run_pipeline(PipelineOptions(_copy(tmp_path / "study", truth=True), tmp_path / "out", jobs=1))
    assert not result.failed
    assert any("milling-brownian: its report section could not be drawn: " in w and "no room left" in w
               for w in result.warnings)
    md = (tmp_path / "out" / "report.md").read_text()
    assert "## Milling recording milling-brownian\n\nThis section could not be drawn" in md
    assert "fig-milling-raster-slices.png" in md and "fig-milling-brownian-slices.png" not in md
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["sessions"]["milling-brownian"]["ptm"]["correct"] > 0


@pytest.mark.slow
def test_a_dask_local_cluster_equals_jobs_1(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    root = tmp_path.resolve()  # workers read and write by path: absolute paths, as docs/batch.md asks
    folder = _copy(root / "study")
    run_pipeline(PipelineOptions(folder, root / "one", jobs=1))
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    try:
        result = run_pipeline(PipelineOptions(folder, root / "dask", scheduler=cluster.scheduler_address))
    finally:
        cluster.close()
    assert not result.failed
    assert_same_outputs(root / "one", root / "dask")


@pytest.mark.slow
def test_a_batch_killed_with_sigterm_resumes_and_ends_identical(tmp_path: Path) -> None:
    root = tmp_path.resolve()
    folder = _copy(root / "study")
    killed = root / "killed"
    # not made beforehand: an interrupted run keeps the folder it created (a failing one removes it)
    cli = [sys.executable, "-c", "from lmaps.cli.main import run; run()", "pipeline"]
    proc = subprocess.Popen([*cli, str(folder), "-o", str(killed), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            # a step counts as done once its cache entry is written, just after its artefact: wait
            # for an entry, not the artefact (under load the signal fell between the two)
            if any((killed / ".lmaps-batch").glob("*.pickle")):
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the batch ended before it could be interrupted"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, err
    assert not (killed / "summary.json").exists()  # interrupted before the end
    assert not list(killed.rglob(".*.tmp"))  # only complete artefacts
    kept = sorted(p.relative_to(killed) for p in killed.rglob("*.h5"))
    assert kept  # the artefacts written before the signal stay, for the re-run to find
    resumed = run_pipeline(PipelineOptions(folder, killed))
    assert not resumed.failed and resumed.skipped_steps > 4  # more than the batch's own 4 trainings
    run_pipeline(PipelineOptions(folder, root / "whole"))
    assert_same_outputs(root / "whole", killed)
    assert not list(killed.rglob(".*.tmp"))


class _Bar:
    """An advance callable that records its bar's state, as cli/_common.py's does."""

    def __init__(self) -> None:
        self.done, self.descriptions = 0.0, ["pipeline"]

    def __call__(self, n: float = 1) -> None:
        self.done += n

    def relabel(self, description: str) -> None:
        self.descriptions.append(description)


def test_the_bar_counts_failed_recordings_as_they_happen() -> None:
    from lmaps.workflow.batch import Outcome
    from lmaps.workflow.pipeline import _counting

    bar = _Bar()
    on_done = _counting(bar)
    for o in (Outcome("ingest:a"), Outcome("ingest:b", error="b: bad"), Outcome("train:b", error="b: bad"),
              Outcome("milling:b", error="b: bad"), Outcome("calibrate", error="pivot: bad"), Outcome("milling:a")):
        on_done(o)
    assert bar.done == 6 and bar.descriptions == ["pipeline", "pipeline (1 failed)", "pipeline (1 failed)",
                                                  "pipeline (1 failed)", "pipeline (2 failed)"]
    on_done(Outcome("x"))  # a plain function as advance (the Reporter protocol as before) ignores relabel
    _counting(lambda n: None)(Outcome("ingest:c", error="c: bad"))


def test_the_cli_bar_shows_the_new_description() -> None:
    from lmaps.cli._common import _BarAdvance

    class Rich:
        def __init__(self) -> None:
            self.calls: list[tuple[str, Any]] = []

        def advance(self, task: int, n: float) -> None:
            self.calls.append(("advance", n))

        def update(self, task: int, description: str) -> None:
            self.calls.append(("update", description))

    rich = Rich()
    adv = _BarAdvance(rich, 0)
    adv(1)
    adv.relabel("pipeline (1 failed)")
    assert rich.calls == [("advance", 1), ("update", "pipeline (1 failed)")]


@pytest.mark.slow
def test_the_distribution_over_recordings_matches_summary_json(tmp_path: Path) -> None:
    import statistics

    folder = _copy(tmp_path / "study", truth=True)
    out = tmp_path / "out"
    result = run_pipeline(PipelineOptions(folder, out))
    d = result.distribution
    assert d is not None and (d.scored, d.not_scored, d.failed) == (2, 0, 0)
    sessions = json.loads((out / "summary.json").read_text())["sessions"]
    names = ("milling-brownian", "milling-raster")  # the manifest's order
    hand = {
        "ptm_share": [sessions[n]["ptm"]["correct"] / (sessions[n]["ptm"]["correct"] + sessions[n]["ptm"]["incorrect"])
                      for n in names],
        "tfm_share": [sessions[n]["tfm"]["correct"] / (sessions[n]["tfm"]["correct"] + sessions[n]["tfm"]["incorrect"])
                      for n in names],
        "tip_error_mean_mm": [sessions[n]["tip_error_mm"]["mean"] for n in names],
        **{f"{k}_accuracy": [sessions[n][f"{k}_accuracy"] for n in names] for k in ("force", "audio", "fused")},
    }
    assert [sp.quantity for sp in d.spreads] == list(hand)
    for q, values in hand.items():
        sp = d.spread(q)
        assert sp is not None and sp.recordings == names, q
        assert sp.values == pytest.approx(values), q
        assert (sp.min, sp.median, sp.max) == pytest.approx((min(values), statistics.median(values), max(values)))
    report = (out / "report.md").read_text()
    section = report.split("## Over all recordings", 1)[1].split("\n## ", 1)[0]
    assert "2 scored against a ground truth, 0 built but not scored, 0 failed" in section
    from lmaps.workflow.report import _pct

    assert f"| PTM share correct | 2 | {_pct(min(hand['ptm_share']))} | " in section
    assert (out / "fig-recordings.png").stat().st_size > 1000 and "fig-recordings.png" in section
