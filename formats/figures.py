"""Figures as PNG files (matplotlib, Agg): map slices and 3-D views like the paper's Fig. 6.

Colours as in the paper: blue empty (C0), yellow bone (CB), red dura (CD); unknown (C?) is
not shown (white in slices).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.formats._atomic import atomic_path
from lmaps.mapping.labels import LabelTable

_NAMED = {"unknown": "#ffffff", "empty": "#3b6fd6", "bone": "#f2c12e", "dura": "#d62f2f"}
_OTHERS = ["#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#17becf"]


def label_colours(labels: LabelTable) -> list[str]:
    extra = iter(_OTHERS * 40)
    return [_NAMED.get(n, next(extra)) for n in labels.names]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")


def slices_png(
    path: str | Path,
    panels: dict[str, NDArray[np.uint8]],
    labels: LabelTable,
    *,
    axis: int = 1,
    index: int | None = None,
    voxel_mm: float = 1.0,
    title: str = "",
) -> Path:
    """One vertical slice (default: the middle x-z plane) of each label volume, side by side."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    plt = _pyplot()
    colours = label_colours(labels)
    cmap = ListedColormap(colours)
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.4), squeeze=False, layout="constrained")
    for ax, (name, vol) in zip(axes[0], panels.items(), strict=True):
        k = vol.shape[axis] // 2 if index is None else index
        sl = np.take(vol, k, axis=axis)  # (a, z)
        ext = (0, sl.shape[0] * voxel_mm, 0, sl.shape[1] * voxel_mm)
        ax.imshow(
            sl.T,
            origin="lower",
            cmap=cmap,
            vmin=-0.5,
            vmax=len(colours) - 0.5,
            extent=ext,
            interpolation="nearest",
        )
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("x (mm)" if axis != 0 else "y (mm)")
        ax.set_ylabel("z (mm)")
    handles = [Patch(color=c, label=n) for n, c in zip(labels.names, colours, strict=True) if n != "unknown"]
    fig.legend(
        handles=handles,
        loc="lower center",
        ncol=len(handles),
        fontsize=8,
        frameon=False,
        bbox_to_anchor=(0.5, -0.06),
    )
    if title:
        fig.suptitle(title, fontsize=11)
    path = Path(path)
    _save(fig, path)
    plt.close(fig)
    return path


def surface(vol: NDArray[np.uint8]) -> NDArray[np.bool_]:
    """Known voxels with a 6-neighbour of another label (or outside the grid): what a
    viewer can see of each region."""
    padded = np.pad(vol, 1, constant_values=255)
    core = padded[1:-1, 1:-1, 1:-1]
    edge = np.zeros(vol.shape, dtype=bool)
    for axis in range(3):
        for shift in (1, -1):
            edge |= np.roll(padded, shift, axis=axis)[1:-1, 1:-1, 1:-1] != core
    visible: NDArray[np.bool_] = edge & (vol > 0)
    return visible


def views3d_png(
    path: str | Path,
    panels: dict[str, NDArray[np.uint8]],
    labels: LabelTable,
    *,
    voxel_mm: float = 1.0,
    title: str = "",
    max_points: int = 40_000,
) -> Path:
    """A 3-D view of every known voxel of each volume, all from the same perspective; empty
    voxels are drawn faint so that the occupied ones stay visible."""
    plt = _pyplot()
    colours = np.array(label_colours(labels))
    fig = plt.figure(figsize=(3.4 * len(panels), 3.6))
    rng = np.random.default_rng(0)
    for i, (name, vol) in enumerate(panels.items()):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        idx = np.argwhere(surface(vol))
        if idx.shape[0] > max_points:  # keep the figure quick: a random subset of voxels
            idx = idx[rng.choice(idx.shape[0], max_points, replace=False)]
        code = vol[tuple(idx.T)]
        xyz = (idx + 0.5) * voxel_mm
        empty = code == 1
        for mask, alpha, size in ((empty, 0.03, 2), (~empty, 0.9, 4)):
            if mask.any():
                ax.scatter(
                    xyz[mask, 0],
                    xyz[mask, 1],
                    xyz[mask, 2],
                    c=colours[code[mask]],
                    s=size,
                    alpha=alpha,
                    marker="s",
                    linewidths=0,
                    depthshade=False,
                )
        ax.set_title(name, fontsize=10)
        ax.set_xlim(0, vol.shape[0] * voxel_mm)
        ax.set_ylim(0, vol.shape[1] * voxel_mm)
        ax.set_zlim(0, vol.shape[2] * voxel_mm)
        ax.view_init(elev=22, azim=-60)
        ax.tick_params(labelsize=6)
    if title:
        fig.suptitle(title, fontsize=11)
    path = Path(path)
    _save(fig, path)
    plt.close(fig)
    return path


def confusion_png(path: str | Path, confusion: NDArray[np.int64], names: list[str], title: str) -> Path:
    """A confusion matrix (rows truth, columns predicted) with counts and row shares."""
    plt = _pyplot()
    c = np.asarray(confusion, dtype=float)
    share = c / np.maximum(c.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(1.1 * len(names) + 1.5, 1.0 * len(names) + 1.2))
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
    path = Path(path)
    _save(fig, path)
    plt.close(fig)
    return path
