"""Synthesis configurations refuse numbers the generators cannot use, naming the key; the
synth commands refuse negative seeds (usage errors) instead of crashing in numpy."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import InputError
from lmaps.synthesis.config import (
    ComplianceConfig,
    MillingConfig,
    PivotConfig,
    validate,
    with_overrides,
)

runner = CliRunner()


def test_defaults_are_valid() -> None:
    for cfg in (MillingConfig(), PivotConfig(), ComplianceConfig()):
        validate(cfg)


@pytest.mark.parametrize(
    ("cfg", "override", "message"),
    [
        (MillingConfig(), {"path": {"layer_step_mm": float("nan")}},
         "path.layer_step_mm must be a positive number, got nan"),
        (MillingConfig(), {"path": {"step_mm": 0.0}}, "path.step_mm must be a positive number"),
        (MillingConfig(), {"force": {"rate_max_hz": float("inf")}}, "force.rate_max_hz"),
        (MillingConfig(), {"robot": {"pose_rate_hz": -250.0}}, "robot.pose_rate_hz"),
        (MillingConfig(), {"block": {"size_mm": [20.0, 0.0, 12.0]}}, "block.size_mm"),
        (MillingConfig(), {"tool": {"tip_offset_mm": [0.0, float("nan"), 1.0]}},
         "tool.tip_offset_mm must be finite numbers"),
        (MillingConfig(), {"audio": {"sample_rate": 0}}, "audio.sample_rate"),
        (MillingConfig(), {"force": {"noise_n": -0.1}}, "force.noise_n must be a non-negative"),
        (MillingConfig(), {"resonance": {"duration_s": [0.9, 0.3]}}, "resonance.duration_s"),
        (MillingConfig(), {"path": {"feed_min_mm_s": 20.0}}, "path.feed_min_mm_s"),
        (PivotConfig(), {"pivot": {"poses": 0}}, "pivot.poses must be at least 6"),
        (PivotConfig(), {"pivot": {"poses": 5}}, "pivot.poses must be at least 6"),
        (ComplianceConfig(), {"approach": {"approaches": 0}},
         "approach.approaches must be at least 1"),
    ],
)
def test_bad_numbers_are_refused_naming_the_key(cfg: object, override: dict[str, object],
                                                message: str) -> None:
    with pytest.raises(InputError, match="synth config: " + message.replace("(", r"\(")):
        with_overrides(cfg, override)


def test_cli_bad_config_is_one_line_exit_2(tmp_path: Path) -> None:
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[path]\nlayer_step_mm = nan\n")
    out = tmp_path / "out"
    res = runner.invoke(app, ["synth", "milling", "-o", str(out), "--config", str(cfg)])
    assert res.exit_code == 2, res.output
    assert "path.layer_step_mm must be a positive number, got nan" in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert not out.exists()


@pytest.mark.parametrize(("kind", "key"), [("pivot", "pivot.poses=0"),
                                           ("compliance", "approach.approaches=0")])
def test_cli_too_few_poses_or_approaches(tmp_path: Path, kind: str, key: str) -> None:
    out = tmp_path / "out"
    res = runner.invoke(app, ["synth", kind, "-o", str(out), "--set", key])
    assert res.exit_code == 2, res.output
    assert "must be at least" in res.output
    assert not out.exists()


@pytest.mark.parametrize("kind", ["milling", "pivot", "compliance"])
def test_negative_seed_is_a_usage_error(tmp_path: Path, kind: str) -> None:
    out = tmp_path / "out"
    res = runner.invoke(app, ["synth", kind, "-o", str(out), "--seed", "-1"])
    assert res.exit_code == 2, res.output
    assert "--seed" in res.output
    assert not out.exists()
