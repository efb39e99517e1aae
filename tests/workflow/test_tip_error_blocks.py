"""The pipeline's tip error, read in blocks, against the whole-array formula."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lmaps.errors import FormatError
from lmaps.formats.map_file import write_map
from lmaps.formats.provenance import Provenance
from lmaps.formats.truth_file import read_truth
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.voxel_map import MapSettings, VoxelMap
from lmaps.workflow.truth_eval import tip_error

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

TRUTH = Path(__file__).resolve().parents[2] / "sample_data" / "milling-raster" / "truth.h5"


def _map_with_timeline(path: Path, t_ns: np.ndarray, tips: np.ndarray) -> Path:
    m = VoxelMap(Grid((0.0, 0.0, 0.0), 1.0, (2, 2, 2)), LabelTable.default(), MapSettings.from_level("none"))
    write_map(path, m, Provenance.capture({}), timeline={"t_ns": t_ns, "positions_mm": tips})
    return path


def test_blocks_give_the_whole_arrays_numbers(tmp_path: Path) -> None:
    traj = read_truth(TRUTH, arrays=("trajectory",)).arrays["trajectory"]
    tt, true = traj["t_ns"], traj["true_tip_mm"]
    rng = np.random.default_rng(3)
    # entries before, inside and after the trajectory, some exactly on its samples
    t = np.sort(np.r_[rng.integers(tt[0] - 10**9, tt[-1] + 10**9, 3000), tt[::97]]).astype(np.int64)
    tips = rng.normal(0.0, 0.3, (t.size, 3)) + np.column_stack(
        [np.interp(t.astype(float), tt.astype(float), true[:, k]) for k in range(3)]
    )
    path = _map_with_timeline(tmp_path / "m.h5", t, tips)
    inside = (t >= tt[0]) & (t <= tt[-1])
    q, rel = (t[inside] - tt[0]).astype(float), (tt - tt[0]).astype(float)
    want = np.linalg.norm(tips[inside] - np.column_stack([np.interp(q, rel, true[:, k]) for k in range(3)]), axis=1)
    for rows in (1 << 18, 1000, 17):  # one block, several, many smaller than a gap between entries
        got = tip_error(path, TRUTH, rows=rows)
        assert got is not None
        assert got.mean == pytest.approx(want.mean(), rel=1e-12) and got.max == want.max()
        assert got.rms == pytest.approx(np.sqrt(np.mean(want**2)), rel=1e-12)
        assert got.t_max_ns == int(t[inside][np.argmax(want)])


def test_no_overlap_and_disorder(tmp_path: Path) -> None:
    traj = read_truth(TRUTH, arrays=("trajectory",)).arrays["trajectory"]
    late = _map_with_timeline(tmp_path / "late.h5", np.array([traj["t_ns"][-1] + 10**9], np.int64), np.zeros((1, 3)))
    assert tip_error(late, TRUTH) is None
    t = np.array([traj["t_ns"][5], traj["t_ns"][2]], np.int64)
    back = _map_with_timeline(tmp_path / "back.h5", t, np.zeros((2, 3)))
    with pytest.raises(FormatError, match="not in time order"):
        tip_error(back, TRUTH)


def test_timeline_scores_in_blocks_equal_the_whole(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import lmaps.formats.timeline_file as tf
    from lmaps.formats.timeline_file import write_timeline
    from lmaps.sensing.timeline import Timeline
    from lmaps.workflow.classify import ScoreTimelineOptions, score_timeline
    from lmaps.workflow.truth_eval import timeline_on_map

    traj = read_truth(TRUTH, arrays=("trajectory",)).arrays["trajectory"]
    rng = np.random.default_rng(5)
    names = ("unknown", "empty", "bone", "dura")
    t = np.sort(rng.integers(traj["t_ns"][0] - 10**9, traj["t_ns"][-1] + 10**9, 5000)).astype(np.int64)
    tl = Timeline(t, rng.integers(0, 4, t.size).astype(np.int16), rng.random(t.size).astype(np.float32), names)
    path = tmp_path / "fused.h5"
    write_timeline(path, tl, "fused", Provenance.capture({}))
    options = ScoreTimelineOptions(timeline=path, labels=TRUTH, channel="contact")
    whole, on_map = score_timeline(options), timeline_on_map(path, TRUTH)
    blocks = tf.timeline_blocks
    monkeypatch.setattr(tf, "timeline_blocks", lambda p, block=7: blocks(p, 7))  # many small blocks
    again = score_timeline(options)
    assert again.to_json() == whole.to_json() and 0 < whole.accuracy < 1 and whole.unlabelled > 0
    assert timeline_on_map(path, TRUTH) == on_map
