"""A map from a session's poses and forces and a classification timeline."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.building.grid import auto_grid, check_memory
from lmaps.building.tips import TipOptions, Tips, tip_timeline
from lmaps.calibration.compliance import Compliance
from lmaps.calibration.tool import ToolModel
from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.voxel_map import InsertReport, MapSettings, VoxelMap
from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, label_lookup
from lmaps.sensing.timeline import Timeline
from lmaps.types import ForceLog, PoseLog

SENSOR_MAPPINGS: dict[str, Mapping[str, str]] = {"force": FORCE_TO_MAP, "audio": AUDIO_TO_MAP, "fused": {}}


@dataclass(frozen=True)
class BuiltMap:
    """The map, the entries it was built from and what the insertion reported."""

    map: VoxelMap
    tips: Tips
    labels: NDArray[np.uint8]
    times_s: NDArray[np.float64]
    t0_ns: int
    report: InsertReport
    state_mb: float


def map_labels(timeline: Timeline, sensor: str, table: LabelTable) -> NDArray[np.uint8]:
    """Timeline codes as codes of the map's label table (by name, through the sensor's mapping)."""
    lookup = label_lookup(timeline.names, SENSOR_MAPPINGS.get(sensor, {}), table, f"{sensor} timeline")
    return lookup[timeline.codes.astype(np.int64)].astype(np.uint8)


def build_map(
    poses: PoseLog,
    timeline: Timeline,
    tool: ToolModel,
    *,
    sensor: str = "fused",
    force: ForceLog | None = None,
    compliance: Compliance | None = None,
    settings: MapSettings | None = None,
    grid: Grid | None = None,
    voxel_mm: float = 0.5,
    margin_mm: float = 1.0,
    labels: LabelTable | None = None,
    tip_options: TipOptions | None = None,
    max_memory_mb: float = 8192.0,
    chunk: int = 50_000,
    on_chunk: Callable[[int], None] | None = None,
) -> BuiltMap:
    """Enter a classification timeline at the (calibrated, deflection-corrected) tip positions."""
    settings = settings or MapSettings()
    labels = labels or LabelTable.default()
    if compliance is not None and force is None:
        raise InputError("a compliance needs the session's force stream to correct the deflection")
    tips = tip_timeline(poses, timeline.t_ns, tool, force=force, compliance=compliance, options=tip_options)
    codes = map_labels(timeline, sensor, labels)[tips.kept]
    if grid is None:
        reach = max(settings.shapes.tool_diameter_mm, settings.shapes.active_diameter_mm) / 2
        grid = auto_grid(tips.tips_mm, voxel_mm, reach, margin_mm)
    mb = check_memory(grid, max_memory_mb)
    m = VoxelMap(grid, labels, settings)
    t0 = int(tips.t_ns[0])
    times = (tips.t_ns - t0).astype(np.float64) * 1e-9
    for lo in range(0, codes.size, chunk):
        sl = slice(lo, lo + chunk)
        m.insert_batch(codes[sl], times[sl], tips.tips_mm[sl], tips.directions[sl])
        if on_chunk is not None:
            on_chunk(min(chunk, codes.size - lo))
    return BuiltMap(m, tips, codes, times, t0, m.report, mb)
