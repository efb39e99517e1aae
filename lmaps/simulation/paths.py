"""Tool paths for the simulation: horizontal-parallel (raster) and Brownian.

Positions are tool-centre positions in mm. Choices the paper leaves open are parameters:

- raster: lines along x, ``line_offset`` apart in y (75% of the tool radius, the paper's
  figure), back and forth; layer after layer from ``z_top`` down by ``layer_step_mm``;
  ``step_mm`` between samples along a line. Defaults (decided): 1 mm steps and 1 mm layers,
  covering the whole block footprint so that the complete run removes everything.
- Brownian: a random walk with isotropic Gaussian steps of RMS length ``step_mm``,
  reflected at the bounds, starting at the top centre.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError


def raster_path(
    lower_mm: tuple[float, float, float],
    upper_mm: tuple[float, float, float],
    *,
    line_offset_mm: float,
    step_mm: float = 1.0,
    layer_step_mm: float = 1.0,
    z_top_mm: float | None = None,
) -> NDArray[np.float64]:
    """(N, 3) raster over the box ``lower..upper`` (tool centres), top layer first."""
    if min(line_offset_mm, step_mm, layer_step_mm) <= 0:
        raise InputError("raster steps, line offset and layer step must be positive")
    lo, hi = np.asarray(lower_mm, float), np.asarray(upper_mm, float)
    xs = _axis(lo[0], hi[0], step_mm)
    ys = _axis(lo[1], hi[1], line_offset_mm)
    z0 = hi[2] if z_top_mm is None else z_top_mm
    zs = np.arange(z0, lo[2] - 1e-9, -layer_step_mm)
    # One layer is a boustrophedon over the lines; consecutive layers reverse the line order
    # so the tool never jumps across the block.
    rows = np.repeat(ys, xs.size)
    cols = np.tile(xs, ys.size).reshape(ys.size, xs.size)
    cols[1::2] = cols[1::2, ::-1]
    layer = np.column_stack([cols.ravel(), rows])
    out = []
    for k, z in enumerate(zs):
        pts = layer if k % 2 == 0 else layer[::-1]
        out.append(np.column_stack([pts, np.full(pts.shape[0], z)]))
    return np.concatenate(out)


def _axis(lo: float, hi: float, step: float) -> NDArray[np.float64]:
    n = int(np.floor((hi - lo) / step + 1e-9))
    pts: NDArray[np.float64] = lo + step * np.arange(n + 1, dtype=np.float64)
    if hi - pts[-1] > 1e-9:  # always reach the far edge
        pts = np.append(pts, hi)
    return pts


def brownian_chunks(
    lower_mm: tuple[float, float, float],
    upper_mm: tuple[float, float, float],
    *,
    step_mm: float = 1.0,
    seed: int = 0,
    start_mm: tuple[float, float, float] | None = None,
    chunk: int = 65536,
) -> Iterator[NDArray[np.float64]]:
    """An endless reflected random walk in chunks of ``chunk`` positions (same seed, same walk)."""
    if step_mm <= 0:
        raise InputError(f"a Brownian path needs a positive step, got {step_mm} mm")
    lo, hi = np.asarray(lower_mm, float), np.asarray(upper_mm, float)
    span = hi - lo
    rng = np.random.default_rng(seed)
    top_centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]])
    here = top_centre if start_mm is None else np.asarray(start_mm, dtype=float)
    first = True
    while True:
        steps = rng.normal(0.0, step_mm / np.sqrt(3), (chunk, 3))
        if first:
            steps[0] = 0.0  # the walk starts at its start
            first = False
        walk = here + np.cumsum(steps, axis=0)
        here = walk[-1]
        # Reflection at both walls folds the free walk into the box (a triangle wave per axis).
        u = np.mod(walk - lo, 2 * span)
        folded: NDArray[np.float64] = np.asarray(lo + np.where(u > span, 2 * span - u, u), dtype=np.float64)
        yield folded


def brownian_path(
    lower_mm: tuple[float, float, float],
    upper_mm: tuple[float, float, float],
    n_steps: int,
    *,
    step_mm: float = 1.0,
    seed: int = 0,
    start_mm: tuple[float, float, float] | None = None,
) -> NDArray[np.float64]:
    """The first ``n_steps`` positions of :func:`brownian_chunks`."""
    if n_steps < 1:
        raise InputError("a Brownian path needs at least one step")
    chunks = brownian_chunks(lower_mm, upper_mm, step_mm=step_mm, seed=seed, start_mm=start_mm)
    out = []
    got = 0
    while got < n_steps:
        c = next(chunks)
        out.append(c)
        got += c.shape[0]
    return np.concatenate(out)[:n_steps]


def motion_directions(positions: NDArray[np.float64]) -> NDArray[np.float64]:
    """v_i = P_i - P_{i-1}: the move that brought the tool to P_i (zero for the first)."""
    d = np.zeros_like(positions)
    d[1:] = np.diff(positions, axis=0)
    return d
