"""The map steps: ``lmaps map info`` (what a map holds), ``map query`` (q_M(t, P[, v])) and
``map view`` (a dense label volume of one temporal projection)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.voxel_map import InsertReport
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, step_scope
from lmaps.workflow.map_time import MapTime

if TYPE_CHECKING:
    from lmaps.formats.map_file import MapFile

__all__ = [
    "MapInfoOptions",
    "MapInfoResult",
    "MapQueryOptions",
    "MapQueryResult",
    "MapViewOptions",
    "MapViewResult",
    "map_info",
    "map_query",
    "map_view",
    "summarise_map",
]


# ---------------------------------------------------------------------------- info


@dataclass(frozen=True)
class MapInfoOptions(StepOptions):
    """Options of :func:`map_info` (``lmaps map info``)."""

    command: ClassVar[tuple[str, ...]] = ("map", "info")

    map: Path = arg(positional=True)


@dataclass(frozen=True)
class GridInfo:
    """origin_mm (3,) mm, voxel_mm mm, shape (nx, ny, nz), voxels = nx * ny * nz."""

    origin_mm: tuple[float, float, float]
    voxel_mm: float
    shape: tuple[int, int, int]
    voxels: int


@dataclass(frozen=True)
class LabelInfo:
    code: int
    name: str
    rank: int


@dataclass(frozen=True)
class SettingsInfo:
    """The map's optimisation level and shapes (diameters in mm)."""

    level: str
    directional: bool
    no_refill: bool
    tool_diameter_mm: float
    active_diameter_mm: float
    subvoxel: int


@dataclass(frozen=True)
class RunsPerVoxel:
    mean: float
    max: int


@dataclass(frozen=True)
class TimeSpan:
    """First and last time of any history run (s), None for an empty map."""

    first: float | None
    last: float | None


@dataclass(frozen=True)
class ProvenanceInfo:
    lmaps_version: str
    command_line: str


@dataclass(frozen=True)
class MapInfoResult(StepResult):
    """What ``lmaps map info --json`` prints. views[view][label] counts voxels per label of
    the first, ptm and tfm projections; history_bytes is the histories' size in memory."""

    grid: GridInfo
    labels: tuple[LabelInfo, ...]
    settings: SettingsInfo
    voxels_known: int
    runs: int
    runs_per_known_voxel: RunsPerVoxel
    history_bytes: int
    time_s: TimeSpan
    views: dict[str, dict[str, int]]
    insert_report: InsertReport
    volumes: tuple[str, ...]
    provenance: ProvenanceInfo


def summarise_map(mf: MapFile) -> MapInfoResult:
    """The numbers ``map info`` reports for a read :class:`lmaps.formats.map_file.MapFile`."""
    from lmaps.mapping.histories import BYTES_PER_RUN
    from lmaps.mapping.views import project

    m = mf.map
    h = m.histories()
    known = h.known()
    per_voxel = np.bincount(h.voxel, minlength=m.grid.n_voxels)[known]
    views = {}
    for view in ("first", "ptm", "tfm"):
        counts = np.bincount(project(h, view), minlength=len(m.labels))
        views[view] = {name: int(c) for name, c in zip(m.labels.names, counts, strict=True)}
    s = m.settings
    return MapInfoResult(
        grid=GridInfo(m.grid.origin_mm, m.grid.voxel_mm, m.grid.shape, m.grid.n_voxels),
        labels=tuple(
            LabelInfo(i, n, r) for i, (n, r) in enumerate(zip(m.labels.names, m.labels.ranks, strict=True))
        ),
        settings=SettingsInfo(
            s.level, s.directional, s.no_refill, s.shapes.tool_diameter_mm, s.shapes.active_diameter_mm,
            s.shapes.subvoxel,
        ),
        voxels_known=int(known.sum()),
        runs=h.n_runs,
        runs_per_known_voxel=RunsPerVoxel(
            float(per_voxel.mean()) if per_voxel.size else 0.0, int(per_voxel.max()) if per_voxel.size else 0
        ),
        history_bytes=h.n_runs * BYTES_PER_RUN,
        time_s=TimeSpan(
            float(h.t_first.min()) if h.n_runs else None, float(h.t_last.max()) if h.n_runs else None
        ),
        views=views,
        insert_report=m.report,
        volumes=tuple(sorted(mf.volumes)),
        provenance=ProvenanceInfo(mf.provenance.lmaps_version, mf.provenance.command_line),
    )


def map_info(options: MapInfoOptions, reporter: Reporter = NO_REPORT) -> MapInfoResult:
    """Grid, label table, settings, label counts per view and history statistics of a map."""
    from lmaps.formats.map_file import read_map

    with step_scope():
        return summarise_map(read_map(options.map))


# ---------------------------------------------------------------------------- query


def _vector_text(v: tuple[float, ...]) -> str:
    return ",".join(f"{x:g}" for x in v)


@dataclass(frozen=True)
class MapQueryOptions(StepOptions):
    """Options of :func:`map_query` (``lmaps map query``).

    at : tool centre (mm); time : for mode ``at``, seconds from the map's time origin or an
    absolute :class:`~lmaps.workflow.map_time.MapTime` (default: the map's last entry);
    direction : motion direction, to query the active shape S_v(v) instead of the tool S;
    mode : at, first, last (tfm) or last_occupied (ptm); fusion : hierarchy or majority.
    """

    command: ClassVar[tuple[str, ...]] = ("map", "query")

    map: Path = arg(positional=True)
    at: tuple[float, float, float] = arg()
    time: MapTime | float | None = arg(None)
    direction: tuple[float, float, float] | None = arg(None)
    mode: str = arg("at")
    fusion: str = arg("hierarchy")

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", MapTime.of(self.time))  # plain seconds -> MapTime

    def check(self) -> None:
        """Refuse options that cannot be used, before reading the map."""
        from lmaps.mapping.query import FUSIONS

        if self.fusion not in FUSIONS:
            raise InputError(f"unknown fusion {self.fusion!r}; use one of {', '.join(FUSIONS)}")
        if not np.all(np.isfinite(self.at)) or (self.direction is not None and not np.all(np.isfinite(self.direction))):
            raise InputError("--at and --direction must be finite numbers")
        if self.direction is not None and not np.linalg.norm(self.direction) > 0:
            raise InputError("--direction must not be zero; leave it out to query the whole tool shape")
        time = MapTime.of(self.time)
        if time is not None and not time.is_finite():
            raise InputError(f"--time must be a finite number of seconds, got {time.relative_s}")


@dataclass(frozen=True)
class MapQueryResult(StepResult):
    """What ``lmaps map query --json`` prints: the fused label (name and code), the time
    queried (s from the map's time origin), the shape used (tool or active) and how many of its voxels lie in the grid
    (``voxels``) or were clipped by it (``clipped``)."""

    label: str
    code: int
    time_s: float
    mode: str
    fusion: str
    shape: str
    voxels: int
    clipped: int


def map_query(options: MapQueryOptions, reporter: Reporter = NO_REPORT) -> MapQueryResult:
    """q_M(t, P[, v]): the fused label the map gives for a tool at P."""
    from lmaps.formats.map_file import read_map
    from lmaps.mapping.query import query_many, stamp_for_query

    o = options
    o.check()
    with step_scope():
        mf = read_map(o.map)
    m = mf.map
    p = np.array([o.at], dtype=np.float64)
    d = None if o.direction is None else np.array([o.direction], dtype=np.float64)
    time = MapTime.of(o.time)
    t = (m.t_last if np.isfinite(m.t_last) else 0.0) if time is None else time.seconds(mf.t0_ns, mf.clock)
    code = int(query_many(m, [t], p, d, mode=o.mode, fusion=o.fusion)[0])
    st = stamp_for_query(m, p, d)
    if st.voxel.size == 0:
        raise InputError(
            f"--at {_vector_text(o.at)}: the tool there lies wholly outside the map's grid (origin "
            f"{list(m.grid.origin_mm)} mm, extent {m.grid.extent_mm.tolist()} mm)"
        )
    return MapQueryResult(
        label=m.labels.names[code],
        code=code,
        time_s=t,
        mode=o.mode,
        fusion=o.fusion,
        shape="active" if d is not None else "tool",
        voxels=int(st.voxel.size),
        clipped=int(st.clipped.sum()),
    )


# ---------------------------------------------------------------------------- view

VOTES = "votes"  # the reading votes: a view from the map's entries, not its histories


def vote_view(path: Path, m: Any) -> NDArray[np.uint8]:
    """(n_voxels,) the reading votes of the map in ``path`` (``m``, read from it): those it
    stores (``lmaps build --votes``), else counted from the entries that built it (its
    /timeline, read in blocks)."""
    from lmaps.errors import FormatError
    from lmaps.formats.map_file import read_votes, timeline_blocks
    from lmaps.mapping.votes import VoteCounter, vote_labels

    stored = read_votes(path)
    if stored is not None:
        return vote_labels(stored, m.labels)
    counter = VoteCounter(m.stencils, len(m.labels.names))
    entered = False
    for b in timeline_blocks(path, ("labels", "positions_mm", "directions")):
        counter.add(b["labels"], b["positions_mm"], b["directions"] if m.settings.directional else None)
        entered = True
    if not entered:
        raise FormatError(f"{path}: the votes count the readings of the entries that built the map (its /timeline), "
                          "and this map has none; build it with lmaps build")
    return vote_labels(counter.result(), m.labels)



@dataclass(frozen=True)
class MapViewOptions(StepOptions):
    """Options of :func:`map_view` (``lmaps map view``): view ptm, tfm, first, at or as_of
    (with ``time``: seconds from the map's time origin or an absolute
    :class:`~lmaps.workflow.map_time.MapTime`), or votes (the reading votes, from the entries
    that built the map: :mod:`lmaps.mapping.votes`); output : the volume file (HDF5) to write."""

    command: ClassVar[tuple[str, ...]] = ("map", "view")

    map: Path = arg(positional=True)
    view: str = arg("tfm")
    time: MapTime | float | None = arg(None)
    output: Path = arg(Path("view.h5"), flag="-o")

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", MapTime.of(self.time))  # plain seconds -> MapTime

    def check(self) -> None:
        """Refuse a view, time or output name that cannot be used, before reading the map."""
        from lmaps.mapping.views import mode_name

        time = MapTime.of(self.time)
        if self.view != VOTES:
            try:
                mode_name(self.view)
            except InputError as err:
                raise InputError(f"{err}, or {VOTES}") from None
        if self.view != VOTES and mode_name(self.view) in ("at", "as_of") and (time is None or not time.is_finite()):
            got = "" if time is None else f", got {time}"
            raise InputError(f"--view {self.view} needs --time T: the time to project the map at{got}")
        self._check_output()

    def _check_output(self) -> None:
        if self.output.suffix.lower() not in (".h5", ".hdf5") and not self.output.is_dir():
            raise InputError(f"-o {self.output}: map view writes an HDF5 volume; name it .h5 (or "
                             ".hdf5); other formats such as NRRD are not supported yet")


@dataclass(frozen=True)
class MapViewResult(StepResult):
    """The volume file written (one volume named after the view)."""

    output: Path
    view: str
    counts: dict[str, int] = internal()  # voxels per label of the view
    volume: NDArray[np.uint8] = internal()  # (nx, ny, nz) label codes


def map_view(options: MapViewOptions, reporter: Reporter = NO_REPORT) -> MapViewResult:
    """Write a dense label volume of one temporal projection of the map."""
    from lmaps.formats.map_file import read_map, write_volume
    from lmaps.formats.provenance import Provenance
    from lmaps.mapping.views import project

    o = options
    o.check()
    with step_scope():
        mf = read_map(o.map)
        m = mf.map
        time = MapTime.of(o.time)
        t = None if time is None else time.seconds(mf.t0_ns, mf.clock)
        flat = vote_view(o.map, m) if o.view == VOTES else project(m.histories(), o.view, t)
        vol = flat.reshape(m.grid.shape)
        prov = Provenance.capture({"view": o.view, "time_s": t}, [o.map], o.command_line())
        write_volume(o.output, m.grid, m.labels, {o.view: vol}, prov)
    counts = np.bincount(vol.ravel(), minlength=len(m.labels))
    return MapViewResult(
        output=o.output,
        view=o.view,
        counts={n: int(c) for n, c in zip(m.labels.names, counts, strict=True)},
        volume=vol,
    )
