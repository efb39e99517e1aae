"""Round trips of the compliance file."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from calib_truth import TOOL_OFFSET, approach_logs

from lmaps.calibration.compliance import Compliance, ComplianceEstimate
from lmaps.calibration.tool import ToolModel
from lmaps.errors import FormatError
from lmaps.formats.compliance_file import (
    read_compliance,
    read_compliance_file,
    write_compliance,
)
from lmaps.formats.provenance import Provenance


def test_compliance_file_round_trip_keeps_the_fit(tmp_path: Path) -> None:
    force, poses, _ = approach_logs(approaches=4, position_noise_mm=0.002)
    est = ComplianceEstimate.from_logs(force, poses, tool=ToolModel(TOOL_OFFSET))
    path = tmp_path / "c.h5"
    write_compliance(path, est.compliance, Provenance("t", {"f_max_n": 30.0}), est)
    cf = read_compliance_file(path)
    assert cf.compliance.model == "diagonal"
    np.testing.assert_array_equal(cf.compliance.matrix_mm_per_n, est.compliance.matrix_mm_per_n)
    back = cf.estimate
    assert back is not None
    for name in ("std_mm_per_n", "force_n", "deflection_mm", "residual_mm", "approach",
                 "contact_mm", "error_before_mm", "error_after_mm", "used_approaches",
                 "contact_t_ns"):
        np.testing.assert_array_equal(getattr(back, name), getattr(est, name), err_msg=name)
    np.testing.assert_array_equal(back.approaches.start, est.approaches.start)
    np.testing.assert_array_equal(back.r2, est.r2)
    assert back.approaches.contact_threshold_n == est.approaches.contact_threshold_n
    assert cf.provenance.parameters == {"f_max_n": 30.0}
    with h5py.File(path) as f:
        assert f["matrix_mm_per_n"].attrs["units"] == "mm/N"
        assert "R_flange_in_base" in f.attrs["deflection_model"]


def test_full_model_without_fit_round_trip(tmp_path: Path) -> None:
    m = np.arange(9.0).reshape(3, 3) * 1e-3
    path = tmp_path / "c.h5"
    write_compliance(path, Compliance(m, "full"), Provenance("t"))
    cf = read_compliance_file(path)
    assert cf.estimate is None and cf.compliance.model == "full"
    np.testing.assert_array_equal(read_compliance(path).matrix_mm_per_n, m)


def test_newer_compliance_version_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "c.h5"
    write_compliance(path, Compliance.per_axis([0.1, 0.1, 0.1]), Provenance("t"))
    with h5py.File(path, "a") as f:
        f.attrs["lmaps_format_version"] = 2
    with pytest.raises(FormatError, match="newer"):
        read_compliance(path)
