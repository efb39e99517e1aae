"""The compiled vote counter (numba): the same counts as ``votes.VoteCounter``'s numpy path,
one stencil voxel at a time in entry order, without the stamp's temporary arrays (which cost
~100 ns per voxel event; the loop a few). Checked against the numpy path in the tests.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

UNKNOWN = 0
NEVER = 9223372036854775807  # int64 max: not cut (yet)


@njit(cache=True, nogil=True)
def count_votes(
    st_start: Any,
    st_off: Any,
    st_rel: Any,
    st_tool: Any,
    st_active: Any,
    st_ntool: Any,
    e_key: Any,
    e_base: Any,
    e_unit: Any,
    e_dir: Any,
    e_label: Any,
    shape: Any,
    plane_tol: float,
    first_entry: int,
    counts: Any,
    cut_at: Any,
    cut_reading: Any,
    seen: Any,
) -> None:
    """Enter entries in order (the module notes of ``lmaps.mapping.votes``): a passive voxel's
    first cover is its cut (with the entry's reading); an active voxel's reading is a vote
    while it is not cut; ``first_entry`` the number of entries counted before this call."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    for e in range(e_key.size):
        k = e_key[e]
        bx, by, bz = e_base[e, 0], e_base[e, 1], e_base[e, 2]
        lab_e = e_label[e]
        entry = first_entry + e
        ux, uy, uz = e_unit[e, 0], e_unit[e, 1], e_unit[e, 2]
        directional = e_dir[e]
        # the tool-sphere rows come first: the naive shape is a prefix of the stencil; the row
        # rule is _compiled.enter_entries', written out (a shared njit helper made both kernels
        # four times slower, bench_views.py)
        end = st_start[k + 1] if directional else st_start[k] + st_ntool[k]
        for j in range(st_start[k], end):
            passive = False
            if directional:
                dot = st_rel[j, 0] * ux + st_rel[j, 1] * uy + st_rel[j, 2] * uz
                if not (st_active[j] and dot >= -plane_tol):
                    if not st_tool[j]:
                        continue
                    passive = True
            if not passive and lab_e == UNKNOWN:
                continue
            x, y, z = bx + st_off[j, 0], by + st_off[j, 1], bz + st_off[j, 2]
            if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
                continue
            v = (x * ny + y) * nz + z
            seen[v] = True
            if passive:
                if cut_at[v] == NEVER:
                    cut_at[v] = entry
                    cut_reading[v] = lab_e
            elif cut_at[v] == NEVER:
                counts[v, lab_e] += 1


@njit(cache=True, nogil=True)
def vote_labels(counts: Any, cut_reading: Any, seen: Any, ranks: Any, empty: int, out: Any) -> None:
    """``votes.vote_labels``' projection, voxel by voxel (the same scores, in the same order of
    floating-point operations, so the same argmax)."""
    n_labels = counts.shape[1]
    tie = 1e-3
    for v in range(counts.shape[0]):
        if not seen[v]:
            out[v] = UNKNOWN
            continue
        cut = cut_reading[v]
        total = 0
        best = 0
        best_score = -np.inf
        for lab in range(n_labels):
            c = counts[v, lab]
            total += c
            score = -1.0 if lab == UNKNOWN else float(c) + (0.5 if lab == cut and cut != UNKNOWN else 0.0)
            score += tie * ranks[lab] / max(1, n_labels)
            if score > best_score:
                best_score = score
                best = lab
        out[v] = empty if total == 0 and cut <= empty else best
