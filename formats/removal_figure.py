"""The removal law's figure: the windows it was fitted on and the fitted law, log-log."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lmaps.formats.figures import pyplot, save_png
from lmaps.mapping.removal import LawFit


def removal_law_png(path: str | Path, fit: LawFit, title: str, description: str = "") -> Path:
    """|F| against the material removal rate per window (dots) and ``|F| = c rate^p`` (line)."""
    plt = pyplot()
    law = fit.law
    fig, ax = plt.subplots(figsize=(6.5, 4.0), layout="constrained")
    ax.loglog(fit.rate_mm3_s, fit.force_n, ".", ms=3, alpha=0.35, color="tab:blue",
              label=f"windows of ±{law.window_s * 1e3:.0f} ms ({fit.points})")
    r = np.geomspace(float(fit.rate_mm3_s.min()), float(fit.rate_mm3_s.max()), 50) if fit.points else np.ones(1)
    ax.loglog(r, law.c_n * r**law.p, "-", color="k",
              label=f"|F| = {law.c_n:.3g} N · rate^{law.p:.3g} (log rms {fit.log_rms:.2f})")
    ax.axhline(law.floor_n, color="0.5", ls=":", lw=1.0, label=f"force floor {law.floor_n:g} N")
    ax.set_xlabel("material removal rate (mm³/s, from the known initial environment)")
    ax.set_ylabel("|F| (N, tared)")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    return save_png(fig, path, description)
