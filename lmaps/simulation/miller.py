"""A destructive spherical miller with a simulated local sensor (paper, Section V).

At every step i the sensor reports, *before* removal, the dominant label (hierarchy) of the
current environment in the tool's contact region; then everything inside the tool sphere
becomes empty. Computed for a whole path at once: a voxel's removal step is the first step
whose tool sphere covers it, and the reading at step i sees exactly the voxels of its
contact region whose removal step is >= i.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.labels import EMPTY
from lmaps.mapping.shapes import ShapeSpec, StencilCache, stamp
from lmaps.simulation.environment import Environment
from lmaps.simulation.paths import motion_directions

CONTACT_REGIONS = ("tool", "active")


@dataclass(frozen=True)
class SensorModel:
    """The simulated sensor.

    contact_region : ``tool`` (the tool sphere, default) or ``active`` (the enlarged
        active-shape sphere) — which voxels the sensor feels
    confusion : optional (L, L) row-stochastic matrix, P(reported | true)
    position_noise_mm : standard deviation of the localisation error per axis
    seed : for the noise
    """

    contact_region: str = "tool"
    confusion: NDArray[np.float64] | None = None
    position_noise_mm: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.contact_region not in CONTACT_REGIONS:
            raise InputError(f"contact region must be one of {CONTACT_REGIONS}, got {self.contact_region!r}")
        if self.confusion is not None:
            c = np.asarray(self.confusion, dtype=float)
            if c.ndim != 2 or c.shape[0] != c.shape[1] or np.any(c < 0) or not np.allclose(c.sum(1), 1):
                raise InputError(
                    "confusion matrix must be square with rows of non-negative probabilities summing to 1"
                )
        if self.position_noise_mm < 0:
            raise InputError(f"position noise must be >= 0 mm, got {self.position_noise_mm}")


@dataclass(frozen=True)
class SimulationRun:
    """One simulated exploration.

    positions : (N, 3) true tool centres, mm;  map_positions : what the map is told (noisy)
    directions : (N, 3) motion vectors;  times : (N,) s
    readings : (N,) label codes reported;  true_readings : without misclassification
    removal_step : (n_voxels,) first step that removed the voxel (N where never)
    initial, final : (nx, ny, nz) environments before and after
    contacts : steps whose true reading is not empty;  stopped : why the run ended
    """

    positions: NDArray[np.float64]
    map_positions: NDArray[np.float64]
    directions: NDArray[np.float64]
    times: NDArray[np.float64]
    readings: NDArray[np.uint8]
    true_readings: NDArray[np.uint8]
    removal_step: NDArray[np.int64]
    initial: NDArray[np.uint8]
    final: NDArray[np.uint8]
    contacts: int
    stopped: str

    @property
    def steps(self) -> int:
        return int(self.times.size)


def true_readings_and_removal(
    env: Environment, positions: NDArray[np.float64], shapes: ShapeSpec, contact_region: str = "tool"
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Readings (dominant label in the contact region, before removal) and removal steps."""
    n = positions.shape[0]
    grid = env.grid
    tool = StencilCache(grid, ShapeSpec(shapes.tool_diameter_mm, shapes.tool_diameter_mm, shapes.subvoxel))
    cut, _ = stamp(tool, positions, None, tool_only=True)
    removal = np.full(grid.n_voxels, n, dtype=np.int64)
    np.minimum.at(removal, cut.voxel, cut.entry)
    if contact_region == "tool":
        feel = cut
    else:
        big = StencilCache(
            grid, ShapeSpec(shapes.active_diameter_mm, shapes.active_diameter_mm, shapes.subvoxel)
        )
        feel, _ = stamp(big, positions, None, tool_only=True)
    ranks = env.labels.rank_array()
    flat = env.volume.ravel()
    present = removal[feel.voxel] >= feel.entry
    rank = np.where(present, ranks[flat[feel.voxel]], ranks[EMPTY])
    best = np.full(n, ranks[EMPTY], dtype=np.int64)  # nothing felt: air
    np.maximum.at(best, feel.entry, rank)
    by_rank = np.zeros(int(ranks.max()) + 1, dtype=np.uint8)
    by_rank[ranks] = np.arange(ranks.size, dtype=np.uint8)
    return by_rank[best], removal


def simulate(
    env: Environment,
    positions: NDArray[np.float64],
    *,
    shapes: ShapeSpec | None = None,
    sensor: SensorModel | None = None,
    exploration: str = "partial",
    contacts: int = 200,
    dt_s: float = 0.1,
) -> SimulationRun:
    """Mill along ``positions`` until the stopping rule holds.

    exploration : ``partial`` (stop at the ``contacts``-th non-air contact), ``complete``
        (stop when every material voxel is removed) or ``path`` (use the whole path).
    """
    shapes = shapes or ShapeSpec()
    sensor = sensor or SensorModel()
    if exploration not in ("partial", "complete", "path"):
        raise InputError(f"exploration must be partial, complete or path, got {exploration!r}")
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3 or positions.shape[0] == 0:
        raise InputError(f"a path is an (N, 3) array of positions, got shape {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise InputError("path positions must be finite")
    if contacts < 1:
        raise InputError(f"partial exploration needs at least one contact, got {contacts}")
    material = env.material.ravel()
    # A stopping rule usually holds long before the path ends; evaluate growing prefixes
    # (exact, because the reading at step i depends only on steps <= i).
    n_total = positions.shape[0]
    n = min(n_total, 4096) if exploration != "path" else n_total
    while True:
        readings, removal = true_readings_and_removal(env, positions[:n], shapes, sensor.contact_region)
        is_contact = readings != EMPTY
        stopped, end = "path end", n
        if exploration == "partial":
            hits = np.flatnonzero(is_contact)
            if hits.size >= contacts:
                stopped, end = "partial", int(hits[contacts - 1]) + 1
        elif exploration == "complete" and np.all(removal[material] < n):
            stopped, end = "complete", int(removal[material].max()) + 1
        if stopped != "path end" or n == n_total:
            break
        n = min(n_total, 4 * n)
    positions, readings = positions[:end], readings[:end]
    removal = np.where(removal < end, removal, end)
    rng = np.random.default_rng(sensor.seed)
    reported = readings
    if sensor.confusion is not None:
        c = np.asarray(sensor.confusion, dtype=float)
        if c.shape[0] != len(env.labels):
            raise InputError(f"confusion matrix is {c.shape}, the label table has {len(env.labels)} labels")
        cum = np.cumsum(c, axis=1)
        u = rng.random(end)
        reported = np.minimum((u[:, None] > cum[readings]).sum(axis=1), len(env.labels) - 1).astype(np.uint8)
    map_positions = positions
    if sensor.position_noise_mm > 0:
        map_positions = positions + rng.normal(0.0, sensor.position_noise_mm, positions.shape)
    final = env.volume.ravel().copy()
    final[removal < end] = EMPTY
    return SimulationRun(
        positions=positions,
        map_positions=map_positions,
        directions=motion_directions(map_positions),
        times=np.arange(end) * dt_s,
        readings=reported,
        true_readings=readings,
        removal_step=removal,
        initial=env.volume,
        final=final.reshape(env.grid.shape),
        contacts=int(np.count_nonzero(is_contact[:end])),
        stopped=stopped,
    )
