"""A map from a session's poses and forces and a classification timeline."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.building.grid import auto_grid, check_memory, vote_bytes_per_voxel
from lmaps.building.tips import TipOptions, Tips, tip_timeline
from lmaps.calibration.compliance import Compliance
from lmaps.calibration.tool import ToolModel
from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.votes import ReadingVotes, VoteCounter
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


@dataclass(frozen=True)
class StreamedMap:
    """A map built from streams of blocks (:func:`build_map_blocks`): the map, what the
    insertion reported, the time origin (ns) of its seconds, the estimated MB of its dense
    state, the entries kept and dropped, the largest deflection corrected (mm), and the
    reading votes of the entries when they were counted."""

    map: VoxelMap
    report: InsertReport
    t0_ns: int
    state_mb: float
    entries: int
    uncovered: int
    deflection_mm_max: float
    votes: ReadingVotes | None = None


@dataclass(frozen=True)
class EntryBlock:
    """The entries of one block as they went into the map (the map file's /timeline)."""

    tips: Tips
    times_s: NDArray[np.float64]
    labels: NDArray[np.uint8]


def build_map_blocks(
    poses: Callable[[], Iterable[PoseLog]],
    timeline: Callable[[], Iterable[Timeline]],
    tool: ToolModel,
    *,
    n_times: int,
    names: tuple[str, ...],
    frames: tuple[str, str] = ("base", "flange"),
    sensor: str = "fused",
    force: Callable[[], Iterable[ForceLog]] | None = None,
    compliance: Compliance | None = None,
    settings: MapSettings | None = None,
    grid: Grid | None = None,
    voxel_mm: float = 0.5,
    margin_mm: float = 1.0,
    labels: LabelTable | None = None,
    tip_options: TipOptions | None = None,
    max_memory_mb: float = 8192.0,
    chunk: int = 50_000,
    on_ready: Callable[[], None] | None = None,
    on_entries: Callable[[EntryBlock], None] | None = None,
    on_chunk: Callable[[int], None] | None = None,
    votes: bool = False,
) -> StreamedMap:
    """:func:`build_map` on streams: ``poses``, ``timeline`` (and ``force``) make a fresh
    iterator of time-ordered blocks on each call (the streams are read two or three times:
    coverage, the swept volume of an ``auto`` grid, the entries). The map, the report and
    every entry equal :func:`build_map`'s on the whole logs, the refusals too; memory holds
    the map and a few blocks. ``n_times``/``names`` : the timeline's length and label table;
    ``frames`` : the poses' (frame_id, child_frame_id); ``on_ready`` : called once the
    refusals are behind (before the entries); ``on_entries`` : each block of entries;
    ``votes`` : count the reading votes too (:mod:`lmaps.mapping.votes`; their dense state
    counts in the memory limit)."""
    from lmaps.building.stream import TipStream, scan_coverage
    from lmaps.calibration.tool import tip_positions

    settings = settings or MapSettings()
    labels = labels or LabelTable.default()
    options = tip_options or TipOptions()
    if compliance is not None and force is None:
        raise InputError("a compliance needs the session's force stream to correct the deflection")
    if n_times == 0:
        raise InputError("the classification timeline is empty: nothing to enter into the map")

    def times() -> Iterator[NDArray[np.int64]]:
        return (b.t_ns for b in timeline())

    cov, _ = scan_coverage(times(), poses(), options.max_gap_s)
    cov.check(options)

    def stream() -> TipStream:
        return TipStream(poses(), tool, force=force() if force is not None and compliance is not None else None,
                         compliance=compliance, options=options, frames=frames, total_kept=cov.kept)

    empty = np.zeros((0, 3))
    tip_positions(PoseLog(np.zeros(0, np.int64), empty, np.zeros((0, 4)), *frames), tool)  # the frame check
    if grid is None:
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        ts = stream()
        for b in times():
            at = ts.tips(b, directions=False).tips_mm
            if at.size:
                lo, hi = np.minimum(lo, at.min(axis=0)), np.maximum(hi, at.max(axis=0))
    lookup = label_lookup(names, SENSOR_MAPPINGS.get(sensor, {}), labels, f"{sensor} timeline")
    if grid is None:
        reach = max(settings.shapes.tool_diameter_mm, settings.shapes.active_diameter_mm) / 2
        grid = auto_grid(np.stack([lo, hi]), voxel_mm, reach, margin_mm)
    mb = check_memory(grid, max_memory_mb, vote_bytes_per_voxel(len(labels.names)) if votes else 0)
    if on_ready is not None:
        on_ready()
    m = VoxelMap(grid, labels, settings)
    counter = VoteCounter(m.stencils, len(labels.names)) if votes else None
    t0 = cov.first_kept_t
    ts = stream()
    deflection_max = 0.0
    for block in timeline():
        tips = ts.tips(block.t_ns)
        codes = lookup[block.codes.astype(np.int64)].astype(np.uint8)[tips.kept]
        times_s = (tips.t_ns - t0).astype(np.float64) * 1e-9
        for lo_i in range(0, codes.size, chunk):
            sl = slice(lo_i, lo_i + chunk)
            m.insert_batch(codes[sl], times_s[sl], tips.tips_mm[sl], tips.directions[sl])
            if counter is not None:
                counter.add(codes[sl], tips.tips_mm[sl], tips.directions[sl] if settings.directional else None)
            if on_chunk is not None:
                on_chunk(min(chunk, codes.size - lo_i))
        if codes.size:
            deflection_max = max(deflection_max, float(np.linalg.norm(tips.deflection_mm, axis=1).max()))
            if on_entries is not None:
                on_entries(EntryBlock(tips, times_s, codes))
    return StreamedMap(m, m.report, t0, mb, cov.kept, cov.n - cov.kept, deflection_max,
                       None if counter is None else counter.result())
