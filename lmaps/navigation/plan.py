"""What power control is given: the plan, the tool and the control settings.

A plan is the working volume planned on preoperative images (Navigated Control), on the
map's grid: where the tool may cut, optionally with the plan's own label volume (what the
images show: the plan's *known part* is where that volume is not unknown, its risk voxels
are those labelled with a risk label). A box plan has neither: it knows nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN, LabelTable


def _finite_nonneg(name: str, value: float, unit: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v >= 0):
        raise InputError(f"{name} must be a finite number >= 0 {unit}, got {value}")
    return v


@dataclass(frozen=True, eq=False)
class Plan:
    """grid : the map's grid; working : (nx, ny, nz) bool, where the tool may cut;
    labels : (nx, ny, nz) uint8 codes of ``table`` (the plan's segmentation) or None;
    risk : names of the risk labels (in the plan's and in the map's table)."""

    grid: Grid
    working: NDArray[np.bool_]
    labels: NDArray[np.uint8] | None = None
    table: LabelTable = field(default_factory=LabelTable.default)
    risk: tuple[str, ...] = ("dura",)

    def __post_init__(self) -> None:
        w = np.asarray(self.working)
        if w.shape != self.grid.shape:
            raise InputError(f"the plan's working volume has shape {w.shape}, its grid {self.grid.shape}")
        if w.dtype != np.bool_:
            raise InputError(f"the plan's working volume must be boolean, got {w.dtype}")
        if not w.any():
            raise InputError("the plan's working volume is empty: no voxel where the tool may cut")
        object.__setattr__(self, "working", w)
        if self.labels is not None:
            lab = np.asarray(self.labels)
            if lab.shape != self.grid.shape:
                raise InputError(f"the plan's label volume has shape {lab.shape}, its grid {self.grid.shape}")
            object.__setattr__(self, "labels", self.table.check_codes(lab, "the plan's labels"))
        if not self.risk:
            raise InputError("a plan needs at least one risk label (default: dura)")
        object.__setattr__(self, "risk", tuple(self.risk))
        for name in self.risk:
            self.table.code(name)

    @classmethod
    def box(cls, grid: Grid, lower_mm: ArrayLike, upper_mm: ArrayLike, *, risk: tuple[str, ...] = ("dura",)) -> Plan:
        """The voxels whose centres lie in the box [lower, upper] (mm) as the working volume."""
        lo = np.asarray(lower_mm, dtype=np.float64)
        hi = np.asarray(upper_mm, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InputError(f"a box needs two finite 3-vectors (mm), got {lo.tolist()} and {hi.tolist()}")
        if np.any(hi <= lo):
            raise InputError(f"the box is empty: lower {lo.tolist()} upper {hi.tolist()} (mm)")
        c = grid.all_centres()
        inside = np.all((c >= lo) & (c <= hi), axis=1).reshape(grid.shape)
        if not inside.any():
            raise InputError(f"the box {lo.tolist()}..{hi.tolist()} mm holds no voxel centre of the grid")
        return cls(grid, inside, risk=risk)

    @classmethod
    def from_labels(
        cls,
        grid: Grid,
        labels: ArrayLike,
        table: LabelTable,
        *,
        working: tuple[str, ...],
        risk: tuple[str, ...] = ("dura",),
    ) -> Plan:
        """A segmentation as the plan: the working volume is the voxels labelled ``working``."""
        lab = table.check_codes(np.asarray(labels), "the plan's labels")
        if lab.shape != grid.shape:
            raise InputError(f"the plan's label volume has shape {lab.shape}, its grid {grid.shape}")
        codes = [table.code(n) for n in working]
        return cls(grid, np.isin(lab, codes), lab, table, risk)

    def moved(self, transform: ArrayLike, grid: Grid | None = None) -> Plan:
        """The plan seen through a registration: ``transform`` (4x4, rigid) takes the map's
        base frame to the plan's frame (what ``lmaps register MAP --to PLAN`` estimates:
        x_plan = T x_map). The moved plan lies on ``grid`` (default: the plan's grid carried
        into the base frame, its box there, axis-aligned, the same voxel size); its voxel at
        centre c holds the plan's voxel containing T c: nearest neighbour, so labels stay
        labels; beyond the plan's grid, outside the working volume and unknown."""
        T = np.asarray(transform, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"a plan moves by a finite 4x4 transform, got shape {T.shape}")
        _check_rigid(T)
        R = T[:3, :3]
        g = self.grid
        grid = grid or base_grid(g, T)
        src = grid.all_centres() @ R.T + T[:3, 3]
        idx = g.index_of(src)
        inside = np.all((idx >= 0) & (idx < np.asarray(g.shape)), axis=1)
        flat = np.ravel_multi_index(tuple(np.clip(idx, 0, np.asarray(g.shape) - 1).T), g.shape)
        working = (self.working.ravel()[flat] & inside).reshape(grid.shape)
        if not working.any():
            raise InputError("the transform moves the whole working volume off the grid")
        labels = None
        if self.labels is not None:
            labels = np.where(inside, self.labels.ravel()[flat], UNKNOWN).astype(np.uint8).reshape(grid.shape)
        return Plan(grid, working, labels, self.table, self.risk)

    def known(self) -> NDArray[np.bool_]:
        """(nx, ny, nz) bool: where the plan's label volume says something (none for a box)."""
        if self.labels is None:
            return np.zeros(self.grid.shape, dtype=bool)
        out: NDArray[np.bool_] = self.labels != UNKNOWN
        return out

    def risk_mask(self) -> NDArray[np.bool_]:
        """(nx, ny, nz) bool: the plan's risk voxels (none for a box)."""
        if self.labels is None:
            return np.zeros(self.grid.shape, dtype=bool)
        out: NDArray[np.bool_] = np.isin(self.labels, [self.table.code(n) for n in self.risk])
        return out


def _check_rigid(T: NDArray[np.float64]) -> None:
    R = T[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0 and np.allclose(T[3], [0, 0, 0, 1])):
        raise InputError("a plan moves by a rigid transform (a rotation and a translation)")


def base_grid(grid: Grid, transform: ArrayLike) -> Grid:
    """The grid a plan on ``grid`` (in the plan's frame) gets in the base frame when
    ``transform`` takes the base frame to the plan's: the box of its corners carried back,
    axis-aligned, the same voxel size (larger than the plan's when the transform rotates)."""
    T = np.asarray(transform, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"a plan moves by a finite 4x4 transform, got shape {T.shape}")
    _check_rigid(T)
    lo = np.asarray(grid.origin)
    hi = lo + np.asarray(grid.shape) * grid.voxel_mm
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    back = (corners - T[:3, 3]) @ T[:3, :3]  # R^T (x - t), row by row
    return Grid.from_bounds(back.min(axis=0), back.max(axis=0), grid.voxel_mm)


@dataclass(frozen=True)
class Tool:
    """The tool sphere: diameter_mm (its centre is the tip position given per pose)."""

    diameter_mm: float

    def __post_init__(self) -> None:
        d = float(self.diameter_mm)
        if not (np.isfinite(d) and d > 0):
            raise InputError(f"the tool diameter must be a positive number of mm, got {self.diameter_mm}")
        object.__setattr__(self, "diameter_mm", d)

    @property
    def radius_mm(self) -> float:
        return self.diameter_mm / 2


MAX_LATENCY_S = 10.0  # a control latency beyond this is a mistake (ms given as s, or a typo)


@dataclass(frozen=True)
class ControlSettings:
    """safety_mm : OFF margin (2 mm); warning_mm : REDUCED margin (3 mm, >= safety);
    latency_s : lookahead time (20 ms); dwell_s : minimum time in a state before relaxing
    to a less restrictive one (0.1 s; restricting is immediate)."""

    safety_mm: float = 2.0
    warning_mm: float = 3.0
    latency_s: float = 0.020
    dwell_s: float = 0.1

    def __post_init__(self) -> None:
        s = _finite_nonneg("the safety margin", self.safety_mm, "mm")
        w = _finite_nonneg("the warning margin", self.warning_mm, "mm")
        if w < s:
            raise InputError(f"the warning margin ({w} mm) must not be smaller than the safety margin ({s} mm)")
        object.__setattr__(self, "safety_mm", s)
        object.__setattr__(self, "warning_mm", w)
        latency = _finite_nonneg("the latency", self.latency_s, "s")
        if latency > MAX_LATENCY_S:
            # the swept segment is speed x latency: a huge one is no lookahead, and sampling it never ends
            raise InputError(f"the latency ({latency:g} s) is over {MAX_LATENCY_S:g} s; it is the controller's delay")
        object.__setattr__(self, "latency_s", latency)
        object.__setattr__(self, "dwell_s", _finite_nonneg("the dwell time", self.dwell_s, "s"))
