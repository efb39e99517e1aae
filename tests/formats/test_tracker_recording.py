"""A tracker file as a recording: candidates, summary, a tool's poses, a chain, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.formats.tracker import ToolTrack
from lmaps.formats.tracker_recording import TrackerRecording, sniff_tracker
from lmaps.formats.tracker_write import write_ndi_csv, write_plus

N = 120


def _file(tmp_path: Path, kind: str) -> Path:
    t = np.round(np.arange(N) * 1e9 / 50).astype(np.int64)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (N, 1))
    p1 = np.column_stack([np.arange(N, dtype=float), np.zeros(N), np.full(N, 7.0)])
    p2 = np.column_stack([np.full(N, 100.0), np.zeros(N), np.zeros(N)])
    seen = np.ones(N, bool)
    seen[10:15] = False
    names = ("Port 1: NDI 8700339 s/n:1", "Port 2: NDI 8700449 s/n:2") if kind == "ndi" else ("Stylus", "Reference")
    tools = [ToolTrack(names[0], "Tracker", t, np.where(seen[:, None], p1, np.nan), q, seen),
             ToolTrack(names[1], "Tracker", t, p2, q, np.ones(N, bool))]
    if kind == "ndi":
        return write_ndi_csv(tmp_path / "track.csv", tools, 50.0)
    return write_plus(tmp_path / "track.igs.mha", tools, t0_s=100.0)


def test_ndi_recording_candidates_summary_and_poses(tmp_path: Path) -> None:
    path = _file(tmp_path, "ndi")
    assert sniff_tracker(path, path.read_bytes()[:4096])
    rec = TrackerRecording(path, rate_hz=50.0, start_ns=5_000_000_000)
    assert [c.name for c in rec.candidates()] == ["Port 1: NDI 8700339 s/n:1", "Port 2: NDI 8700449 s/n:2"]
    assert "115 valid of 120 frames" in rec.candidates()[0].detail
    s = rec.summary()
    assert s.topics[0].count == 115 and "Missing" in s.topics[0].note and s.start_ns == 5_000_000_000
    assert s.topics[1].rate_hz is not None and abs(s.topics[1].rate_hz[1] - 50.0) < 1e-6
    poses, notes, source = rec.pose("1", None)
    assert source.startswith("tracker ") and "Port 1: NDI 8700339 s/n:1 in the tracker's frame" in source
    assert poses.t_ns.size == 115 and poses.t_ns[0] == 5_000_000_000 and "dropped 5 of 120" in notes[0]
    chained, notes, _ = rec.pose(None, ("2", "1"))
    np.testing.assert_allclose(chained.position[:, 0], np.delete(np.arange(N), range(10, 15)) - 100.0, atol=1e-4)
    assert chained.frame_id == "Port 2: NDI 8700449 s/n:2" and "dropped 5 where" in notes[0]
    with pytest.raises(InputError, match=r"several tools; choose one with --tool NAME .* its tools are Port 1"):
        rec.pose(None, None)
    with pytest.raises(InputError, match=r"'Port 9' is not a tool of this file"):
        rec.pose("Port 9", None)
    with pytest.raises(InputError, match="both name the tool"):
        rec.pose(None, ("1", "Port 1"))
    assert any("no clock" in w for w in TrackerRecording(path, rate_hz=50.0).warnings)


def test_plus_recording_keeps_its_timestamps(tmp_path: Path) -> None:
    path = _file(tmp_path, "plus")
    assert sniff_tracker(path, path.read_bytes()[:64])
    rec = TrackerRecording(path, start_ns=123)  # --start is for clockless NDI files only
    assert not rec.warnings and rec.summary().start_ns == 100_000_000_000
    poses, _, _ = rec.pose(None, ("Reference", "Stylus"))
    assert poses.t_ns[0] == 100_000_000_000 and poses.t_ns.size == N - 5


def test_plain_csv_is_not_a_tracker(tmp_path: Path) -> None:
    p = tmp_path / "log.csv"
    p.write_text("t,fx,fy,fz\n0,1,2,3\n")
    assert not sniff_tracker(p, p.read_bytes())
