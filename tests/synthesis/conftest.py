"""Small synthetic sessions shared by the synthesis tests (built once per test session)."""

from __future__ import annotations

import pytest

from lmaps.synthesis.calibration_sessions import compliance_session, pivot_session
from lmaps.synthesis.config import ComplianceConfig, MillingConfig, PivotConfig, with_overrides
from lmaps.synthesis.milling import milling_session
from lmaps.synthesis.records import SynthSession

#: a short raster through air, bone and dura (about 10 s)
SMALL_MILLING = {
    "path": {"lower_mm": [8.0, 8.0, 6.5], "upper_mm": [12.0, 9.7, 11.0], "layer_step_mm": 1.5,
             "feed_min_mm_s": 5.0, "feed_max_mm_s": 12.0},
    "resonance": {"rate_per_s": 0.3},
}


def small_milling_config() -> MillingConfig:
    return with_overrides(MillingConfig(), SMALL_MILLING)


@pytest.fixture(scope="session")
def milling() -> SynthSession:
    return milling_session(small_milling_config(), seed=7)


@pytest.fixture(scope="session")
def pivot() -> SynthSession:
    return pivot_session(PivotConfig(), seed=3)


@pytest.fixture(scope="session")
def compliance() -> SynthSession:
    return compliance_session(ComplianceConfig(), seed=4)
