"""Map figures: label slices and 3-D label surfaces in the map's base-frame millimetres.

Coordinates are those ``lmaps map query --at`` takes: voxel ``i`` covers
``origin + voxel * [i, i + 1)`` mm, its centre at ``origin + (i + 0.5) * voxel``; a slice's
image spans the voxels' edges, so a pixel's centre is a voxel's centre. Every figure has
axis labels in mm and one legend patch per label present. The 3-D view draws each label's
surface (marching cubes of scikit-image, one ``Poly3DCollection`` per label), not points.

The ``*_figure`` functions return the matplotlib figure (tests inspect it); the ``*_png``
functions write it atomically.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.formats.figures import label_colours, pyplot, save_png
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN, LabelTable

__all__ = [
    "AXES",
    "MapPanel",
    "SliceSpec",
    "default_slice",
    "map_3d_figure",
    "map_3d_png",
    "map_slices_figure",
    "map_slices_png",
    "slice_index",
]

AXES = "xyz"
UNKNOWN_COLOUR = "#d9d9d9"  # light grey: not observed (white would vanish into the page)
_EMPTY_ALPHA = 0.12  # empty space drawn faint so that the occupied surfaces inside stay visible
_MAX_FACES = 60_000  # per panel; beyond it the surfaces are computed on a coarser step


@dataclass(frozen=True)
class MapPanel:
    """One label volume to draw. volume : (nx, ny, nz) uint8 label codes on ``grid``."""

    name: str
    volume: NDArray[np.uint8]
    grid: Grid


@dataclass(frozen=True)
class SliceSpec:
    """A plane normal to ``axis`` (0 x, 1 y, 2 z) through the voxels of index ``index``."""

    axis: int
    index: int

    def position_mm(self, grid: Grid) -> float:
        """The plane's coordinate (mm, base frame): the centre of its voxels."""
        return grid.origin_mm[self.axis] + (self.index + 0.5) * grid.voxel_mm

    def describe(self, grid: Grid) -> str:
        return f"{AXES[self.axis]} = {self.position_mm(grid):.6g} mm"


def slice_index(grid: Grid, axis: int, mm: float) -> int:
    """The index of the voxel layer containing coordinate ``mm`` along ``axis``; refuses a
    coordinate outside the grid, naming its range."""
    lo = grid.origin_mm[axis]
    hi = lo + grid.shape[axis] * grid.voxel_mm
    if not (np.isfinite(mm) and lo <= mm < hi):
        raise InputError(
            f"--slice {AXES[axis]}={mm:g}: outside the map's grid, which spans {AXES[axis]} "
            f"{lo:g} .. {hi:g} mm (base frame)"
        )
    return min(math.floor((mm - lo) / grid.voxel_mm), grid.shape[axis] - 1)


def default_slice(volume: NDArray[np.uint8], axis: int = 1) -> SliceSpec:
    """The middle of the known voxels along ``axis`` (the grid's middle if none is known)."""
    other = tuple(a for a in range(3) if a != axis)
    known = np.flatnonzero(np.any(volume != UNKNOWN, axis=other))
    k = (int(known[0]) + int(known[-1])) // 2 if known.size else volume.shape[axis] // 2
    return SliceSpec(axis, k)


def _in_plane(axis: int) -> tuple[int, int]:
    u, v = (a for a in range(3) if a != axis)
    return u, v


def _slice_colours(labels: LabelTable) -> list[str]:
    return [UNKNOWN_COLOUR if c == UNKNOWN else x for c, x in enumerate(label_colours(labels))]


def _legend(fig: Any, labels: LabelTable, codes: Sequence[int], colours: Sequence[str]) -> Any:
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=colours[c], edgecolor="0.4", lw=0.5, label=labels.names[c]) for c in codes]
    return fig.legend(handles=handles, loc="outside lower center", ncol=max(min(len(handles), 6), 1), fontsize=8,
                      frameon=False, title="labels", title_fontsize=8,
                      borderpad=1.0)  # clear of the x-axis labels above it


def map_slices_figure(
    panels: Sequence[MapPanel],
    labels: LabelTable,
    slices: Sequence[SliceSpec],
    *,
    title: str = "",
) -> Any:
    """A grid of slices: one row per slice, one column per panel, each image in base-frame
    mm (the extent of its voxels' edges), equal aspect, and one legend of every label shown."""
    from matplotlib.colors import ListedColormap
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    colours = _slice_colours(labels)
    cmap = ListedColormap(colours)
    # one panel: its slices side by side; several: one row per slice, one column per panel
    side = len(panels) == 1
    nr, nc = (1, len(slices)) if side else (len(slices), len(panels))
    sizes = [_slice_size(p.grid, s.axis) for p in panels for s in slices]
    aspect = max(h / max(w, 1e-9) for w, h in sizes)
    width = max(3.3 * nc, 6.0)
    height = min(3.0 * nr * aspect, 12.0) + 1.3
    fig, axes = plt.subplots(nr, nc, figsize=(width, height), squeeze=False, layout="constrained")
    present: set[int] = set()
    for c, panel in enumerate(panels):
        g = panel.grid
        for r, s in enumerate(slices):
            ax = axes[0][r] if side else axes[r][c]
            sl = np.take(panel.volume, min(s.index, panel.volume.shape[s.axis] - 1), axis=s.axis)
            u, v = _in_plane(s.axis)
            o, vox = g.origin_mm, g.voxel_mm
            ext = (o[u], o[u] + sl.shape[0] * vox, o[v], o[v] + sl.shape[1] * vox)
            ax.imshow(sl.T, origin="lower", cmap=cmap, vmin=-0.5, vmax=len(colours) - 0.5, extent=ext,
                      interpolation="nearest")
            present.update(int(x) for x in np.unique(sl))
            ax.set_xlabel(f"{AXES[u]} (mm)", fontsize=9)
            ax.set_ylabel(f"{AXES[v]} (mm)", fontsize=9)
            ax.tick_params(labelsize=7)
            ax.xaxis.set_major_locator(MaxNLocator(nbins=5))
            ax.yaxis.set_major_locator(MaxNLocator(nbins=5))
            where = s.describe(g)
            ax.set_title(f"{panel.name}\n{where}" if panel.name else where, fontsize=9)
    _legend(fig, labels, sorted(present), colours)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _slice_size(grid: Grid, axis: int) -> tuple[float, float]:
    u, v = _in_plane(axis)
    return grid.shape[u] * grid.voxel_mm, grid.shape[v] * grid.voxel_mm


def map_slices_png(path: str | Path, panels: Sequence[MapPanel], labels: LabelTable,
                   slices: Sequence[SliceSpec], *, title: str = "", description: str = "") -> Path:
    """Write :func:`map_slices_figure` as a PNG (``description``: stored in the PNG's text)."""
    return save_png(map_slices_figure(panels, labels, slices, title=title), path, description)


def label_surface(mask: NDArray[np.bool_], grid: Grid, step: int = 1) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The closed surface around the voxels of ``mask`` (marching cubes at level 0.5 of the
    mask padded with a layer of zeros), as (V, 3) vertices in base-frame mm and (F, 3) faces.
    The surface runs through the faces between voxels, half a voxel from the centres."""
    from skimage.measure import marching_cubes

    padded = np.pad(mask.astype(np.float32), 1)
    verts, faces, _, _ = marching_cubes(  # type: ignore[no-untyped-call]
        padded, level=0.5, step_size=step, allow_degenerate=False
    )
    world = np.asarray(grid.origin_mm) + (verts - 1.0 + 0.5) * grid.voxel_mm
    return world.astype(np.float64), np.asarray(faces, dtype=np.int64)


def _surface_step(volume: NDArray[np.uint8]) -> int:
    """A marching-cubes step that keeps about ``_MAX_FACES`` triangles: the label boundary
    area (voxel faces between different labels) sets the count, two triangles per face."""
    faces = sum(int(np.count_nonzero(np.diff(volume, axis=a))) for a in range(3)) * 2
    return max(1, math.ceil(math.sqrt(faces / _MAX_FACES)))


def map_3d_figure(panels: Sequence[MapPanel], labels: LabelTable, *, title: str = "",
                  cut: SliceSpec | None = None, elev: float = 24.0, azim: float = -58.0) -> Any:
    """One 3-D view per panel, all from the same perspective: each known label's surface as a
    shaded ``Poly3DCollection`` (empty space faint), axes in base-frame mm, and a legend.
    ``cut``: leave out the voxels below that plane (index < cut.index along its axis, the
    side facing the viewer for y), so that the inside shows in section."""
    from matplotlib.colors import LightSource
    from matplotlib.ticker import MaxNLocator
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # type: ignore[import-untyped]

    plt = pyplot()
    colours = label_colours(labels)
    light = LightSource(azdeg=azim + 90.0, altdeg=50.0)  # from above, over the viewer's shoulder
    fig = plt.figure(figsize=(3.9 * len(panels), 4.3), layout="constrained")
    present: set[int] = set()
    for i, panel in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        vol, g = panel.volume, panel.grid
        if cut is not None:
            vol = vol.copy()
            index = [slice(None)] * 3
            index[cut.axis] = slice(0, min(cut.index, vol.shape[cut.axis] - 1))
            vol[tuple(index)] = UNKNOWN
        step = _surface_step(vol)
        codes = [int(c) for c in np.unique(vol) if c != UNKNOWN]
        for code in sorted(codes, key=lambda c: labels.ranks[c]):
            verts, faces = label_surface(vol == code, g, step)
            if faces.size == 0:
                continue
            empty = labels.names[code] == "empty"
            poly = Poly3DCollection(verts[faces], facecolors=colours[code], edgecolors=colours[code], linewidths=0,
                                    alpha=_EMPTY_ALPHA if empty else 0.95, shade=not empty, lightsource=light,
                                    label=labels.names[code])
            ax.add_collection3d(poly)
            present.add(code)
        lo = np.asarray(g.origin_mm)
        hi = lo + g.extent_mm
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(tuple(float(e) for e in g.extent_mm), zoom=0.85)
        for axis, name in zip((ax.xaxis, ax.yaxis, ax.zaxis), AXES, strict=True):
            # interior ticks only on x and y: their end labels meet at the front corner
            prune = None if name == "z" else "both"
            axis.set_major_locator(MaxNLocator(nbins=4, steps=[1, 2, 2.5, 5, 10], prune=prune))
            axis.set_label_text(f"{name} (mm)", fontsize=8)
            axis.labelpad = 1
        ax.tick_params(labelsize=6, pad=0)
        ax.view_init(elev=elev, azim=azim)
        note = "" if step == 1 else f"(surfaces from every {step}th voxel)"
        ax.set_title("\n".join(x for x in (panel.name, note) if x), fontsize=9)
    _legend(fig, labels, sorted(present), colours)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def map_3d_png(path: str | Path, panels: Sequence[MapPanel], labels: LabelTable, *, title: str = "",
               cut: SliceSpec | None = None, description: str = "") -> Path:
    """Write :func:`map_3d_figure` as a PNG."""
    return save_png(map_3d_figure(panels, labels, title=title, cut=cut), path, description)
