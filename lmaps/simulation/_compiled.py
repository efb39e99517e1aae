"""Compiled (numba) step loop of the destructive miller: read the contact region, then
remove the tool sphere, step by step. The vectorised ``miller.true_readings_and_removal``
computes the same from removal steps; the tests check that they agree."""

from __future__ import annotations

from typing import Any

from numba import njit

EMPTY = 1


@njit(cache=True, nogil=True)
def mill(
    cut_start: Any,
    cut_off: Any,
    cut_member: Any,
    cut_key: Any,
    feel_start: Any,
    feel_off: Any,
    feel_member: Any,
    feel_key: Any,
    base: Any,
    shape: Any,
    ranks: Any,
    by_rank: Any,
    is_material: Any,
    env: Any,
    removal: Any,
    readings: Any,
    step0: int,
    remaining: int,
    contacts: int,
    stop_contacts: int,
    stop_complete: bool,
) -> tuple[int, int, int, bool]:
    """Mill ``base.shape[0]`` steps (numbered from ``step0``) until a stopping rule holds.

    env is modified in place (removed voxels become empty) and removal[v] set to the step
    that removed v. Returns (steps done, material voxels remaining, contacts, stopped).
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    empty_rank = ranks[EMPTY]
    for i in range(base.shape[0]):
        bx, by, bz = base[i, 0], base[i, 1], base[i, 2]
        best = empty_rank
        k = feel_key[i]
        for j in range(feel_start[k], feel_start[k + 1]):
            if not feel_member[j]:
                continue
            x, y, z = bx + feel_off[j, 0], by + feel_off[j, 1], bz + feel_off[j, 2]
            if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
                continue
            r = ranks[env[(x * ny + y) * nz + z]]
            if r > best:
                best = r
        readings[i] = by_rank[best]
        if best != empty_rank:
            contacts += 1
        k = cut_key[i]
        for j in range(cut_start[k], cut_start[k + 1]):
            if not cut_member[j]:
                continue
            x, y, z = bx + cut_off[j, 0], by + cut_off[j, 1], bz + cut_off[j, 2]
            if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
                continue
            v = (x * ny + y) * nz + z
            if env[v] != EMPTY:
                if is_material[v]:
                    remaining -= 1
                env[v] = EMPTY
                removal[v] = step0 + i
        if (stop_contacts > 0 and contacts >= stop_contacts) or (stop_complete and remaining == 0):
            return i + 1, remaining, contacts, True
    return base.shape[0], remaining, contacts, False
