"""Regression tests of the reader defects the corruption harness found (issue 12), each
through the console entry point in process: one ``error:`` line and exit 3, or with
``--allow-partial`` a session and a ``warning:`` line; never a traceback."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.robustness.cases import SAMPLES, audio_wav, mcap_boundaries
from tests.robustness.harness import Run, run_lmaps, session_arrays

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

RASTER = SAMPLES / "milling-raster" / "recording.mcap"
PIVOT = SAMPLES / "pivot" / "recording.mcap"


def head(src: Path, n: int, dst: Path) -> Path:
    """``head -c n src > dst``."""
    with src.open("rb") as fh:
        dst.write_bytes(fh.read(n))
    return dst


def one_error(r: Run, code: int, *texts: str) -> str:
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert not r.error, r.error
    assert r.code == code, r.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for t in texts:
        assert t in lines[0], lines[0]
    return lines[0]


def _cuts() -> list[int]:
    """The issue's cuts, scaled to this sample (700 kB, 1.5 MB, 3.0 MB and 3.1 MB of a 3.1 MB
    file): inside the first message index, inside the last chunk, in the summary, last byte."""
    size = RASTER.stat().st_size
    return [700_000, 1_500_000, size - 100, size - 1]


@pytest.mark.parametrize("cut", _cuts())
def test_truncated_mcap_is_one_line_not_a_struct_error(cut: int, tmp_path: Path) -> None:
    cut_file = head(RASTER, cut, tmp_path / "cut.mcap")
    out = tmp_path / "s.h5"
    r = run_lmaps("ingest", str(cut_file), "-o", str(out), "--quiet")
    one_error(r, 3, "cut.mcap: truncated", "--allow-partial")
    assert not out.exists()
    r = run_lmaps("inspect", str(cut_file))
    assert r.code == 0 and not r.error, r.stderr + r.error
    assert "problem: " in r.stdout and "truncated" in r.stdout

    r = run_lmaps("ingest", str(cut_file), "-o", str(out), "--quiet", "--allow-partial")
    assert r.code == 0 and not r.error, r.stderr + r.error
    assert any(x.startswith("warning: ") and "truncated" in x for x in r.stderr.splitlines())
    got = session_arrays(out)
    assert all(np.all(np.isfinite(a)) for a in got.values() if a.dtype.kind == "f")


def test_truncation_in_the_summary_loses_no_message(tmp_path: Path) -> None:
    """Cut inside the summary section (after DataEnd): every message is read, and the
    warning says so rather than claiming that messages were lost."""
    starts, _ = mcap_boundaries(PIVOT)
    cut_file = head(PIVOT, starts[-1] - 20, tmp_path / "cut.mcap")
    ref, out = tmp_path / "ref.h5", tmp_path / "s.h5"
    assert run_lmaps("ingest", str(PIVOT), "-o", str(ref), "--quiet").code == 0
    r = run_lmaps("ingest", str(cut_file), "-o", str(out), "--quiet", "--allow-partial")
    assert r.code == 0, r.stderr + r.error
    assert "no message was lost" in r.stderr
    a, b = session_arrays(ref), session_arrays(out)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_cut_before_any_channel_says_truncated_not_nothing_to_ingest(tmp_path: Path) -> None:
    """300 kB of the sample lies inside its first chunk, which holds the channel records:
    nothing is readable, and the error says why (it said 'nothing to ingest')."""
    cut_file = head(RASTER, 300_000, tmp_path / "cut.mcap")
    for partial in ([], ["--allow-partial"]):
        r = run_lmaps("ingest", str(cut_file), "-o", str(tmp_path / "s.h5"), "--quiet", *partial)
        line = one_error(r, 3, "cut.mcap: truncated", "no topic was read")
        assert "nothing to ingest" not in line
    one_error(run_lmaps("inspect", str(cut_file)), 3, "truncated", "no topic was read")


def test_record_cut_at_its_header_is_named_by_offset(tmp_path: Path) -> None:
    """A cut one byte into a record header (the struct.error of reading a u64 length)."""
    starts, chunks = mcap_boundaries(PIVOT)
    after_chunk = starts[starts.index(chunks[0]) + 1]
    cut_file = head(PIVOT, after_chunk + 3, tmp_path / "cut.mcap")
    one_error(run_lmaps("ingest", str(cut_file), "-o", str(tmp_path / "s.h5"), "--quiet"), 3,
              "truncated")


def test_damaged_summary_is_not_trusted(tmp_path: Path) -> None:
    """A flipped byte in a topic name in the summary section: the summary fails its CRC, so
    topics come from a scan of the data (rosbags would have read the damaged name)."""
    data = bytearray(PIVOT.read_bytes())
    summary_start = int.from_bytes(data[-8 - 20:-8 - 12], "little")
    at = data.index(b"/ft_sensor/wrench", summary_start)
    data[at + 1] ^= 0x20  # '/Ft_sensor/wrench'
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = run_lmaps("inspect", str(bad))
    assert r.code == 0 and not r.error, r.stderr + r.error
    assert "/ft_sensor/wrench" in r.stdout and "/Ft_sensor" not in r.stdout
    assert "summary section fails its CRC" in r.stdout
    one_error(run_lmaps("ingest", str(bad), "-o", str(tmp_path / "s.h5"), "--quiet"), 3,
              "summary section fails its CRC", "--allow-partial")
    r = run_lmaps("ingest", str(bad), "-o", str(tmp_path / "s.h5"), "--quiet", "--allow-partial")
    assert r.code == 0, r.stderr + r.error


def test_truncated_wav_is_refused_not_silently_shorter(tmp_path: Path) -> None:
    """libsndfile gives the frames a truncated WAV still holds; the header says more."""
    wav = tmp_path / "a.wav"
    audio_wav(wav)
    cut = tmp_path / "cut" / "a.wav"
    cut.parent.mkdir()
    shutil.copy(wav.with_name("a.wav.json"), cut.with_name("a.wav.json"))
    head(wav, wav.stat().st_size * 3 // 8, cut)
    one_error(run_lmaps("inspect", str(cut)), 3, "a.wav: truncated", "bytes of samples")
    one_error(run_lmaps("ingest", str(cut), "-o", str(tmp_path / "s.h5"), "--quiet"), 3,
              "truncated")
    assert run_lmaps("ingest", str(wav), "-o", str(tmp_path / "s.h5"), "--quiet").code == 0


def test_unreadable_metadata_yaml_is_one_line(tmp_path: Path) -> None:
    """A damaged metadata.yaml: the YAML parser's message spans several lines; the error and
    the --allow-partial warning are one line each."""
    from tests.formats.ros_fixtures import random_stream, write_rosbag

    t, force, torque, pos, quat = random_stream(20, seed=1)
    bag = tmp_path / "bag"
    write_rosbag(bag, {"t": t, "force": force, "torque": torque, "pos": pos, "quat": quat},
                 ros1=False, storage="mcap")
    meta = bag / "metadata.yaml"
    meta.write_bytes(meta.read_bytes()[:200])
    one_error(run_lmaps("ingest", str(bag), "-o", str(tmp_path / "s.h5"), "--quiet"), 3,
              "Could not load YAML")
    r = run_lmaps("ingest", str(bag), "-o", str(tmp_path / "s.h5"), "--quiet", "--allow-partial")
    assert r.code == 0, r.stderr + r.error
    assert all(x.startswith("warning: ") for x in r.stderr.splitlines() if x.strip()), r.stderr
