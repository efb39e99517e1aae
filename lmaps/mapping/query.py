"""Queries q_M(t, P, v) and q_M(t, P): select voxels by shape, project, fuse.

- ``q_M(t, P, v)`` (relative positioning) selects the directional active shape S_v(v);
- ``q_M(t, P)`` (absolute positioning, ``v`` None) selects the whole tool shape S.

Fusion Sigma: ``hierarchy`` (default) takes the highest-ranked label among the selected
voxels; ``majority`` takes the most frequent known label (ties to the higher rank). Unknown
voxels never outvote known ones; a selection with no known voxel fuses to unknown.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import InputError
from lmaps.mapping.histories import Histories
from lmaps.mapping.labels import UNKNOWN, LabelTable
from lmaps.mapping.shapes import PLANE_TOL, Stamp, stamp, unit_directions
from lmaps.mapping.views import known_since, mode_name, nearest_runs, project, run_distance
from lmaps.mapping.voxel_map import VoxelMap, compiled_available

FUSIONS = ("hierarchy", "majority")


def fuse(
    group: NDArray[np.int64], codes: NDArray[np.uint8], n_groups: int, labels: LabelTable, fusion: str
) -> NDArray[np.uint8]:
    """Fuse the codes of each group (query) into one label."""
    out = np.full(n_groups, UNKNOWN, dtype=np.uint8)
    known = codes != UNKNOWN
    g, c = group[known], codes[known].astype(np.int64)
    if g.size == 0:
        return out
    ranks = labels.rank_array()
    if fusion == "hierarchy":
        best = np.full(n_groups, -1, dtype=np.int64)
        np.maximum.at(best, g, ranks[c])
        by_rank = np.full(int(ranks.max()) + 1, UNKNOWN, dtype=np.int64)
        by_rank[ranks] = np.arange(ranks.size)
        has = best >= 0
        out[has] = by_rank[best[has]]
    elif fusion == "majority":
        n_lab = len(labels)
        counts = np.bincount(g * n_lab + c, minlength=n_groups * n_lab).reshape(n_groups, n_lab)
        # Most votes first, then higher rank: score = count * (max rank + 1) + rank.
        score = counts * (int(ranks.max()) + 1) + ranks[None, :]
        score[counts == 0] = -1
        has = counts.sum(axis=1) > 0
        out[has] = np.argmax(score[has], axis=1)
    else:
        raise InputError(f"unknown fusion {fusion!r}; use one of {', '.join(FUSIONS)}")
    return out


def query_many(
    m: VoxelMap,
    times: ArrayLike,
    positions: ArrayLike,
    directions: ArrayLike | None = None,
    *,
    mode: str = "at",
    fusion: str = "hierarchy",
) -> NDArray[np.uint8]:
    """Batched queries: one fused label per (t, P[, v]). ``mode`` as in :func:`views.project`
    (``at`` before the map's first entry is unknown)."""
    mode = mode_name(mode)
    if mode == "as_of":  # a view for replays and exports; queries answer with 'at'
        raise InputError("queries take the modes first, last, last_occupied and at; 'as_of' is a view")
    if fusion not in FUSIONS:
        raise InputError(f"unknown fusion {fusion!r}; use one of {', '.join(FUSIONS)}")
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    t = np.broadcast_to(np.asarray(times, dtype=np.float64), (p.shape[0],))
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(t))):
        raise InputError("query: positions and times must be finite")
    d = None if directions is None else np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if compiled_available():
        out = _query_compiled(m, t, p, d, mode, fusion)
    else:
        out = _query_numpy(m, t, p, d, mode, fusion)
    if mode == "at":  # before the map's first entry nothing was known
        out[t < known_since(m.histories())] = UNKNOWN
    return out


def _query_numpy(
    m: VoxelMap,
    t: NDArray[np.float64],
    p: NDArray[np.float64],
    d: NDArray[np.float64] | None,
    mode: str,
    fusion: str,
) -> NDArray[np.uint8]:
    st = stamp_for_query(m, p, d)
    h = m.histories()
    if mode != "at":
        codes = project(h, mode)[st.voxel]
    else:
        codes = _project_pairs_at(h, st.voxel, t[st.entry])
    return fuse(st.entry, codes, p.shape[0], m.labels, fusion)


def _query_compiled(
    m: VoxelMap,
    t: NDArray[np.float64],
    p: NDArray[np.float64],
    d: NDArray[np.float64] | None,
    mode: str,
    fusion: str,
) -> NDArray[np.uint8]:
    from lmaps.mapping._compiled import query_labels

    base, key = m.stencils.snap(p)
    used, k = np.unique(key, return_inverse=True)
    pk = m.stencils.packed(used)
    if d is None:
        unit, directional = np.zeros((p.shape[0], 3)), np.zeros(p.shape[0], dtype=bool)
    else:
        unit, directional = unit_directions(d)
    h = m.histories()
    use_at = mode == "at"
    view = np.zeros(1, dtype=np.uint8) if use_at else project(h, mode)
    offsets = h.offsets() if use_at else np.zeros(1, dtype=np.int64)
    out = np.zeros(p.shape[0], dtype=np.uint8)
    kernel: Any = query_labels  # numba's Dispatcher hides the signature
    kernel(
        pk.start,
        pk.offsets,
        pk.rel_mm,
        pk.in_active,
        pk.n_tool,
        k.astype(np.int64).ravel(),
        base,
        unit,
        directional,
        np.asarray(m.grid.shape, dtype=np.int64),
        PLANE_TOL * m.grid.voxel_mm,
        np.ascontiguousarray(t),
        use_at,
        view,
        offsets,
        h.t_first,
        h.t_last,
        h.label,
        m.labels.rank_array(),
        fusion == "majority",
        out,
    )
    return out


def stamp_for_query(m: VoxelMap, p: NDArray[np.float64], d: NDArray[np.float64] | None) -> Stamp:
    """Voxels selected by each query: S_v(v) with a direction, S without (or for v = 0)."""
    if d is None:
        return stamp(m.stencils, p, None, tool_only=True)[0]
    st, _ = stamp(m.stencils, p, d)
    keep = ~st.passive  # the relative query selects only the active part
    return Stamp(st.entry[keep], st.voxel[keep], st.passive[keep], st.clipped)


def _project_pairs_at(h: Histories, voxel: NDArray[np.int64], t: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Projection 'at' for (voxel, t) pairs: label of the run nearest t in each voxel."""
    out = np.full(voxel.size, UNKNOWN, dtype=np.uint8)
    if h.n_runs == 0 or voxel.size == 0:
        return out
    off = h.offsets()
    if compiled_available():
        from lmaps.mapping._compiled import nearest_run_labels

        kernel: Any = nearest_run_labels
        kernel(off, h.t_first, h.t_last, h.label, voxel, t, out)
        return out
    lo, hi = off[voxel], off[voxel + 1]
    n = hi - lo
    pair = np.repeat(np.arange(voxel.size), n)
    if pair.size == 0:
        return out
    start = np.repeat(lo - np.concatenate(([0], np.cumsum(n)[:-1])), n)
    run = start + np.arange(pair.size)
    best = nearest_runs(pair, run_distance(h, t[pair], run))
    out[pair[best]] = h.label[run[best]]
    return out


def query(
    m: VoxelMap,
    t: float,
    position: ArrayLike,
    direction: ArrayLike | None = None,
    *,
    mode: str = "at",
    fusion: str = "hierarchy",
) -> int:
    """q_M(t, P, v) (with ``direction``) or q_M(t, P) (without): one fused label code."""
    d = None if direction is None else np.reshape(np.asarray(direction, dtype=float), (1, 3))
    return int(
        query_many(m, [t], np.reshape(np.asarray(position, dtype=float), (1, 3)), d, mode=mode, fusion=fusion)[0]
    )
