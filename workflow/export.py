"""The export step: ``lmaps map export MAP -o FILE``: a map (or its history) in a format
other tools read (3D Slicer, ParaView, Foxglove, mesh viewers).

Every format is one writer ``write_X(request: ExportRequest) -> ExportSummary`` named in
:data:`EXPORTERS`; :func:`export_map` checks everything before any writer runs, so a
refused export writes nothing.

Single volumes (``.nrrd``, ``.seg.nrrd``, ``.vti``, ``.ply``) show one projection
(``--view``, with ``--time`` for ``at``/``as_of``). Histories (``.seq.nrrd``, ``.pvd``,
``.mcap``) hold ``as_of`` frames: the map as it stood at each frame time, from the entries
up to then (never looking ahead, as ``at`` would). Frame times: every ``--every`` seconds
from the first entry to the last (and the last entry's time), or by default the times at
which some voxel's label changed, thinned to at most :data:`DEFAULT_MAX_FRAMES` evenly
spaced frames from the first change to the last (the last frame is always the final map).
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, check_distinct, step_scope
from lmaps.workflow.map_time import MapTime

if TYPE_CHECKING:
    from lmaps.formats.export_request import ExportRequest, ExportSummary
    from lmaps.formats.map_file import MapFile

__all__ = [
    "DEFAULT_MAX_FRAMES",
    "EXPORTERS",
    "HISTORY_FORMATS",
    "MAX_FRAMES",
    "ExportOptions",
    "ExportResult",
    "export_map",
    "format_of",
    "frame_times",
    "read_transform",
    "writer_for",
]

# format (the file suffix without its dot) -> "module:function" of its writer, imported
# only when used (each exporter pulls in its own libraries: pynrrd, mcap, scikit-image, ...).
EXPORTERS: dict[str, str] = {
    "seg.nrrd": "lmaps.formats.export_nrrd:write_seg_nrrd",
    "seq.nrrd": "lmaps.formats.export_nrrd:write_seq_nrrd",
    "nrrd": "lmaps.formats.export_nrrd:write_nrrd",
    "vti": "lmaps.formats.export_vtk:write_vti",
    "pvd": "lmaps.formats.export_vtk:write_pvd",
    "ply": "lmaps.formats.export_ply:write_ply",
    "mcap": "lmaps.formats.export_mcap:write_mcap",
}
HISTORY_FORMATS = frozenset({"seq.nrrd", "pvd", "mcap"})  # as_of frames over time
DEFAULT_MAX_FRAMES = 1000  # change times beyond this are thinned to evenly spaced frames
MAX_FRAMES = 100_000  # --every finer than this many frames is refused
RIGID_TOLERANCE = 1e-6


def _suffixes() -> str:
    return ", ".join("." + k for k in EXPORTERS)


def format_of(path: Path, fmt: str | None = None) -> str:
    """The export format of ``path``: ``fmt`` when given (with or without a leading dot),
    else the longest suffix in :data:`EXPORTERS` that the name ends with (``.seg.nrrd``
    before ``.nrrd``). An unknown one is an InputError listing the known suffixes."""
    if fmt is not None:
        key = fmt.lower().removeprefix(".")
        if key not in EXPORTERS:
            raise InputError(f"--format {fmt}: unknown export format; use one of {_suffixes()}")
        return key
    name = path.name.lower()
    for key in sorted(EXPORTERS, key=len, reverse=True):
        if name.endswith("." + key):
            return key
    raise InputError(f"-o {path}: unknown export suffix; name it one of {_suffixes()} (or give --format)")


def writer_for(fmt: str) -> Callable[[ExportRequest], ExportSummary]:
    """The writer function of a format of :data:`EXPORTERS`, imported by name."""
    module, _, func = EXPORTERS[fmt].partition(":")
    writer: Callable[[ExportRequest], ExportSummary] = getattr(importlib.import_module(module), func)
    return writer


# ---------------------------------------------------------------------------- transform


def _matrix(numbers: list[float] | tuple[float, ...], what: str) -> NDArray[np.float64]:
    if len(numbers) != 16:
        raise InputError(f"--transform {what}: expected 16 numbers (a 4x4 matrix, row by row), got {len(numbers)}")
    m = np.asarray(numbers, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(m)):
        raise InputError(f"--transform {what}: the matrix holds a non-finite number")
    return m


def read_transform(value: tuple[float, ...] | Path, *, allow_unpinned: bool = False) -> NDArray[np.float64]:
    """(4, 4) matrix from 16 numbers (row-major), a text file of 16 numbers (.txt/.csv:
    separated by spaces, commas or new lines; ``#`` starts a comment) or an lmaps
    registration file (``lmaps register -o REG.h5``; one with unpinned directions only if
    ``allow_unpinned``). Not yet checked for rigidity (:func:`check_rigid`)."""
    from lmaps.formats._hdf5 import file_kind

    if not isinstance(value, Path):
        return _matrix(list(value), ",".join(f"{x:g}" for x in value))
    if value.suffix.lower() in (".h5", ".hdf5") and value.is_file() and file_kind(value) == "registration":
        from lmaps.formats.registration_file import read_applied_transform

        # lmaps register's transform: map base frame -> volume frame
        return read_applied_transform(value, allow_unpinned=allow_unpinned)
    if value.suffix.lower() in (".tfm", ".h5", ".mat"):
        raise InputError(
            f"--transform {value}: ITK/Slicer transform files are not read; "
            "give the 4x4 matrix as 16 numbers, in a .txt/.csv file, or a registration file of lmaps register"
        )
    if not value.is_file():
        raise InputError(f"--transform {value}: no such file (give 16 numbers or a .txt/.csv file of them)")
    try:
        text = value.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"--transform {value}: cannot read it as text ({err.__class__.__name__})") from err
    words = [w for line in text.splitlines() for w in re.split(r"[\s,;]+", line.split("#")[0]) if w]
    try:
        numbers = [float(w) for w in words]
    except ValueError:
        bad = next(w for w in words if not _is_number(w))
        raise InputError(f"--transform {value}: {bad!r} is not a number (expected 16 numbers)") from None
    return _matrix(numbers, str(value))


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def check_rigid(m: NDArray[np.float64], what: str = "--transform") -> None:
    """Refuse a matrix that is not a rigid motion: R^T R = I and det R = +1 within 1e-6,
    last row 0 0 0 1 (a scaled, sheared or mirrored matrix would distort the voxels)."""
    r = m[:3, :3]
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], rtol=0, atol=RIGID_TOLERANCE):
        raise InputError(f"{what}: the last row must be 0 0 0 1, got {' '.join(f'{x:g}' for x in m[3])}")
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > RIGID_TOLERANCE:
        raise InputError(
            f"{what}: not rigid (R^T R differs from I by {err:.3g}; scale or shear?); "
            "give a rotation and a translation in mm"
        )
    det = float(np.linalg.det(r))
    if abs(det - 1.0) > RIGID_TOLERANCE:
        raise InputError(f"{what}: not rigid (det R = {det:.6g}, a mirror); give a proper rotation")


# ---------------------------------------------------------------------------- frames


def frame_times(t_first: NDArray[np.float64], t_end: float, every: float | None) -> NDArray[np.float64]:
    """(K,) increasing frame times (s from the origin) of a history export. t_first : the
    runs' start times (s); t_end : the map's last entry (s); every : s between frames, or
    None for the change times (thinned to DEFAULT_MAX_FRAMES). See the module doc."""
    changes = np.unique(t_first)
    if changes.size == 0:
        return np.zeros(0)
    if every is None:
        if changes.size <= DEFAULT_MAX_FRAMES:
            return np.asarray(changes, dtype=np.float64)
        return np.linspace(changes[0], changes[-1], DEFAULT_MAX_FRAMES)
    start, end = float(changes[0]), max(float(t_end), float(changes[-1]))
    n = int(np.floor((end - start) / every + 1e-9)) + 1
    if n > MAX_FRAMES:
        raise InputError(f"--every {every:g}: {n} frames over the map's {end - start:g} s; at most {MAX_FRAMES}")
    times = start + every * np.arange(n, dtype=np.float64)
    if end - times[-1] > 1e-9 * max(1.0, abs(end)):
        times = np.append(times, end)  # the last frame is the final map
    return times


# ---------------------------------------------------------------------------- the step


@dataclass(frozen=True)
class ExportOptions(StepOptions):
    """Options of :func:`export_map` (``lmaps map export``).

    output : the file to write; format : a key of :data:`EXPORTERS` (default from the
    suffix); view : ptm, tfm, first, at or as_of (single-volume formats); time : for at /
    as_of, seconds from the map's origin or an absolute :class:`MapTime`; labels : label
    names to export (default every label but unknown); transform : rigid 4x4 from the
    map's frame to the output frame (mm), as 16 numbers (row-major), a text file of them
    or a registration file of ``lmaps register`` (its map -> volume transform); every : s
    between history frames (history formats; default the change times); allow_unpinned : apply
    a registration that lists directions its map could not pin (refused otherwise).
    """

    command: ClassVar[tuple[str, ...]] = ("map", "export")

    map: Path = arg(positional=True)
    output: Path = arg(flag="-o")
    format: str | None = arg(None)
    view: str = arg("tfm")
    time: MapTime | float | None = arg(None)
    labels: tuple[str, ...] = arg(())
    transform: tuple[float, ...] | Path | None = arg(None)
    every: float | None = arg(None)
    allow_unpinned: bool = arg(False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", MapTime.of(self.time))  # plain seconds -> MapTime

    def check(self) -> str:
        """Refuse options that cannot be used, before reading anything; returns the format."""
        from lmaps.mapping.views import mode_name

        fmt = format_of(self.output, self.format)
        view = mode_name(self.view)
        time = MapTime.of(self.time)
        if time is not None and not time.is_finite():
            raise InputError(f"--time must be a finite number of seconds, got {time.relative_s}")
        if fmt in HISTORY_FORMATS:
            if time is not None or view != "last":
                raise InputError(
                    f"-o {self.output}: a history export (.{fmt}) holds as_of frames over the whole "
                    "map; --view/--time are for single volumes (use --every for the frames)"
                )
            if self.every is not None and not (np.isfinite(self.every) and self.every > 0):
                raise InputError(f"--every must be a positive number of seconds, got {self.every}")
        else:
            if self.every is not None:
                kinds = ", ".join("." + f for f in sorted(HISTORY_FORMATS))
                raise InputError(f"--every is for history exports ({kinds}); .{fmt} holds one volume")
            if view in ("at", "as_of") and time is None:
                raise InputError(f"--view {self.view} needs --time T: the time to project the map at")
            if view not in ("at", "as_of") and time is not None:
                raise InputError(f"--time is for --view at or as_of, not {self.view}")
        if self.transform is not None and not isinstance(self.transform, Path):
            read_transform(self.transform)
        folder = self.output.parent if str(self.output.parent) else Path()
        if not folder.is_dir():
            raise InputError(f"-o {self.output}: folder {folder} does not exist")
        return fmt


@dataclass(frozen=True)
class ExportResult(StepResult):
    """What ``lmaps map export --json`` prints: the file (and every file) written, its
    format, the view (``as_of`` for histories) and time (s from the origin), the frames and
    bytes written, the map's frame and time origin (ns on ``clock``), notes for the user."""

    output: Path
    format: str
    view: str
    time_s: float | None
    frames: int
    bytes: int
    files: tuple[str, ...]
    frame_id: str
    t0_ns: int
    clock: str
    notes: tuple[str, ...]


def _time_in_history(mf: MapFile, time: MapTime) -> float:
    from lmaps.mapping.views import known_since

    t = time.seconds(mf.t0_ns, mf.clock)
    h = mf.map.histories()
    first, last = known_since(h), mf.map.t_last
    if h.n_runs == 0:
        raise InputError(f"--time {time}: the map holds no history (no entry was inside its grid)")
    if not first <= t <= last:
        raise InputError(
            f"--time {time}: {t:g} s lies outside the map's history ({first:g} .. {last:g} s from its origin)"
        )
    return t


def _labels(mf: MapFile, names: tuple[str, ...]) -> tuple[str, ...]:
    table = mf.map.labels.names
    for n in names:
        if n == table[0]:
            raise InputError(f"--labels {n}: {n} is the background of every export, not a label to select")
        if n not in table:
            raise InputError(f"--labels {n}: no such label; the map's labels are {', '.join(table[1:])}")
    return tuple(dict.fromkeys(names))


def _tool(
    timeline: dict[str, NDArray[Any]],
) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None, NDArray[np.uint8] | None]:
    """(times s, tips mm, label codes) of the entries that built the map, from its /timeline
    (None when the file has none)."""
    t, p, lab = (timeline.get(k) for k in ("times_s", "positions_mm", "labels"))
    if t is None or p is None or lab is None or not (len(t) == len(p) == len(lab)) or np.ndim(p) != 2:
        return None, None, None
    return (
        np.asarray(t, dtype=np.float64),
        np.asarray(p, dtype=np.float64).reshape(-1, 3),
        np.asarray(lab, dtype=np.uint8),
    )


def export_map(options: ExportOptions, reporter: Reporter = NO_REPORT) -> ExportResult:
    """Write a map (one view, or its as_of history) in the format of the output's suffix.
    Every refusal (unknown suffix, a time outside the history, a view without its time, a
    transform that is not rigid, an output over an input) comes before anything is written."""
    from lmaps.formats._atomic import protect
    from lmaps.formats.export_request import ExportRequest
    from lmaps.formats.map_file import read_map, read_timeline

    o = options
    fmt = o.check()
    inputs = [o.map] + ([o.transform] if isinstance(o.transform, Path) else [])
    with step_scope():
        check_distinct([o.output], inputs)
        transform = np.eye(4) if o.transform is None else read_transform(o.transform, allow_unpinned=o.allow_unpinned)
        check_rigid(transform)
        transform[3] = (0.0, 0.0, 0.0, 1.0)  # exactly: within the tolerance is not exact
        writer = writer_for(fmt)  # an exporter missing its library fails here, before reading
        mf = read_map(o.map)
        time = MapTime.of(o.time)
        t = None if time is None else _time_in_history(mf, time)
        labels = _labels(mf, o.labels)
        h = mf.map.histories()
        history = fmt in HISTORY_FORMATS
        frames = frame_times(h.t_first, mf.map.t_last, o.every) if history else None
        if frames is not None and frames.size == 0:
            raise InputError(f"{o.map}: the map holds no history to replay (no entry was inside its grid)")
        tool_t, tool_mm, tool_labels = _tool(read_timeline(o.map))
        request = ExportRequest(
            path=o.output,
            map=mf.map,
            view="as_of" if history else o.view,
            time_s=t,
            frame_times_s=frames,
            labels=labels,
            transform=transform,
            frame_id=mf.frame_id,
            t0_ns=mf.t0_ns,
            clock=mf.clock,
            tool_t_s=tool_t,
            tool_mm=tool_mm,
            tool_labels=tool_labels,
            tool_diameter_mm=mf.map.settings.shapes.tool_diameter_mm,
            command_line=o.command_line(),
            source_sha256=_sha256(o.map),
            map_command_line=mf.provenance.command_line,
        )
        protect(inputs)
        with reporter.task(f"writing {o.output.name}", None):
            summary = writer(request)
    given = o.transform is not None
    frame_note = (
        f"coordinates: mm in the map's frame {mf.frame_id!r} moved by --transform"
        if given
        else f"coordinates: mm in the map's frame {mf.frame_id!r} (no --transform given)"
    )
    return ExportResult(
        output=o.output,
        format=fmt,
        view=request.view,
        time_s=t,
        frames=summary.frames,
        bytes=summary.bytes,
        files=summary.files,
        frame_id=mf.frame_id,
        t0_ns=mf.t0_ns,
        clock=mf.clock,
        notes=(frame_note, *summary.notes),
    )


def _sha256(path: Path) -> str:
    from lmaps.formats.provenance import sha256_file

    return sha256_file(path)
