"""Figures as PNG files (matplotlib, Agg): the shared colours, saving, confusion matrices,
and the older map-figure entry points (now drawn by :mod:`lmaps.formats.plot_map`).

Colours as in the paper: blue empty (C0), yellow bone (CB), red dura (CD); unknown (C?) is
white in exports and light grey in figures. Classifier classes (off, air, motion, milling,
resonance) have fixed colours too, so that a class looks the same in every figure.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.formats._atomic import atomic_path
from lmaps.mapping.labels import LabelTable

_NAMED = {"unknown": "#ffffff", "empty": "#3b6fd6", "bone": "#f2c12e", "dura": "#d62f2f"}
_OTHERS = ["#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#17becf"]
# classifier classes and contact states (timelines); unknown is grey there, not white
_CLASSES = {"unknown": "#d9d9d9", "off": "#555555", "air": "#9ecae1", "motion": "#9467bd",
            "milling": "#2ca02c", "resonance": "#e377c2"}
DPI = 110


def label_colours(labels: LabelTable) -> list[str]:
    """One colour per label code of a map's label table (hex)."""
    extra = iter(_OTHERS * 40)
    return [_NAMED.get(n, next(extra)) for n in labels.names]


def colour_of(name: str, index: int = 0) -> str:
    """The colour of a label or class name; an unnamed one takes the ``index``-th spare."""
    return _NAMED.get(name) or _CLASSES.get(name) or _OTHERS[index % len(_OTHERS)]


def name_colours(names: Iterable[str]) -> dict[str, str]:
    """Colours for names in order of first appearance (spares assigned in that order)."""
    out: dict[str, str] = {}
    spare = 0
    for n in names:
        if n in out:
            continue
        if n in _NAMED or n in _CLASSES:
            out[n] = colour_of(n)
        else:
            out[n] = _OTHERS[spare % len(_OTHERS)]
            spare += 1
    if out.get("unknown") == _NAMED["unknown"]:
        out["unknown"] = _CLASSES["unknown"]
    return out


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig: Any, path: str | Path, description: str = "") -> Path:
    """Write ``fig`` as a PNG atomically and close it; ``description`` (e.g. the command line
    that drew it) goes into the PNG's text chunk."""
    from lmaps import __version__

    path = Path(path)
    meta = {"Software": f"lmaps {__version__}"}
    if description:
        meta["Description"] = description
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=DPI, metadata=meta)
    finally:
        pyplot().close(fig)
    return path


def slices_png(
    path: str | Path,
    panels: dict[str, NDArray[np.uint8]],
    labels: LabelTable,
    *,
    axis: int = 1,
    index: int | None = None,
    voxel_mm: float = 1.0,
    origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    title: str = "",
) -> Path:
    """One slice normal to ``axis`` (default: the middle x-z plane, index ``n // 2``) of each
    label volume, side by side, in mm from ``origin_mm`` (give the grid's origin for
    base-frame coordinates); :func:`lmaps.formats.plot_map.map_slices_figure` draws it."""
    from lmaps.formats.plot_map import MapPanel, SliceSpec, map_slices_png
    from lmaps.mapping.grid import Grid

    first = next(iter(panels.values()))
    spec = SliceSpec(axis, first.shape[axis] // 2 if index is None else index)
    items = [MapPanel(n, v, Grid(origin_mm, voxel_mm, v.shape)) for n, v in panels.items()]
    return map_slices_png(path, items, labels, [spec], title=title)


def views3d_png(
    path: str | Path,
    panels: dict[str, NDArray[np.uint8]],
    labels: LabelTable,
    *,
    voxel_mm: float = 1.0,
    origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    title: str = "",
) -> Path:
    """A 3-D view of the label surfaces of each volume, all from the same perspective, in mm
    from ``origin_mm`` (see :func:`lmaps.formats.plot_map.map_3d_figure`)."""
    from lmaps.formats.plot_map import MapPanel, map_3d_png
    from lmaps.mapping.grid import Grid

    items = [MapPanel(n, v, Grid(origin_mm, voxel_mm, v.shape)) for n, v in panels.items()]
    return map_3d_png(path, items, labels, title=title)


def confusion_png(path: str | Path, confusion: NDArray[np.int64], names: list[str], title: str) -> Path:
    """A confusion matrix (rows truth, columns predicted) with counts and row shares."""
    plt = pyplot()
    c = np.asarray(confusion, dtype=float)
    share = c / np.maximum(c.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(0.8 * len(names) + 1.6, 0.7 * len(names) + 1.3), layout="constrained")
    ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for i in range(c.shape[0]):
        for j in range(c.shape[1]):
            ax.text(
                j,
                i,
                f"{int(c[i, j])}\n{share[i, j]:.0%}",
                ha="center",
                va="center",
                fontsize=8,
                color="white" if share[i, j] > 0.6 else "black",
            )
    ax.set_xticks(range(len(names)), names, rotation=30, fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("truth")
    ax.set_title(title, fontsize=10)
    return save_png(fig, path)


def coverage_png(
    path: str | Path,
    t_s: Any,
    known: Any,
    by_first_label: dict[str, Any],
    *,
    xlabel: str,
    title: str = "",
) -> Path:
    """The map's coverage over time: voxels known so far (black) and, per label, the known
    voxels whose first label was that one (the label's colour), against time (s)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9.0, 3.4), layout="constrained")
    ax.plot(t_s, known, color="black", lw=1.6, label="all known voxels")
    for i, (name, counts) in enumerate(by_first_label.items()):
        ax.plot(t_s, counts, color=colour_of(name, i), lw=1.2, label=f"first seen as {name}")
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel("known voxels", fontsize=9)
    ax.tick_params(labelsize=8)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return save_png(fig, path)
