"""HDF5 map files (format ``map``, version 2) and label-volume files (format ``volume``).

Map layout::

    /                attrs: lmaps_format="map", lmaps_format_version=2, provenance,
                     time_units="s", length_units="mm", t0_ns (int64), clock (str),
                     frame_id (str: the frame of the map's mm, e.g. the robot base)
    /grid            attrs: origin_mm (3,), voxel_mm, shape (3,)
    /labels          names (N,) str, ranks (N,) int
    /settings        attrs: level, directional, no_refill, cut_reading (Opt 3; absent: False), tool_diameter_mm,
                     active_diameter_mm, subvoxel
    /histories       voxel (R,) int64, label (R,) uint8, t_first, t_last (R,) float64 s,
                     count (R,) uint32; sorted by voxel then time; attrs t_last
    /report          attrs: the cumulative InsertReport counts
    /volumes/NAME    optional (nx, ny, nz) uint8 label volumes on the same grid
                     (a simulation stores its ground truth 'initial' and 'final' here)
    /timeline/NAME   optional equal-length arrays of the entries that built the map
                     (times_s, positions_mm, directions, labels, ...)
    /votes           optional reading votes (lmaps.mapping.votes), for the voxels any entry met:
                     voxel (S,) int64, counts (S, L) uint32 (per label code), cut_reading (S,)
                     uint8, cut_entry (S,) int64 (the timeline row that cut it, -1: none;
                     absent in files written before 2026-12-25); attrs entries (how many
                     were counted)

Time: every time in a map (histories, /timeline times_s) is float seconds from the time
origin ``t0_ns``: int64 ns on the clock named ``clock`` ("recording": the recordings' clock,
for maps built by ``lmaps build``, whose t0 is the first entry's t_ns; "simulation": the
simulator's clock, origin 0). Version 1 files (before the origin was stored) still read,
with ``t0_ns = 0`` and ``clock = "unknown"``: their times are relative only.

A volume file holds one or more label volumes with their grid and label table.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError, LmapsError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import attr_text, check_format, kind_of, open_h5, read_array, read_attr, stamp_format
from lmaps.formats.provenance import Provenance
from lmaps.mapping.grid import Grid
from lmaps.mapping.histories import RUN_DTYPES, Histories
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.votes import ReadingVotes
from lmaps.mapping.voxel_map import InsertReport, MapSettings, VoxelMap

MAP_KIND, MAP_VERSION = "map", 2
UNKNOWN_CLOCK = "unknown"  # a version-1 file: no time origin recorded
VOLUME_KIND, VOLUME_VERSION = "volume", 1
_GZ: dict[str, Any] = {"compression": "gzip", "shuffle": True}


@dataclass(frozen=True)
class MapFile:
    """What a map file holds. t0_ns : the time origin (ns on ``clock``) that the map's
    second 0 corresponds to; clock : that clock's name (``unknown`` for version-1 files);
    frame_id : the frame the grid's millimetres are in (``base`` for version-1 files)."""

    map: VoxelMap
    provenance: Provenance
    volumes: dict[str, NDArray[np.uint8]]
    t0_ns: int = 0
    clock: str = UNKNOWN_CLOCK
    frame_id: str = "base"


def _write_grid_labels(f: Any, grid: Grid, labels: LabelTable) -> None:
    g = f.create_group("grid")
    g.attrs["origin_mm"] = np.asarray(grid.origin_mm)
    g.attrs["voxel_mm"] = grid.voxel_mm
    g.attrs["shape"] = np.asarray(grid.shape, dtype=np.int64)
    g.attrs["units"] = "mm"
    lg = f.create_group("labels")
    lg.create_dataset("names", data=np.array(labels.names, dtype=object), dtype=_str_dtype())
    lg.create_dataset("ranks", data=np.asarray(labels.ranks, dtype=np.int64))


def _str_dtype() -> Any:
    import h5py

    return h5py.string_dtype()


def _read_grid_labels(f: Any, path: Path) -> tuple[Grid, LabelTable]:
    try:
        g = f["grid"].attrs
        nx, ny, nz = (int(x) for x in g["shape"])
        ox, oy, oz = (float(x) for x in g["origin_mm"])
        grid = Grid((ox, oy, oz), float(g["voxel_mm"]), (nx, ny, nz))
        lg = f["labels"]
        names = tuple(str(n) for n in read_array(lg, "names", path, "label table", "str", (None,)))
        ranks = read_array(lg, "ranks", path, "label table", "int", (len(names),), np.int64)
        labels = LabelTable(names, tuple(int(r) for r in ranks))
    except KeyError as err:
        raise FormatError(f"{path}: missing {err} in grid or label table") from err
    except ValueError as err:  # not three values
        raise FormatError(f"{path}: damaged grid ({err})") from err
    except LmapsError as err:
        raise FormatError(f"{path}: {err}") from err
    return grid, labels


def _write_volumes(f: Any, volumes: dict[str, NDArray[np.uint8]], grid: Grid) -> None:
    if not volumes:
        return
    vg = f.create_group("volumes")
    for name, vol in volumes.items():
        if vol.shape != grid.shape:
            raise FormatError(f"volume {name!r} has shape {vol.shape}, grid is {grid.shape}")
        vg.create_dataset(name, data=vol.astype(np.uint8), chunks=True, **_GZ)


def _read_volumes(f: Any) -> dict[str, NDArray[np.uint8]]:
    if "volumes" not in f:
        return {}
    return {k: np.asarray(v[()], dtype=np.uint8) for k, v in f["volumes"].items()}


def write_map(
    path: str | Path,
    m: VoxelMap,
    provenance: Provenance,
    volumes: dict[str, NDArray[np.uint8]] | None = None,
    timeline: dict[str, NDArray[Any]] | None = None,
    *,
    t0_ns: int = 0,
    clock: str = UNKNOWN_CLOCK,
    frame_id: str = "base",
    votes: ReadingVotes | None = None,
) -> None:
    """Write a map (and optional label volumes on its grid, the timeline that built it:
    equal-length arrays such as times_s, positions_mm, directions, labels, and its entries'
    reading votes) atomically. t0_ns : the time origin (int64 ns on ``clock``) of the map's
    seconds; frame_id : the frame of the grid's mm."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        _write_body(f, m, provenance, volumes or {}, t0_ns, clock, frame_id, votes)
        if timeline:
            tg = f.create_group("timeline")
            for name, arr in timeline.items():
                tg.create_dataset(name, data=arr, **({"chunks": True, **_GZ} if arr.size else {}))


def _write_body(
    f: Any, m: VoxelMap, provenance: Provenance, volumes: dict[str, NDArray[np.uint8]], t0_ns: int, clock: str,
    frame_id: str, votes: ReadingVotes | None = None,
) -> None:
    """Everything of a map file but its /timeline."""
    h = m.histories()
    stamp_format(f, MAP_KIND, MAP_VERSION)
    f.attrs.update(provenance.to_attrs())
    f.attrs["time_units"] = "s"
    f.attrs["length_units"] = "mm"
    f.attrs["t0_ns"] = np.int64(t0_ns)
    f.attrs["clock"] = str(clock)
    f.attrs["frame_id"] = str(frame_id)
    _write_grid_labels(f, m.grid, m.labels)
    s = f.create_group("settings")
    s.attrs.update(
        level=m.settings.level,
        directional=m.settings.directional,
        no_refill=m.settings.no_refill,
        cut_reading=m.settings.cut_reading,
        **asdict(m.settings.shapes),
    )
    hg = f.create_group("histories")
    hg.attrs["t_last"] = m.t_last
    for k in RUN_DTYPES:
        data = getattr(h, k)
        hg.create_dataset(k, data=data, **({"chunks": True, **_GZ} if data.size else {}))
    hg["t_first"].attrs["units"] = hg["t_last"].attrs["units"] = "s"
    f.create_group("report").attrs.update(asdict(m.report))
    _write_volumes(f, volumes, m.grid)
    if votes is not None:
        _write_votes(f, votes, m)


def _write_votes(f: Any, votes: ReadingVotes, m: VoxelMap) -> None:
    if votes.counts.shape != (m.grid.n_voxels, len(m.labels.names)):
        raise FormatError(f"votes of shape {votes.counts.shape} for a map of {m.grid.n_voxels} voxels "
                          f"and {len(m.labels.names)} labels")
    g = f.create_group("votes")
    met = np.flatnonzero(votes.seen)
    g.attrs["entries"] = np.int64(votes.entries)
    arrays: list[tuple[str, NDArray[Any]]] = [("voxel", met.astype(np.int64)), ("counts", votes.counts[met]),
                                              ("cut_reading", votes.cut_reading[met])]
    if votes.cut_entry is not None:
        arrays.append(("cut_entry", votes.cut_entry[met].astype(np.int64)))
    for name, data in arrays:
        g.create_dataset(name, data=data, **({"chunks": True, **_GZ} if data.size else {}))


def read_cut_entries(path: str | Path) -> tuple[NDArray[np.int64], int] | None:
    """(the entry that cut each voxel, -1 where none; the entries counted) from a map file's
    /votes, reading nothing else of them; None if it keeps none (no /votes, or written before
    the cut entries were kept)."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, MAP_KIND, MAP_VERSION)
        if "votes" not in f or "cut_entry" not in f["votes"]:
            return None
        grid, _ = _read_grid_labels(f, path)
        g = f["votes"]
        voxel = read_array(g, "voxel", path, "map votes", "int", None, np.int64)
        cut = read_array(g, "cut_entry", path, "map votes", "int", voxel.shape, np.int64)
        entries = read_attr(g, "entries", path, "map votes", "int")
    n = grid.n_voxels
    if voxel.size and (voxel.min() < 0 or voxel.max() >= n or np.any(np.diff(voxel) <= 0)):
        raise FormatError(f"{path}: /votes/voxel holds indices outside the grid's {n} voxels or out of order")
    if cut.size and (cut.min() < -1 or cut.max() >= entries):
        raise FormatError(f"{path}: /votes/cut_entry holds entries outside the {entries} counted")
    out = np.full(n, -1, np.int64)
    out[voxel] = cut
    return out, int(entries)


def read_votes(path: str | Path) -> ReadingVotes | None:
    """The reading votes a map file holds (None if it has none)."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, MAP_KIND, MAP_VERSION)
        if "votes" not in f:
            return None
        grid, labels = _read_grid_labels(f, path)
        n, n_labels = grid.n_voxels, len(labels.names)
        g = f["votes"]
        voxel = read_array(g, "voxel", path, "map votes", "int", None, np.int64)
        counts = read_array(g, "counts", path, "map votes", "int", None, np.uint32)
        cut = read_array(g, "cut_reading", path, "map votes", "int", None, np.uint8)
        entries = read_attr(g, "entries", path, "map votes", "int")
        cut_entry = read_array(g, "cut_entry", path, "map votes", "int", voxel.shape, np.int64) \
            if "cut_entry" in g else None
    s = voxel.size
    if counts.shape != (s, n_labels) or cut.shape != (s,):
        raise FormatError(f"{path}: /votes arrays of shapes {counts.shape} and {cut.shape} for {s} voxels and "
                          f"{n_labels} labels")
    if s and (voxel.min() < 0 or voxel.max() >= n or np.any(np.diff(voxel) <= 0)):
        raise FormatError(f"{path}: /votes/voxel holds indices outside the grid's {n} voxels or out of order")
    if np.any(cut >= n_labels):
        raise FormatError(f"{path}: /votes/cut_reading holds a code beyond the {n_labels} labels")
    out = ReadingVotes(np.zeros((n, n_labels), np.uint32), np.zeros(n, np.uint8), np.zeros(n, bool), int(entries))
    out.counts[voxel] = counts
    out.cut_reading[voxel] = cut
    out.seen[voxel] = True
    if cut_entry is not None:
        if cut_entry.size and (cut_entry.min() < -1 or cut_entry.max() >= entries):
            raise FormatError(f"{path}: /votes/cut_entry holds entries outside the {entries} counted")
        full = np.full(n, -1, np.int64)
        full[voxel] = cut_entry
        out = replace(out, cut_entry=full)
    return out


class MapWriter:
    """A map file written while the map is built: the /timeline in blocks as the entries are
    made (:meth:`append_timeline`), the map itself at the end (:meth:`finish`). The file
    appears (atomically) only when the ``with`` block of :func:`open_map_writer` ends
    without an error; its arrays equal those :func:`write_map` writes."""

    #: rows per HDF5 chunk of the /timeline datasets
    CHUNK_ROWS = 1 << 14

    def __init__(self, f: Any) -> None:
        self._f = f
        self._tg: Any = None
        self._finished = False

    def append_timeline(self, block: dict[str, NDArray[Any]]) -> None:
        """Append equal-length arrays (the same names every time) to the /timeline datasets."""
        if self._tg is None:
            self._tg = self._f.create_group("timeline")
            for name, arr in block.items():
                a = np.asarray(arr)
                self._tg.create_dataset(name, shape=(0, *a.shape[1:]), maxshape=(None, *a.shape[1:]), dtype=a.dtype,
                                        chunks=(self.CHUNK_ROWS, *a.shape[1:]), **_GZ)
        if set(block) != set(self._tg):
            raise FormatError(f"map timeline block with arrays {sorted(block)}, expected {sorted(self._tg)}")
        for name, arr in block.items():
            ds = self._tg[name]
            n = ds.shape[0]
            ds.resize(n + len(arr), axis=0)
            ds[n:] = arr

    def finish(
        self,
        m: VoxelMap,
        provenance: Provenance,
        volumes: dict[str, NDArray[np.uint8]] | None = None,
        *,
        t0_ns: int = 0,
        clock: str = UNKNOWN_CLOCK,
        frame_id: str = "base",
        votes: ReadingVotes | None = None,
    ) -> None:
        """Write the map (as :func:`write_map` does); the file is complete."""
        _write_body(self._f, m, provenance, volumes or {}, t0_ns, clock, frame_id, votes)
        self._finished = True


@contextmanager
def open_map_writer(path: str | Path) -> Iterator[MapWriter]:
    """A :class:`MapWriter` on ``path`` (atomic: nothing appears unless :meth:`MapWriter.finish`
    was called and the block ends without an error)."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        w = MapWriter(f)
        yield w
        if not w._finished:
            raise FormatError(f"{path}: map writer closed before the map was written")


def read_timeline(path: str | Path) -> dict[str, NDArray[Any]]:
    """The /timeline arrays of a map file (empty if it has none)."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, MAP_KIND, MAP_VERSION)
        if "timeline" not in f:
            return {}
        return {k: np.asarray(v[()]) for k, v in f["timeline"].items()}


def timeline_blocks(path: str | Path, names: tuple[str, ...], rows: int = 1 << 18) -> Iterator[dict[str, NDArray[Any]]]:
    """The /timeline arrays ``names`` of a map file, ``rows`` entries at a time (in order;
    nothing if it has no timeline)."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, MAP_KIND, MAP_VERSION)
        g = f.get("timeline")
        if g is None or not all(n in g for n in names):
            return
        n_rows = int(g[names[0]].shape[0])
        for start in range(0, n_rows, rows):
            yield {n: np.asarray(g[n][start : start + rows]) for n in names}


def read_map(path: str | Path) -> MapFile:
    """Read a map file; refuses other files and newer format versions."""
    path = Path(path)
    with open_h5(path) as f:
        version = check_format(f, path, MAP_KIND, MAP_VERSION)
        grid, labels = _read_grid_labels(f, path)
        try:
            s = f["settings"].attrs
            shapes = ShapeSpec(
                float(s["tool_diameter_mm"]), float(s["active_diameter_mm"]), int(s["subvoxel"])
            )
            settings = MapSettings(
                bool(s["directional"]), bool(s["no_refill"]), shapes, bool(s.get("cut_reading", False))
            )
            hg = f["histories"]
            cols = {k: np.asarray(hg[k][()], dtype=t) for k, t in RUN_DTYPES.items()}
            t_last = float(hg.attrs["t_last"])
            rg = f["report"]
            report = InsertReport(
                **{k.name: read_attr(rg, k.name, path, "insertion report", "int") for k in fields(InsertReport)}
            )
            volumes = _read_volumes(f)
        except (KeyError, OSError, TypeError) as err:
            raise FormatError(f"{path}: damaged map file ({err})") from err
        prov = Provenance.from_attrs(f.attrs)
        t0_ns, clock = _time_origin(f, path, version)
        frame_id = attr_text(f.attrs.get("frame_id", "base"))
    n = {c.size for c in cols.values()}
    if len(n) != 1:
        raise FormatError(f"{path}: history columns have different lengths {sorted(n)}")
    if cols["voxel"].size and (
        np.any(np.diff(cols["voxel"]) < 0) or cols["voxel"][-1] >= grid.n_voxels or cols["voxel"][0] < 0
    ):
        raise FormatError(f"{path}: histories are not sorted voxel indices inside the grid")
    h = Histories(**cols, n_voxels=grid.n_voxels)
    m = VoxelMap.from_histories(grid, labels, settings, h, t_last=t_last)
    m.report = report
    return MapFile(m, prov, volumes, t0_ns, clock, frame_id)


def _time_origin(f: Any, path: Path, version: int) -> tuple[int, str]:
    """(t0_ns, clock) of an open map file; version 1 had none: (0, "unknown")."""
    if version < 2:
        return 0, UNKNOWN_CLOCK
    try:
        return int(f.attrs["t0_ns"]), attr_text(f.attrs["clock"])
    except (KeyError, TypeError, ValueError) as err:
        raise FormatError(f"{path}: map file version {version} without a valid time origin ({err})") from err


def read_time_origin(path: str | Path) -> tuple[int, str]:
    """(t0_ns, clock) of a map file without reading its histories."""
    path = Path(path)
    with open_h5(path) as f:
        version = check_format(f, path, MAP_KIND, MAP_VERSION)
        return _time_origin(f, path, version)


def write_volume(
    path: str | Path,
    grid: Grid,
    labels: LabelTable,
    volumes: dict[str, NDArray[np.uint8]],
    provenance: Provenance,
) -> None:
    """Write label volumes (e.g. a ground truth or a map view) atomically."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, VOLUME_KIND, VOLUME_VERSION)
        f.attrs.update(provenance.to_attrs())
        _write_grid_labels(f, grid, labels)
        _write_volumes(f, volumes, grid)


_GRID_KINDS = {MAP_KIND: MAP_VERSION, VOLUME_KIND: VOLUME_VERSION, "truth": 1}


def _grid_file(f: Any, path: Path) -> tuple[Grid, LabelTable]:
    """Grid and labels of an open map, volume or milling truth file (the same layout)."""
    found = kind_of(f)
    kind = found if found in _GRID_KINDS else VOLUME_KIND  # check_format names what it found
    check_format(f, path, kind, _GRID_KINDS[kind])
    if "grid" not in f:
        raise FormatError(f"{path}: this {kind} file has no grid (a truth file of a milling session has one)")
    return _read_grid_labels(f, path)


def read_grid(path: str | Path) -> tuple[Grid, LabelTable]:
    """The grid and label table of a map, volume or milling truth file."""
    path = Path(path)
    with open_h5(path) as f:
        return _grid_file(f, path)


def read_volumes(path: str | Path) -> tuple[Grid, LabelTable, dict[str, NDArray[np.uint8]]]:
    """Label volumes with their grid and labels from a volume file, the /volumes of a map file
    or the environment of a synthetic milling truth file (same layout)."""
    path = Path(path)
    with open_h5(path) as f:
        grid, labels = _grid_file(f, path)
        volumes = _read_volumes(f)
    if not volumes:
        raise FormatError(f"{path}: holds no label volumes")
    return grid, labels, volumes
