"""Calibration figures as PNG files (matplotlib, Agg, imported when a figure is drawn).

Written atomically (:func:`lmaps.formats._atomic.atomic_path`): a reader never sees a
half-written PNG and a failed plot leaves any old file intact.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lmaps.formats._atomic import atomic_path

if TYPE_CHECKING:
    from lmaps.calibration.compliance import ComplianceEstimate
    from lmaps.calibration.pivot import PivotCalibration

DPI = 120


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path) -> Path:
    plt = _pyplot()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=DPI)
    finally:
        plt.close(fig)
    return Path(path)


def pivot_residuals_png(cal: PivotCalibration, path: str | Path) -> Path:
    """Residual distance per pose; rejected poses in red, the rejection threshold dashed."""
    plt = _pyplot()
    d = cal.distances_mm
    edges = np.arange(d.size + 1) - 0.5
    fig, ax = plt.subplots(figsize=(8, 3.5), layout="constrained")
    # one filled step outline per class, not one rectangle per pose: a recording holds
    # thousands of poses (3650 bars took 3 s to draw, the outline a few ms)
    ax.stairs(np.where(cal.used, d, 0.0), edges, fill=True, color="tab:blue", label="used")
    if cal.rejected.size:
        ax.stairs(np.where(cal.used, 0.0, d), edges, fill=True, color="tab:red", label="rejected")
    if np.isfinite(cal.threshold_mm):
        ax.axhline(cal.threshold_mm, color="k", ls="--", lw=0.8, label="threshold")
    positive = d[d > 0]
    if positive.size and positive.max() > 20 * np.median(positive):
        ax.set_yscale("log")  # outliers would flatten the inliers on a linear axis
    ax.set_xlabel("pose")
    ax.set_ylabel("residual distance (mm)")
    ax.set_title(f"pivot calibration: rms {cal.rms_mm:.3f} mm, {cal.poses_used} poses used")
    ax.legend(loc="upper right")
    return _save(fig, path)


def compliance_fit_png(est: ComplianceEstimate, path: str | Path) -> Path:
    """Deflection against force per tool axis, samples and the fitted line."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), layout="constrained")
    m = est.compliance.matrix_mm_per_n
    for k, ax in enumerate(axes):
        f = est.force_n[:, k]
        ax.scatter(f, est.deflection_mm[:, k], s=4, c=est.approach, cmap="tab20", alpha=0.7)
        if f.size:
            line = np.linspace(f.min(), f.max(), 2)
            ax.plot(line, m[k, k] * line, "k-", lw=1.2, label=f"{m[k, k]:.4f} mm/N")
        r2 = est.r2[k]
        ax.set_title(f"tool {'xyz'[k]}: R\u00b2 {r2:.4f}")
        ax.set_xlabel(f"F{'xyz'[k]} (N)")
        ax.set_ylabel(f"deflection {'xyz'[k]} (mm)")
        ax.legend(loc="best")
    fig.suptitle(f"compliance fit: error {est.error_before_mm.max():.3f} mm before, "
                 f"{est.error_after_mm.max():.3f} mm after")
    return _save(fig, path)
