"""A destructive spherical miller with a simulated local sensor (paper, Section V).

At every step i the sensor reports, *before* removal, the dominant label (hierarchy) of the
current environment in the tool's contact region; then everything inside the tool sphere
becomes empty. Computed for a whole path at once: a voxel's removal step is the first step
whose tool sphere covers it, and the reading at step i sees exactly the voxels of its
contact region whose removal step is >= i (stamped a block of steps at a time).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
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
        if not self.position_noise_mm >= 0:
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


#: steps stamped at a time by :func:`true_readings_and_removal` (a few MB of stencil entries)
READING_BLOCK_STEPS = 2048


def true_readings_and_removal(
    env: Environment, positions: NDArray[np.float64], shapes: ShapeSpec, contact_region: str = "tool",
    *, block_steps: int = READING_BLOCK_STEPS,
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Readings (dominant label in the contact region, before removal) and removal steps.

    The path is stamped ``block_steps`` steps at a time (memory does not grow with the path):
    after a block, the removal step of every voxel covered so far is final, and a voxel first
    covered later still reads as present, so the readings are those of the whole path at once.
    """
    n = positions.shape[0]
    grid = env.grid
    tool = StencilCache(grid, ShapeSpec(shapes.tool_diameter_mm, shapes.tool_diameter_mm, shapes.subvoxel))
    big = None
    if contact_region != "tool":
        big = StencilCache(
            grid, ShapeSpec(shapes.active_diameter_mm, shapes.active_diameter_mm, shapes.subvoxel)
        )
    ranks = env.labels.rank_array()
    flat = env.volume.ravel()
    removal = np.full(grid.n_voxels, n, dtype=np.int64)
    best = np.full(n, ranks[EMPTY], dtype=np.int64)  # nothing felt: air
    step = max(int(block_steps), 1)
    for s0 in range(0, n, step):
        s1 = min(s0 + step, n)
        cut, _ = stamp(tool, positions[s0:s1], None, tool_only=True)
        np.minimum.at(removal, cut.voxel, cut.entry + s0)
        feel = cut if big is None else stamp(big, positions[s0:s1], None, tool_only=True)[0]
        entry = feel.entry + s0
        present = removal[feel.voxel] >= entry
        rank = np.where(present, ranks[flat[feel.voxel]], ranks[EMPTY])
        np.maximum.at(best, entry, rank)
    by_rank = np.zeros(int(ranks.max()) + 1, dtype=np.uint8)
    by_rank[ranks] = np.arange(ranks.size, dtype=np.uint8)
    return by_rank[best], removal


def simulate(
    env: Environment,
    path: NDArray[np.float64] | Iterable[NDArray[np.float64]],
    *,
    shapes: ShapeSpec | None = None,
    sensor: SensorModel | None = None,
    exploration: str = "partial",
    contacts: int = 200,
    dt_s: float = 0.1,
    max_steps: int = 10_000_000,
) -> SimulationRun:
    """Mill along ``path`` (an (N, 3) array, or an iterable of such chunks for endless
    paths) until the stopping rule holds.

    exploration : ``partial`` (stop at the ``contacts``-th non-air contact), ``complete``
        (stop when every material voxel is removed) or ``path`` (use the whole path, at most
        ``max_steps`` steps).
    """
    shapes = shapes or ShapeSpec()
    sensor = sensor or SensorModel()
    if exploration not in ("partial", "complete", "path"):
        raise InputError(f"exploration must be partial, complete or path, got {exploration!r}")
    if contacts < 1:
        raise InputError(f"partial exploration needs at least one contact, got {contacts}")
    chunks = [path] if isinstance(path, np.ndarray) else path
    positions, readings, removal, n_contacts, stopped = _mill(
        env, chunks, shapes, sensor.contact_region, exploration, contacts, max_steps
    )
    end = positions.shape[0]
    rng = np.random.default_rng(sensor.seed)
    reported = readings
    if sensor.confusion is not None:
        c = np.asarray(sensor.confusion, dtype=float)
        if c.shape[0] != len(env.labels):
            raise InputError(f"confusion matrix is {c.shape}, the label table has {len(env.labels)} labels")
        cum = np.cumsum(c, axis=1)
        u = rng.random((end, 1))
        reported = np.minimum((u > cum[readings]).sum(axis=1), len(env.labels) - 1).astype(np.uint8)
    map_positions = positions
    if sensor.position_noise_mm > 0:
        map_positions = positions + rng.normal(0.0, sensor.position_noise_mm, positions.shape)
    final = env.volume.ravel().copy()
    final[removal < end] = EMPTY
    return SimulationRun(
        positions=positions,
        map_positions=map_positions,
        directions=motion_directions(map_positions),
        times=np.arange(end, dtype=np.float64) * dt_s,
        readings=reported,
        true_readings=readings,
        removal_step=removal,
        initial=env.volume,
        final=final.reshape(env.grid.shape),
        contacts=n_contacts,
        stopped=stopped,
    )


def reaches_grid(grid: Grid, positions: NDArray[np.float64], radius_mm: float) -> NDArray[np.bool_]:
    """Which tool centres come within ``radius_mm`` of the grid's box."""
    lo = grid.origin - radius_mm
    hi = grid.origin + grid.extent_mm + radius_mm
    inside: NDArray[np.bool_] = np.all((positions >= lo) & (positions <= hi), axis=1)
    return inside


def _mill(
    env: Environment,
    chunks: Iterable[NDArray[np.float64]],
    shapes: ShapeSpec,
    contact_region: str,
    exploration: str,
    contacts: int,
    max_steps: int,
) -> tuple[NDArray[np.float64], NDArray[np.uint8], NDArray[np.int64], int, str]:
    """Step loop over path chunks (compiled); returns positions, readings, removal steps."""
    from lmaps.simulation import _compiled

    grid = env.grid
    t, a, q = shapes.tool_diameter_mm, shapes.active_diameter_mm, shapes.subvoxel
    keys = np.arange(q**3, dtype=np.int64)
    cut_cache = StencilCache(grid, ShapeSpec(t, t, q))
    cut = cut_cache.packed(keys)
    feel = cut if contact_region == "tool" else StencilCache(grid, ShapeSpec(a, a, q)).packed(keys)
    ranks = env.labels.rank_array()
    by_rank = np.zeros(int(ranks.max()) + 1, dtype=np.uint8)
    by_rank[ranks] = np.arange(ranks.size, dtype=np.uint8)
    material = env.material.ravel()
    current = env.volume.ravel().copy()
    removal = np.full(grid.n_voxels, np.iinfo(np.int64).max, dtype=np.int64)
    remaining = int(material.sum())
    n_contacts, done, stopped = 0, 0, "path end"
    kept_p: list[NDArray[np.float64]] = []
    kept_r: list[NDArray[np.uint8]] = []
    kernel: Any = _compiled.mill
    for chunk in chunks:
        p = np.asarray(chunk, dtype=np.float64).reshape(-1, 3)[: max_steps - done]
        if not np.all(np.isfinite(p)):
            raise InputError("path positions must be finite")
        base, key = cut_cache.snap(p)
        readings = np.empty(p.shape[0], dtype=np.uint8)
        n, remaining, n_contacts, hit = kernel(
            cut.start,
            cut.offsets,
            cut.in_tool,
            key,
            feel.start,
            feel.offsets,
            feel.in_tool,
            key,
            base,
            np.asarray(grid.shape, dtype=np.int64),
            ranks,
            by_rank,
            material,
            current,
            removal,
            readings,
            done,
            remaining,
            n_contacts,
            contacts if exploration == "partial" else 0,
            exploration == "complete",
        )
        kept_p.append(p[:n])
        kept_r.append(readings[:n])
        done += n
        if hit:
            stopped = exploration
            break
        if done >= max_steps:
            break
    if done == 0:
        raise InputError("the path is empty")
    if not np.any(reaches_grid(grid, np.concatenate(kept_p), t / 2)):
        raise InputError("the tool never reaches the environment's grid: check the path's units and frame")
    removal[removal > done] = done
    return np.concatenate(kept_p), np.concatenate(kept_r), removal, n_contacts, stopped
