"""A slow, obviously correct map from local sensors: the oracle for the vectorised core.

Every voxel keeps the *full* list of (label, time) it received, in a Python dict; shapes
are decided voxel by voxel from the definitions in lmaps.mapping.shapes (tool centre
snapped to the voxel/subvoxel lattice, voxel centre inside the sphere, in front when
(x - P) . v >= 0). Nothing here is shared with the fast code except the constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

EMPTY = 1
UNKNOWN = 0
TOL = 1e-9


@dataclass
class ReferenceMap:
    origin: tuple[float, float, float]
    voxel: float
    shape: tuple[int, int, int]
    tool_d: float = 4.5
    active_d: float = 5.5
    subvoxel: int = 4
    directional: bool = True
    no_refill: bool = True
    cut_reading: bool = False  # Optimization 3: a passive voxel with no entries takes the reading first
    full: dict[int, list[tuple[int, float]]] = field(default_factory=dict)
    clipped: int = 0

    def _snap(self, p: tuple[float, float, float]) -> list[float]:
        q = self.subvoxel
        return [
            self.origin[a] + round((p[a] - self.origin[a]) / self.voxel * q) / q * self.voxel
            for a in range(3)
        ]

    def shapes(self, p, v):  # -> (active voxels, passive voxels), flat indices
        nx, ny, nz = self.shape
        c = self._snap(p)
        rt, ra = self.tool_d / 2 + TOL * self.voxel, self.active_d / 2 + TOL * self.voxel
        norm = math.sqrt(sum(x * x for x in v)) if v is not None else 0.0
        use_dir = self.directional and v is not None and norm > 1e-12
        active, passive = [], []
        for i in range(nx):
            for j in range(ny):
                for k in range(nz):
                    x = [
                        self.origin[0] + (i + 0.5) * self.voxel - c[0],
                        self.origin[1] + (j + 0.5) * self.voxel - c[1],
                        self.origin[2] + (k + 0.5) * self.voxel - c[2],
                    ]
                    d2 = x[0] ** 2 + x[1] ** 2 + x[2] ** 2
                    flat = (i * ny + j) * nz + k
                    in_tool = d2 <= rt * rt
                    if use_dir:
                        front = sum(x[a] * v[a] / norm for a in range(3)) >= -TOL * self.voxel
                        if d2 <= ra * ra and front:
                            active.append(flat)
                        elif in_tool:
                            passive.append(flat)
                    elif in_tool:
                        active.append(flat)
        return active, passive

    def insert(self, label: int, t: float, p, v=None) -> None:
        active, passive = self.shapes(p, v)
        stamped = [(f, label) for f in active if label != UNKNOWN] + [(f, EMPTY) for f in passive]
        if self.cut_reading and label not in (EMPTY, UNKNOWN):
            for f in passive:
                if not self.full.get(f):
                    self.full[f] = [(label, t)]
        for f, lab in stamped:
            hist = self.full.setdefault(f, [])
            if self.no_refill and hist and hist[-1][0] == EMPTY and lab != EMPTY:
                continue
            hist.append((lab, t))

    # Runs and projections, computed from the full lists.
    def runs(self, f: int) -> list[tuple[int, float, float, int]]:
        out: list[list] = []
        for lab, t in self.full.get(f, []):
            if out and out[-1][0] == lab:
                out[-1][2] = t
                out[-1][3] += 1
            else:
                out.append([lab, t, t, 1])
        return [tuple(r) for r in out]

    def project(self, f: int, mode: str, t: float | None = None) -> int:
        hist = self.full.get(f, [])
        if not hist:
            return UNKNOWN
        if mode == "first":
            return hist[0][0]
        if mode == "last":
            return hist[-1][0]
        if mode == "last_occupied":
            occ = [lab for lab, _ in hist if lab != EMPTY]
            return occ[-1] if occ else EMPTY
        # 'at': the run nearest in time, a run covering [first, last] (distance 0 inside),
        # earliest on ties, as documented. (Nearest single entry agrees while entry times
        # strictly increase; Optimization 3 enters the cut's reading and the cut at one time.)
        # Before the map's first entry (in any voxel) nothing was known.
        if t < min(h[0][1] for h in self.full.values() if h):
            return UNKNOWN
        runs = self.runs(f)
        best = min(range(len(runs)), key=lambda i: (max(runs[i][1] - t, t - runs[i][2], 0.0), i))
        return runs[best][0]
