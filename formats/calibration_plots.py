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
    thr = float(cal.threshold_mm)
    if np.isfinite(thr):
        ax.axhline(thr, color="k", ls="--", lw=1.0, label=f"rejection threshold {thr:.3g} mm")
    positive = d[d > 0]
    top = max(float(d.max()) if d.size else 0.0, thr if np.isfinite(thr) else 0.0)
    if positive.size and positive.max() > 20 * np.median(positive):
        ax.set_yscale("log")  # outliers would flatten the inliers on a linear axis
        ax.set_ylim(float(positive.min()) / 2, top * 3)
    elif top > 0:
        # headroom above the threshold and the tallest bar, so that neither lies on the frame
        # and the legend has room above the bars
        ax.set_ylim(0.0, top * 1.35)
    ax.set_xlabel("pose")
    ax.set_ylabel("residual distance (mm)")
    ax.set_title(f"pivot calibration: rms {cal.rms_mm:.3f} mm, {cal.poses_used} poses used")
    ax.legend(loc="upper right", ncol=3, fontsize=9)
    return _save(fig, path)


def compliance_fit_png(est: ComplianceEstimate, path: str | Path) -> Path:
    """Deflection against force per tool axis, samples and the fitted line."""
    plt = _pyplot()
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), layout="constrained")
    m = est.compliance.matrix_mm_per_n
    approaches = np.unique(est.approach)
    cmap = plt.get_cmap("tab20")
    colours = {int(a): cmap(i % 20) for i, a in enumerate(approaches.tolist())}
    point_colours = [colours[int(a)] for a in est.approach.tolist()]
    for k, ax in enumerate(axes):
        f = est.force_n[:, k]
        ax.scatter(f, est.deflection_mm[:, k], s=4, c=point_colours, alpha=0.7)
        if f.size:
            line = np.linspace(f.min(), f.max(), 2)
            ax.plot(line, m[k, k] * line, "k-", lw=1.2, label=f"fit {m[k, k]:.3g} mm/N")
        r2 = est.r2[k]
        ax.set_title(f"tool {'xyz'[k]}: R\u00b2 {r2:.4f}")
        ax.set_xlabel(f"F{'xyz'[k]} (N, tool frame)")
        ax.set_ylabel(f"deflection {'xyz'[k]} (mm)")
        ax.legend(loc="best", fontsize=8)
    # one colour per approach (contact episode); named once for the figure
    shown = approaches[:20].tolist()
    handles = [Line2D([], [], ls="", marker="o", ms=4, color=colours[int(a)], label=f"approach {int(a) + 1}")
               for a in shown]
    more = f" (+{approaches.size - len(shown)} more)" if approaches.size > len(shown) else ""
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 10), fontsize=8,
                   frameon=False, title=f"samples coloured by approach{more}", title_fontsize=8)
    fig.suptitle(f"compliance fit: error {est.error_before_mm.max():.3f} mm before, "
                 f"{est.error_after_mm.max():.3f} mm after")
    return _save(fig, path)
