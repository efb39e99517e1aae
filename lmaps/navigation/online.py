"""Power control as the map grows: the control fields kept up to date, not rebuilt.

:class:`~lmaps.navigation.control.ControlField` computes three distance transforms of the
grid (a few hundred ms at 0.25 mm over a 4 cm block), too slow for every classifier result.
:class:`OnlineControl` is fed each insertion's :class:`~lmaps.mapping.online.Changes` and
keeps the decision exactly that of a ``ControlField`` built for the map as it stands, except
where noted:

- outside the working volume: the plan's, never changes;
- risk: the field of the risk voxels at the last rebuild, plus the voxels that became risk
  since, measured directly (exact); a voxel that stopped being a risk (PTM: dura later read
  as bone) stays one until the next rebuild: the decision can only be more restrictive
  (OFF sooner), never less. The field is rebuilt when ``rebuild_after`` voxels are pending;
- unknown: a dense mask updated voxel by voxel (exact).

Risk distances: ``upper`` of the field (see ``_field``) and the exact distance to the pending
voxels, the smaller of the two.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN, LabelTable
from lmaps.mapping.online import Changes
from lmaps.navigation._field import DistanceField
from lmaps.navigation._swept import nearest_distance, sweep_covers
from lmaps.navigation.control import ControlField, Decisions, classify
from lmaps.navigation.plan import ControlSettings, Plan, Tool

#: pending risk voxels measured directly before the risk field is rebuilt: a direct scan costs
#: about 1 ns per voxel and pose (16 us per pose at 16,384), a rebuild about 1 s at 8 M voxels
REBUILD_AFTER = 16384


class OnlineControl:
    """Decisions for a map that grows: :meth:`update` after each insertion, :meth:`decide` for poses."""

    def __init__(
        self,
        plan: Plan,
        grid: Grid,
        map_table: LabelTable,
        tool: Tool,
        settings: ControlSettings | None = None,
        *,
        rebuild_after: int = REBUILD_AFTER,
    ) -> None:
        if rebuild_after < 1:
            raise InputError(f"rebuild_after must be >= 1, got {rebuild_after}")
        nothing = np.full(grid.n_voxels, UNKNOWN, np.uint8)
        self.field = ControlField.build(plan, grid, nothing, map_table, tool, settings)
        self.rebuild_after = rebuild_after
        self._risk_codes = np.array([map_table.code(n) for n in plan.risk], dtype=np.uint8)
        self._plan_risk = plan.risk_mask().ravel()
        self._risk = self._plan_risk.copy()  # the risk voxels now
        self._pending = np.zeros(0, np.int64)  # risk voxels since the last rebuild
        self._stale = 0  # voxels no longer risk but still in the field
        self._unknown = self.field.unknown.copy()
        self._n_unknown = int(self._unknown.sum())
        self.rebuilds = 0

    @property
    def grid(self) -> Grid:
        return self.field.plan.grid

    def update(self, changes: Changes) -> None:
        """Take in the voxels whose PTM label changed."""
        if len(changes) == 0:
            return
        v = changes.voxel
        is_risk = np.isin(changes.after, self._risk_codes) | self._plan_risk[v]
        new = v[is_risk & ~self._risk[v]]
        gone = v[~is_risk & self._risk[v]]
        self._risk[new] = True
        self._risk[gone] = False
        self._stale += int(gone.size)
        if new.size:
            self._pending = np.concatenate([self._pending, new])
        known = v[changes.after != UNKNOWN]
        flat = self._unknown.reshape(-1)
        self._n_unknown -= int(np.count_nonzero(flat[known]))
        flat[known] = False
        if self._pending.size >= self.rebuild_after or self._stale >= self.rebuild_after:
            self.rebuild()

    def rebuild(self) -> None:
        """The risk field of the risk voxels now (a distance transform of the grid)."""
        f = self.field
        risk = DistanceField.of_mask(self.grid, self._risk.reshape(self.grid.shape))
        self.field = ControlField(f.plan, f.tool, f.settings, risk, f.outside, self._unknown)
        self._pending = np.zeros(0, np.int64)
        self._stale = 0
        self.rebuilds += 1

    def decide(self, tip_mm: ArrayLike, velocity_mm_s: ArrayLike) -> Decisions:
        """Raw decisions (no hysteresis) for (N, 3) tips (mm) and velocities (mm/s)."""
        p, end, risk, bound = self.field.distances(tip_mm, velocity_mm_s)
        if self._pending.size:
            risk = np.minimum(risk, self._pending_distance(p, end))
        r = self.field.tool.radius_mm
        if self._n_unknown:
            unknown = sweep_covers(self.grid, self._unknown, p, end, r)
        else:
            unknown = np.zeros(p.shape[0], dtype=bool)
        return classify(risk - r, bound - r, unknown, self.field.settings)

    def _pending_distance(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        pend = self._pending[self._risk[self._pending]]  # those still a risk: exact for the pending part
        g = self.grid
        idx = np.stack(np.unravel_index(pend, g.shape), axis=1)
        return nearest_distance(a, b, g.origin + (idx + 0.5) * g.voxel_mm)
