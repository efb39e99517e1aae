"""The compiled entry kernel (numba): the same b_M as ``insert.apply_entry``, one event at a
time in entry order, without temporary arrays.

Why: the numpy kernels spend most of their time materialising and sorting event arrays
(~100-300 ns per voxel event); a compiled loop touches each event once (~3-10 ns). The
kernels are checked against each other and the reference in the tests.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

EMPTY = 1
UNKNOWN = 0


@njit(cache=True, nogil=True)
def enter_entries(
    st_start: Any,
    st_off: Any,
    st_flat: Any,
    st_rel: Any,
    st_tool: Any,
    st_active: Any,
    st_ntool: Any,
    e_key: Any,
    e_base: Any,
    e_unit: Any,
    e_dir: Any,
    e_label: Any,
    e_time: Any,
    shape: Any,
    reach: int,
    plane_tol: float,
    no_refill: bool,
    cut_reading: bool,
    t_label: Any,
    t_first: Any,
    t_last: Any,
    t_count: Any,
    out_vox: Any,
    out_lab: Any,
    out_tf: Any,
    out_tl: Any,
    out_cnt: Any,
    clipped: Any,
    members: Any,
) -> tuple[int, int, int]:
    """Enter entries in order; closed runs go to the out_* buffers (sized by the caller to
    hold one run per event). Returns (runs closed, voxel events, events dropped by Opt. 2).
    ``cut_reading``: Optimization 3 (a passive voxel with no history takes the reading first)."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    n_closed = 0
    n_events = 0
    n_dropped = 0
    for e in range(e_key.size):
        k = e_key[e]
        bx, by, bz = e_base[e, 0], e_base[e, 1], e_base[e, 2]
        interior = (
            bx - reach >= 0
            and by - reach >= 0
            and bz - reach >= 0
            and bx + reach < nx
            and by + reach < ny
            and bz + reach < nz
        )
        base_flat = (bx * ny + by) * nz + bz
        lab_e = e_label[e]
        t = e_time[e]
        ux, uy, uz = e_unit[e, 0], e_unit[e, 1], e_unit[e, 2]
        directional = e_dir[e]
        # The tool-sphere rows come first: the naive shape is a prefix of the stencil.
        end = st_start[k + 1] if directional else st_start[k] + st_ntool[k]
        for j in range(st_start[k], end):
            passive = False
            if directional:
                dot = st_rel[j, 0] * ux + st_rel[j, 1] * uy + st_rel[j, 2] * uz
                active = st_active[j] and dot >= -plane_tol
                if active:
                    lab = lab_e
                elif st_tool[j]:
                    lab = EMPTY
                    passive = True
                else:
                    continue
            else:
                lab = lab_e
            if interior:
                v = base_flat + st_flat[j]
            else:
                x = bx + st_off[j, 0]
                y = by + st_off[j, 1]
                z = bz + st_off[j, 2]
                if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
                    clipped[e] += 1
                    continue
                v = (x * ny + y) * nz + z
            members[e] += 1
            if lab == UNKNOWN:
                continue
            n_events += 1
            cur = t_label[v]
            if cut_reading and passive and cur == UNKNOWN and lab_e != EMPTY and lab_e != UNKNOWN:
                # the tool's body cuts a voxel nothing was entered at: it takes the reading first
                t_label[v] = lab_e  # no run to close: the voxel had none
                t_first[v] = t
                t_last[v] = t
                t_count[v] = 1
                cur = lab_e
            if no_refill and cur == EMPTY and lab != EMPTY:
                n_dropped += 1
                continue
            if cur == lab:
                t_last[v] = t
                t_count[v] += 1
            else:
                if cur != UNKNOWN:
                    out_vox[n_closed] = v
                    out_lab[n_closed] = cur
                    out_tf[n_closed] = t_first[v]
                    out_tl[n_closed] = t_last[v]
                    out_cnt[n_closed] = t_count[v]
                    n_closed += 1
                t_label[v] = lab
                t_first[v] = t
                t_last[v] = t
                t_count[v] = 1
    return n_closed, n_events, n_dropped


@njit(cache=True, nogil=True)
def nearest_run_labels(offsets: Any, t_first: Any, t_last: Any, label: Any, voxel: Any, t: Any, out: Any) -> None:
    """For each (voxel, t) pair, the label of the voxel's run nearest t (ties: earlier run);
    runs of a voxel are ``offsets[v]:offsets[v+1]`` in time order. ``out`` starts unknown."""
    for i in range(voxel.size):
        v = voxel[i]
        best = -1
        best_d = np.inf
        for r in range(offsets[v], offsets[v + 1]):
            d = max(t_first[r] - t[i], t[i] - t_last[r], 0.0)
            if d < best_d:
                best_d = d
                best = r
        if best >= 0:
            out[i] = label[best]


@njit(cache=True, nogil=True)
def query_labels(
    st_start: Any,
    st_off: Any,
    st_rel: Any,
    st_active: Any,
    st_ntool: Any,
    key: Any,
    base: Any,
    unit: Any,
    directional: Any,
    shape: Any,
    plane_tol: float,
    times: Any,
    use_at: bool,
    view: Any,
    offsets: Any,
    t_first: Any,
    t_last: Any,
    run_label: Any,
    ranks: Any,
    majority: bool,
    out: Any,
) -> None:
    """q_M for many poses: the voxels of S (or of S_v where ``directional``), projected
    (``view`` per voxel, or the run nearest ``times[i]`` when ``use_at``), fused by hierarchy or
    majority (ties to the higher rank). The same as ``query._query_numpy``."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    n_labels = ranks.size
    counts = np.zeros(n_labels, dtype=np.int64)
    for i in range(key.size):
        k = key[i]
        bx, by, bz = base[i, 0], base[i, 1], base[i, 2]
        end = st_start[k + 1] if directional[i] else st_start[k] + st_ntool[k]
        best = -1
        counts[:] = 0
        for j in range(st_start[k], end):
            if directional[i]:
                if not st_active[j]:
                    continue
                if st_rel[j, 0] * unit[i, 0] + st_rel[j, 1] * unit[i, 1] + st_rel[j, 2] * unit[i, 2] < -plane_tol:
                    continue
            x, y, z = bx + st_off[j, 0], by + st_off[j, 1], bz + st_off[j, 2]
            if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
                continue
            v = (x * ny + y) * nz + z
            code = 0
            if use_at:
                best_d = np.inf
                for r in range(offsets[v], offsets[v + 1]):
                    d = max(t_first[r] - times[i], times[i] - t_last[r], 0.0)
                    if d < best_d:
                        best_d = d
                        code = run_label[r]
            else:
                code = view[v]
            if code == 0:
                continue
            if majority:
                counts[code] += 1
            elif best < 0 or ranks[code] > ranks[best]:
                best = code
        if majority:
            top = 0
            for c in range(1, n_labels):
                if counts[c] > counts[top] or (counts[c] == counts[top] and counts[c] > 0 and ranks[c] > ranks[top]):
                    top = c
            out[i] = top if counts[top] > 0 else 0
        else:
            out[i] = best if best > 0 else 0
