"""The power-control timeline of ``lmaps navigate replay`` as a PNG (the pipeline report's figure)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.formats.figures import pyplot, save_png

STATE_COLOURS = {"FULL": "#2ca02c", "REDUCED": "#f2c12e", "OFF": "#d62f2f"}
MAX_POINTS = 4000  # per curve: a long recording is drawn from its per-bin extremes
CLIP_MM = 10.0  # clearances beyond this are drawn at it (the margins are a few mm)


def _bins(n: int) -> NDArray[np.int64]:
    """Starts of at most MAX_POINTS equal bins over n samples."""
    return np.unique(np.linspace(0, n, min(n, MAX_POINTS) + 1).astype(np.int64)[:-1])


def decisions_png(
    path: str | Path,
    t_s: NDArray[np.float64],
    state: NDArray[np.uint8],
    state_names: tuple[str, ...],
    risk_clearance_mm: NDArray[np.float64],
    entry_t_s: NDArray[np.float64],
    entry_prevented: NDArray[np.bool_],
    *,
    safety_mm: float,
    warning_mm: float,
    xlabel: str,
    title: str = "",
) -> Path:
    """Top: the held state over time (each bin coloured by its most restrictive state: the
    lowest code, as :class:`lmaps.navigation.control.PowerState` orders them). Bottom: the
    risk clearance (its minimum per bin, clipped at CLIP_MM), the margins, and the risk
    entries (prevented: OFF the pose before)."""
    plt = pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9.0, 3.8), sharex=True, layout="constrained", height_ratios=(1, 3))
    n = t_s.size
    if n:
        starts = _bins(n)
        worst = np.minimum.reduceat(state, starts)
        edges = np.r_[t_s[starts], t_s[-1]]
        for code, name in enumerate(state_names):
            on = worst == code
            if on.any():
                top.bar(
                    edges[:-1][on],
                    1.0,
                    width=np.diff(edges)[on],
                    align="edge",
                    color=STATE_COLOURS.get(name, "#7f7f7f"),
                    label=name,
                    linewidth=0,
                )
        clear = np.where(np.isfinite(risk_clearance_mm), risk_clearance_mm, CLIP_MM)
        low = np.minimum.reduceat(np.minimum(clear, CLIP_MM), starts)
        bottom.plot(t_s[starts], low, color="black", lw=0.9, label="risk clearance (min per bin)")
    bottom.axhline(safety_mm, color=STATE_COLOURS["OFF"], lw=1.0, ls="--", label=f"safety {safety_mm:g} mm")
    bottom.axhline(warning_mm, color=STATE_COLOURS["REDUCED"], lw=1.0, ls="--", label=f"warning {warning_mm:g} mm")
    if entry_t_s.size:
        y = np.full(entry_t_s.size, 0.0)
        bottom.scatter(
            entry_t_s[entry_prevented],
            y[entry_prevented],
            marker="v",
            s=18,
            color="#555555",
            label="risk entry, prevented",
            zorder=3,
        )
        bottom.scatter(
            entry_t_s[~entry_prevented],
            y[~entry_prevented],
            marker="x",
            s=22,
            color=STATE_COLOURS["OFF"],
            label="risk entry, not prevented",
            zorder=3,
        )
    top.set_yticks([])
    top.legend(loc="upper left", fontsize=7, frameon=False, ncol=3, bbox_to_anchor=(0.0, 1.6))
    bottom.set_ylabel(f"mm (clipped at {CLIP_MM:g})", fontsize=9)
    bottom.set_xlabel(xlabel, fontsize=9)
    bottom.tick_params(labelsize=8)
    bottom.grid(alpha=0.3)
    bottom.legend(loc="upper right", fontsize=7, frameon=False)
    if title:
        top.set_title(title, fontsize=10, pad=18)
    return save_png(fig, path)
