"""`lmaps inspect` of a damaged audio file reports the damage as ingest does (cheaply: it
reads the last block only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import FormatError
from lmaps.formats.audio_file import audio_info, check_end

runner = CliRunner()


def _flac(path: Path, seconds: float = 3.0) -> Path:
    x = np.random.default_rng(0).normal(0.0, 0.1, int(44100 * seconds)).astype(np.float32)
    sf.write(str(path), x, 44100, subtype="PCM_16", format="FLAC")
    return path


def _truncated(tmp_path: Path) -> Path:
    full = _flac(tmp_path / "full.flac").read_bytes()
    path = tmp_path / "trunc.flac"
    path.write_bytes(full[: len(full) // 2])
    return path


def test_inspect_refuses_a_truncated_flac(tmp_path: Path) -> None:
    path = _truncated(tmp_path)
    before = path.read_bytes()
    res = runner.invoke(app, ["inspect", str(path)])
    assert res.exit_code == 3, res.output
    assert "truncated" in res.output and str(path) in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert path.read_bytes() == before  # inputs are never modified
    # ingest agrees that the file is damaged
    res = runner.invoke(app, ["ingest", str(path), "-o", str(tmp_path / "s.h5"), "--start", "0"])
    assert res.exit_code == 3, res.output


def test_inspect_of_a_whole_flac_still_works(tmp_path: Path) -> None:
    path = _flac(tmp_path / "full.flac")
    res = runner.invoke(app, ["inspect", str(path)])
    assert res.exit_code == 0, res.output
    assert "132300" in res.stdout


def test_check_end_reads_only_the_last_block(tmp_path: Path) -> None:
    check_end(audio_info(_flac(tmp_path / "ok.flac")))
    with pytest.raises(FormatError, match="truncated"):
        check_end(audio_info(_truncated(tmp_path)))
