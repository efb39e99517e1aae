"""Tool shapes as voxel stencils.

Shapes, after the paper (Figs. 3, 4) and our reading of Tables 3 and 4 (paper-notes.md):

- tool shape S: the miller sphere, diameter ``tool_diameter_mm`` (4.5 mm);
- naive active shape: S itself;
- directional active shape S_v: the voxels of the enlarged sphere (``active_diameter_mm``,
  5.5 mm) whose centre x lies in front of the tool, ``(x - P) . v >= 0``;
- passive shape S \\ S_v, entered as empty (C0).

A voxel belongs to a shape when its centre does. Stencils are integer offsets computed once
per grid and cached. To make them reusable the tool centre is snapped to a lattice of
``voxel / subvoxel`` per axis (default 4: at most voxel/8 per axis, voxel*sqrt(3)/8 in 3-D;
0.125 mm at 1 mm voxels). Directions are *not* quantised: the half-space test is evaluated
exactly for every entry (one small matrix product per group of entries), so there is no
direction error to state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid

# Tolerances for points exactly on a shape's boundary, as a fraction of the voxel size; they
# make lattice-exact ties (common with dyadic voxel sizes) resolve as "inside" everywhere.
_SPHERE_TOL = 1e-9
PLANE_TOL = 1e-9


@dataclass(frozen=True)
class ShapeSpec:
    """Sizes of the tool and active shapes (mm) and the centre snapping lattice."""

    tool_diameter_mm: float = 4.5
    active_diameter_mm: float = 5.5
    subvoxel: int = 4

    def __post_init__(self) -> None:
        if self.active_diameter_mm < self.tool_diameter_mm:
            raise InputError(
                f"the active shape ({self.active_diameter_mm} mm) must enclose the tool ({self.tool_diameter_mm} mm)"
            )
        if not (0 < self.tool_diameter_mm < float("inf") and 0 < self.active_diameter_mm < float("inf")):
            raise InputError(
                f"shape diameters must be positive, got tool {self.tool_diameter_mm} mm, "
                f"active {self.active_diameter_mm} mm"
            )
        if int(self.subvoxel) != self.subvoxel or self.subvoxel < 1:
            raise InputError(f"subvoxel must be a positive integer, got {self.subvoxel}")


@dataclass(frozen=True)
class Stencil:
    """The union of the tool sphere and the enlarged sphere around one snapped centre.

    offsets : (k, 3) int64, voxel offsets from the base voxel
    flat : (k,) int64, the same as flat-index offsets for this grid
    rel_mm : (k, 3) float64, voxel centre minus tool centre, mm
    in_tool, in_active : (k,) bool, membership of S and of the enlarged sphere
    """

    offsets: NDArray[np.int64]
    flat: NDArray[np.int64]
    rel_mm: NDArray[np.float64]
    in_tool: NDArray[np.bool_]
    in_active: NDArray[np.bool_]


@dataclass(frozen=True)
class PackedStencils:
    """Several stencils in flat arrays (see :meth:`StencilCache.packed`)."""

    start: NDArray[np.int64]
    offsets: NDArray[np.int64]
    flat: NDArray[np.int64]
    rel_mm: NDArray[np.float64]
    in_tool: NDArray[np.bool_]
    in_active: NDArray[np.bool_]
    n_tool: NDArray[np.int64]  # rows of each stencil in the tool sphere (they come first)

    @property
    def largest(self) -> int:
        return int(np.diff(self.start).max())


@dataclass
class StencilCache:
    """Stencils for one grid and one ShapeSpec, keyed by the sub-voxel lattice cell."""

    grid: Grid
    spec: ShapeSpec
    _cache: dict[int, Stencil] = field(default_factory=dict)

    @property
    def reach(self) -> int:
        """Largest offset (in voxels) any stencil can have along an axis."""
        r = max(self.spec.tool_diameter_mm, self.spec.active_diameter_mm) / 2
        return int(np.ceil(r / self.grid.voxel_mm)) + 1

    def snap(self, positions_mm: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Base voxel (N, 3) and sub-voxel key (N,) of each snapped tool centre."""
        q = self.spec.subvoxel
        s = np.rint(self.grid.to_voxel_coords(positions_mm) * q).astype(np.int64)
        base = np.floor_divide(s, q)
        sub = s - base * q
        key = (sub[:, 0] * q + sub[:, 1]) * q + sub[:, 2]
        return base, key

    def snapped_positions(self, positions_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """The centres the stencils actually use (mm)."""
        q = self.spec.subvoxel
        s = np.rint(self.grid.to_voxel_coords(positions_mm) * q)
        return self.grid.origin + s / q * self.grid.voxel_mm

    def get(self, key: int) -> Stencil:
        stencil = self._cache.get(key)
        if stencil is None:
            stencil = self._build(key)
            self._cache[key] = stencil
        return stencil

    def _build(self, key: int) -> Stencil:
        q = self.spec.subvoxel
        sub = np.array([key // (q * q), (key // q) % q, key % q], dtype=np.float64) / q
        r = self.reach
        axis = np.arange(-r, r + 1)
        off = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        rel = (off + 0.5 - sub) * self.grid.voxel_mm
        d2 = np.einsum("ij,ij->i", rel, rel)
        tol = _SPHERE_TOL * self.grid.voxel_mm
        in_tool = d2 <= (self.spec.tool_diameter_mm / 2 + tol) ** 2
        in_active = d2 <= (self.spec.active_diameter_mm / 2 + tol) ** 2
        keep = in_tool | in_active
        # Tool-sphere rows first (each part in offset order, which keeps memory access local),
        # so that the naive shape is a prefix of the stencil.
        keep = np.flatnonzero(keep)[np.argsort(~in_tool[keep], kind="stable")]
        off = off[keep].astype(np.int64)
        _, ny, nz = self.grid.shape
        flat = (off[:, 0] * ny + off[:, 1]) * nz + off[:, 2]
        return Stencil(off, flat, rel[keep], in_tool[keep], in_active[keep])

    def packed(self, keys: NDArray[np.int64]) -> PackedStencils:
        """The stencils of ``keys`` concatenated, for compiled kernels: rows of stencil i are
        ``start[i]:start[i+1]``."""
        sts = [self.get(int(k)) for k in keys]
        start = np.zeros(len(sts) + 1, dtype=np.int64)
        np.cumsum([s.flat.size for s in sts], out=start[1:])
        return PackedStencils(
            start,
            np.concatenate([s.offsets for s in sts]),
            np.concatenate([s.flat for s in sts]),
            np.concatenate([s.rel_mm for s in sts]),
            np.concatenate([s.in_tool for s in sts]),
            np.concatenate([s.in_active for s in sts]),
            np.array([int(s.in_tool.sum()) for s in sts], dtype=np.int64),
        )

    def stencil_sizes(self, key: int) -> tuple[int, int]:
        """Voxel counts of S and of the enlarged sphere for one lattice cell."""
        s = self.get(key)
        return int(s.in_tool.sum()), int(s.in_active.sum())


@dataclass(frozen=True)
class Stamp:
    """Voxels touched by a batch of entries, entry-major within each group of entries.

    entry : (E,) int64, index of the entry in the batch
    voxel : (E,) int64, flat voxel index (inside the grid)
    passive : (E,) bool, True where the voxel is in the passive shape (entered as empty)
    clipped : (n,) int64, per entry, stamp voxels that fell outside the grid
    """

    entry: NDArray[np.int64]
    voxel: NDArray[np.int64]
    passive: NDArray[np.bool_]
    clipped: NDArray[np.int64]


def unit_directions(directions: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Unit directions and a mask of usable ones (zero or tiny vectors are not)."""
    norm = np.linalg.norm(directions, axis=1)
    ok = norm > 1e-12
    unit = np.zeros_like(directions)
    unit[ok] = directions[ok] / norm[ok, None]
    return unit, ok


@dataclass(frozen=True, eq=False)
class CompiledEntries:
    """Entries as the compiled kernels take them: each tool centre's base voxel (N, 3) and
    the index of its stencil in ``packed``, the stencils used, the unit motion directions and
    which entries take the directional shape."""

    base: NDArray[np.int64]
    key: NDArray[np.int64]
    packed: PackedStencils
    unit: NDArray[np.float64]
    directional: NDArray[np.bool_]

    @classmethod
    def of(
        cls, cache: StencilCache, positions_mm: NDArray[np.float64], directions: NDArray[np.float64] | None
    ) -> CompiledEntries:
        """``directions`` None: the naive shape for every entry."""
        n = positions_mm.shape[0]
        base, key = cache.snap(positions_mm)
        used, e_key = np.unique(key, return_inverse=True)
        if directions is None:
            unit, directional = np.zeros((n, 3)), np.zeros(n, dtype=bool)
        else:
            unit, directional = unit_directions(np.asarray(directions, np.float64))
        return cls(base, e_key.astype(np.int64).ravel(), cache.packed(used), unit, directional)


def stamp(
    cache: StencilCache,
    positions_mm: NDArray[np.float64],
    directions: NDArray[np.float64] | None,
    *,
    tool_only: bool = False,
) -> tuple[Stamp, NDArray[np.bool_]]:
    """Voxels of the active and passive shapes for each entry.

    With ``directions`` (N, 3), entries whose direction is usable get the directional active
    shape and a passive shape; the others (and all entries when ``directions`` is None) get
    the naive active shape S and no passive shape. ``tool_only`` selects S for every entry
    (the absolute query). Returns the stamp and the (N,) mask of entries that used the
    directional shape.
    """
    n = positions_mm.shape[0]
    base, key = cache.snap(positions_mm)
    if directions is None or tool_only:
        unit = np.zeros((n, 3))
        directional = np.zeros(n, dtype=bool)
    else:
        unit, directional = unit_directions(directions)
    grid_shape = np.asarray(cache.grid.shape)
    _, ny, nz = cache.grid.shape
    base_flat = (base[:, 0] * ny + base[:, 1]) * nz + base[:, 2]
    r = cache.reach
    interior = np.all((base - r >= 0) & (base + r < grid_shape), axis=1)
    clipped = np.zeros(n, dtype=np.int64)
    entries: list[NDArray[np.int64]] = []
    voxels: list[NDArray[np.int64]] = []
    passives: list[NDArray[np.bool_]] = []
    # One group per (lattice cell, directional?) so that each group shares a stencil.
    group_key = key * 2 + directional
    order = np.argsort(group_key, kind="stable")
    bounds = np.flatnonzero(np.diff(group_key[order])) + 1
    for idx in np.split(order, bounds):
        if idx.size == 0:
            continue
        st = cache.get(int(key[idx[0]]))
        if directional[idx[0]]:
            front = (unit[idx] @ st.rel_mm.T) >= -PLANE_TOL * cache.grid.voxel_mm  # (m, k)
            active = front & st.in_active
            passive = st.in_tool & ~active
            member = active | passive
        else:
            member = np.broadcast_to(st.in_tool, (idx.size, st.in_tool.size))
            passive = np.zeros_like(member)
        rows, cols = np.nonzero(member)
        ent = idx[rows]
        inner = interior[ent]
        if inner.all():
            vox = base_flat[ent] + st.flat[cols]
            pas = passive[rows, cols]
        else:
            # Border entries: clip to the grid and count what fell outside.
            full = base[ent] + st.offsets[cols]
            inside = np.all((full >= 0) & (full < grid_shape), axis=1)
            np.add.at(clipped, ent[~inside], 1)
            ent = ent[inside]
            full = full[inside]
            vox = (full[:, 0] * ny + full[:, 1]) * nz + full[:, 2]
            pas = passive[rows[inside], cols[inside]]
        entries.append(ent)
        voxels.append(vox)
        passives.append(np.asarray(pas, dtype=bool))
    if entries:
        result = Stamp(np.concatenate(entries), np.concatenate(voxels), np.concatenate(passives), clipped)
    else:
        empty = np.zeros(0, dtype=np.int64)
        result = Stamp(empty, empty.copy(), np.zeros(0, dtype=bool), clipped)
    return result, directional
