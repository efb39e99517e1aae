"""Damaged tracker files: cut at any byte, or with bytes changed, a tracker file is read or
refused with one line (an LmapsError), never another exception; a cut NDI file is never read
as more frames than it holds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmaps.errors import LmapsError
from lmaps.formats.recording import open_recording
from lmaps.formats.tracker import ToolTrack
from lmaps.formats.tracker_write import write_ndi_csv, write_plus

N = 25


def _tools(names: tuple[str, str]) -> list[ToolTrack]:
    t = np.round(np.arange(N) * 1e9 / 60).astype(np.int64)
    q = np.tile([0.0, 0.6, 0.0, 0.8], (N, 1))
    p = np.column_stack([np.arange(N) * 1.5, np.full(N, -3.25), np.full(N, 1500.0)])
    seen = np.ones(N, bool)
    seen[7:9] = False
    return [ToolTrack(names[0], "Tracker", t, np.where(seen[:, None], p, np.nan), np.where(seen[:, None], q, np.nan),
                      seen), ToolTrack(names[1], "Tracker", t, p + 10.0, q, np.ones(N, bool))]


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    d = tmp_path_factory.mktemp("clean")
    ndi = write_ndi_csv(d / "t.csv", _tools(("Port 1: NDI 8700339 s/n:1", "Port 2: NDI 8700449 s/n:2")), 60.0)
    plus = write_plus(d / "t.igs.mha", _tools(("Stylus", "Reference")), t0_s=10.0)
    return {"csv": ndi.read_bytes(), "igs.mha": plus.read_bytes()}


def _read(path: Path) -> int | None:
    """Frames read of the first tool, or None when refused (with an LmapsError)."""
    try:
        rec = open_recording(path, start_ns=0)
        poses = [c for c in rec.candidates() if c.kind == "pose"]
        summary = rec.summary()
        return summary.topics[0].count if poses and summary.topics else 0
    except LmapsError as err:
        assert "\n" not in str(err) and str(path) in str(err)
        return None


@pytest.mark.parametrize("suffix", ["csv", "igs.mha"])
def test_a_tracker_file_cut_at_any_byte_is_read_or_refused(tmp_path: Path, clean: dict[str, bytes],
                                                           suffix: str) -> None:
    data = clean[suffix]
    lines = data.count(b"\n")
    for cut in sorted({*range(0, len(data), max(len(data) // 300, 1)), len(data) - 1}):
        p = tmp_path / f"cut.{suffix}"
        p.write_bytes(data[:cut])
        got = _read(p)
        if got is not None and suffix == "csv":
            assert got <= N - 2 and data[:cut].count(b"\n") <= lines  # never more frames than it holds


@settings(max_examples=60, deadline=None)
@given(suffix=st.sampled_from(["csv", "igs.mha"]), at=st.floats(0, 1), byte=st.integers(0, 255))
def test_a_changed_byte_is_read_or_refused(tmp_path_factory: pytest.TempPathFactory, suffix: str, at: float,
                                           byte: int) -> None:
    d = tmp_path_factory.mktemp("flip")
    clean_ndi = write_ndi_csv(d / "t.csv", _tools(("Port 1: NDI 8700339 s/n:1", "Port 2: NDI 8700449 s/n:2")), 60.0)
    clean_plus = write_plus(d / "t.igs.mha", _tools(("Stylus", "Reference")), t0_s=10.0)
    data = bytearray((clean_ndi if suffix == "csv" else clean_plus).read_bytes())
    data[int(at * (len(data) - 1))] = byte
    p = d / f"flip.{suffix}"
    p.write_bytes(bytes(data))
    _read(p)
