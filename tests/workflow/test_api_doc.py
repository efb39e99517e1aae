"""docs/api.md is a notebook session: its Python blocks run, in order, in one namespace."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow  # ingest, calibrate, train, build and the whole pipeline: ~15 s

ROOT = Path(__file__).resolve().parents[2]


def test_the_api_session_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S)
    assert len(blocks) >= 7
    (tmp_path / "sample_data").symlink_to(ROOT / "sample_data")
    cwd = Path.cwd()
    os.chdir(tmp_path)
    try:
        namespace: dict[str, object] = {}
        for block in blocks:
            exec(compile(block, "docs/api.md", "exec"), namespace)
    finally:
        os.chdir(cwd)
    printed = capsys.readouterr().out
    assert "lmaps ingest sample_data/pivot/recording.mcap -o work/pivot.h5" in printed
    assert "PTM " in printed and (tmp_path / "work" / "pipeline" / "report.html").is_file()
    # Against independent truth: the synthetic tip offset, and the map's TFM against the final truth.
    from lmaps.formats.truth_file import read_truth

    true_tip = read_truth(ROOT / "sample_data" / "pivot" / "truth.h5").tip_offset_mm
    tool: Any = namespace["tool"]
    assert max(abs(a - b) for a, b in zip(tool.tip_offset_mm, true_tip, strict=True)) < 0.05
    tfm: Any = namespace["tfm_score"]
    # No compliance correction in this session: the pipeline's ablation without it gives 79.7 %.
    assert tfm.correct / (tfm.correct + tfm.incorrect) > 0.75
    # the notebook's removal view is the pipeline's: the same law (fitted on the same recording)
    view: Any = namespace["view"]
    result: Any = namespace["result"]
    assert "voxels read as bone emptied" in printed and view.emptied == result.session("milling-raster").removal.emptied
