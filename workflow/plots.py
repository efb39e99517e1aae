"""The plot steps: ``lmaps map plot`` (slices or a 3-D view of one map view, in base-frame
millimetres) and ``lmaps session plot`` (|F|, |torque|, audio level and label timelines
against time). Both write one PNG; the figures are drawn by :mod:`lmaps.formats.plot_map`
and :mod:`lmaps.formats.plot_session`, which the pipeline report uses too."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, check_distinct, step_scope
from lmaps.workflow.map_time import MapTime

if TYPE_CHECKING:
    from lmaps.formats.plot_session import Band
    from lmaps.formats.session import Session

__all__ = [
    "MapPlotOptions",
    "MapPlotResult",
    "SessionPlotOptions",
    "SessionPlotResult",
    "SliceAt",
    "legend_names",
    "map_plot",
    "session_bands",
    "session_plot",
    "view_title",
]

_AXES = "xyz"
_TIMED = ("at", "as_of")


@dataclass(frozen=True)
class SliceAt:
    """A slice plane: ``axis`` (x, y or z) = ``mm`` (base frame), written ``z=12.5``."""

    axis: str
    mm: float

    @classmethod
    def parse(cls, text: str) -> SliceAt:
        """``x=MM``, ``y=MM`` or ``z=MM``; refuses anything else."""
        axis, sep, value = text.partition("=")
        axis = axis.strip().lower()
        try:
            mm = float(value)
        except ValueError:
            mm = float("nan")
        if not sep or axis not in ("x", "y", "z") or not np.isfinite(mm):
            raise InputError(f"--slice {text!r}: write AXIS=MM with AXIS x, y or z and MM a number of "
                             "millimetres in the map's base frame, e.g. --slice z=85.5")
        return cls(axis, mm)

    def __str__(self) -> str:
        return f"{self.axis}={self.mm!r}"


def view_title(view: str, time_s: float | None) -> str:
    """The view (and time) in words, for figure titles."""
    words = {"ptm": "PTM (each voxel's last occupied label)", "last_occupied": "PTM (each voxel's last occupied "
             "label)", "tfm": "TFM (each voxel's last label)", "last": "TFM (each voxel's last label)",
             "first": "first label of each voxel"}
    if view == "at":
        return f"the labels nearest in time to t = {time_s:g} s (from the map's time origin)"
    if view == "as_of":
        return f"the map as it stood at t = {time_s:g} s from its time origin (entries up to t)"
    return words.get(view, view)


def legend_names(fig: Any) -> tuple[str, ...]:
    """The entries of every legend of a matplotlib figure (figure and axes legends), in order."""
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes)]
    return tuple(t.get_text() for lg in legends if lg is not None for t in lg.get_texts())


# ---------------------------------------------------------------------------- map plot


@dataclass(frozen=True)
class MapPlotOptions(StepOptions):
    """Options of :func:`map_plot` (``lmaps map plot``).

    map : the map file; output : the PNG to write; view : ptm, tfm, first, at or as_of;
    time : for ``at``/``as_of`` only, seconds from the map's time origin or an absolute
    :class:`~lmaps.workflow.map_time.MapTime` (as ``map view --time``); slices : planes ``axis=mm`` in
    the base frame (default: x, y and z through the middle of the known voxels); three_d :
    draw the label surfaces in 3-D instead of slices.
    """

    command: ClassVar[tuple[str, ...]] = ("map", "plot")

    map: Path = arg(positional=True)
    output: Path = arg(flag="-o")
    view: str = arg("tfm")
    time: MapTime | float | None = arg(None)
    slices: tuple[SliceAt, ...] = arg((), flag="--slice", many=True)
    three_d: bool = arg(False, flag="--3d")

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", MapTime.of(self.time))  # plain seconds -> MapTime

    def check(self) -> None:
        """Refuse options that cannot be used, before reading the map."""
        from lmaps.mapping.views import mode_name

        mode = mode_name(self.view)
        time = MapTime.of(self.time)
        if mode in _TIMED and (time is None or not time.is_finite()):
            got = "" if time is None else f", got {time}"
            raise InputError(f"--view {self.view} needs --time T: the time to show the map at{got}")
        if mode not in _TIMED and time is not None:
            raise InputError(f"--time applies to --view at or as_of only; --view {self.view} does not depend on time")
        if self.three_d and self.slices:
            raise InputError("--3d draws the label surfaces in 3-D; leave out --slice (or --3d for slices)")
        if self.output.suffix.lower() != ".png":
            raise InputError(f"-o {self.output}: map plot writes a PNG image; name it .png")
        check_distinct([self.output], [self.map])


@dataclass(frozen=True)
class MapPlotResult(StepResult):
    """The PNG written, the view and time shown (s from the map's origin), the slices drawn (``z = 85.25 mm``; empty
    for a 3-D view) and the legend's label names."""

    output: Path
    view: str
    time_s: float | None
    three_d: bool
    slices: tuple[str, ...]
    labels: tuple[str, ...]


def map_plot(options: MapPlotOptions, reporter: Reporter = NO_REPORT) -> MapPlotResult:
    """Draw one view of a map as slices (base-frame mm, a legend of the labels shown) or as a
    3-D view of its label surfaces, and write it as a PNG."""
    from lmaps.formats.figures import save_png
    from lmaps.formats.map_file import read_map
    from lmaps.formats.plot_map import (
        MapPanel,
        SliceSpec,
        default_slice,
        map_3d_figure,
        map_slices_figure,
        slice_index,
    )
    from lmaps.mapping.views import known_since, project

    o = options
    o.check()
    with step_scope():
        mf = read_map(o.map)
        m = mf.map
        h = m.histories()
        time = MapTime.of(o.time)
        t = None if time is None else time.seconds(mf.t0_ns, mf.clock)
        if t is not None and h.n_runs and not known_since(h) <= t <= m.t_last:
            raise InputError(f"--time {time}: outside the map's history, which spans "
                             f"{known_since(h):g} .. {m.t_last:g} s from its time origin")
        vol = project(h, o.view, t).reshape(m.grid.shape)
        panel = MapPanel("", vol, m.grid)  # the title names the map and view
        title = f"{o.map.name}: {view_title(o.view, t)}"
        with reporter.task("drawing", 1) as advance:
            if o.three_d:
                specs: list[SliceSpec] = []
                fig = map_3d_figure([panel], m.labels, title=title)
            else:
                if o.slices:
                    specs = [SliceSpec(_AXES.index(s.axis), slice_index(m.grid, _AXES.index(s.axis), s.mm))
                             for s in o.slices]
                else:
                    specs = [default_slice(vol, a) for a in range(3)]
                fig = map_slices_figure([panel], m.labels, specs, title=title)
            names = legend_names(fig)
            save_png(fig, o.output, o.command_line())
            advance(1)
    return MapPlotResult(
        output=o.output,
        view=o.view,
        time_s=t,
        three_d=o.three_d,
        slices=tuple(s.describe(m.grid) for s in specs),
        labels=names,
    )


# ---------------------------------------------------------------------------- session plot


@dataclass(frozen=True)
class SessionPlotOptions(StepOptions):
    """Options of :func:`session_plot` (``lmaps session plot``).

    session : the session file; output : the PNG to write; classes : classifier timeline
    files (``classify apply``/``fuse`` outputs), one band row each; truth : a ground truth
    (truth HDF5 or intervals CSV) whose ``channel`` is drawn as a band row.
    """

    command: ClassVar[tuple[str, ...]] = ("session", "plot")

    session: Path = arg(positional=True)
    output: Path = arg(flag="-o")
    classes: tuple[Path, ...] = arg((), flag="--classes", many=True)
    truth: Path | None = arg(None)
    channel: str = arg("contact")

    def check(self) -> None:
        if self.output.suffix.lower() != ".png":
            raise InputError(f"-o {self.output}: session plot writes a PNG image; name it .png")
        check_distinct([self.output], [self.session, *self.classes, *([self.truth] if self.truth else [])])


@dataclass(frozen=True)
class SessionPlotResult(StepResult):
    """The PNG written; t0_ns : the time origin (the session's first sample, ns on the
    recordings' clock); duration_s : to its last sample; panels : the y-axis labels from top
    to bottom; timelines : the band rows; labels : the legend entries of the bands."""

    output: Path
    t0_ns: int
    duration_s: float
    panels: tuple[str, ...]
    timelines: tuple[str, ...]
    labels: tuple[str, ...]


@dataclass(frozen=True)
class _SessionForce:
    """A session's force stream read in blocks (``lmaps.formats.plot_session.ForceBlocks``)."""

    path: Path
    length: int

    def blocks(self) -> Any:
        from lmaps.formats.session_blocks import stream_blocks

        return stream_blocks(self.path, "force")


def _stream_span(path: Path, stream: str) -> tuple[int, int] | None:
    """First and last time (ns) of the session's force or pose stream, read (and checked, as
    read_session checks it) block by block; None without samples."""
    from lmaps.formats.session_blocks import stream_blocks, stream_info

    if stream_info(path, stream) is None:
        return None
    first = last = None
    for b in stream_blocks(path, stream):
        if b.t_ns.size:
            first = int(b.t_ns[0]) if first is None else first
            last = int(b.t_ns[-1])
    return None if first is None or last is None else (first, last)


def _span_ns(s: Session, audio: Any = None, spans: tuple[tuple[int, int] | None, ...] = ()) -> tuple[int, int]:
    """First and last sample (ns) over every stream read (``audio``: the session's audio
    track, an AudioLog or AudioTrack, when it is not in ``s``; ``spans``: those of streams
    read in blocks)."""
    from lmaps.sensing.features import audio_length

    firsts: list[int] = [a for a, _ in filter(None, spans)]
    lasts: list[int] = [b for _, b in filter(None, spans)]
    for log in (s.force, s.pose, s.labels):
        if log is not None and log.t_ns.size:
            firsts.append(int(log.t_ns[0]))
            lasts.append(int(log.t_ns[-1]))
    audio = s.audio if audio is None else audio
    if audio is not None and audio_length(audio):
        firsts.append(audio.t0_ns)
        lasts.append(audio.t0_ns + (audio_length(audio) * 1_000_000_000) // audio.sample_rate)
    if not firsts:
        raise InputError("the session holds no samples to plot")
    return min(firsts), max(lasts)


def session_bands(s: Session, end_ns: int, classes: tuple[Path, ...] = (), truth: Path | None = None,
                  channel: str = "contact") -> list[Band]:
    """The band rows of a session plot: the session's label topic, each classifier timeline
    file, and the truth's ``channel``, in that order."""
    from lmaps.formats.labels_file import intervals_from_labels, read_intervals
    from lmaps.formats.plot_session import Band, timeline_intervals
    from lmaps.formats.timeline_file import read_timeline

    bands: list[Band] = []
    if s.labels is not None and s.labels.t_ns.size:
        bands.append(Band("session labels", intervals_from_labels(s.labels, end_ns)))
    for path in classes:
        tf = read_timeline(path)
        name = {"fused": "fused classes", "": path.stem}.get(tf.sensor, f"{tf.sensor} classifier")
        bands.append(Band(name, timeline_intervals(tf.timeline, max(end_ns, int(tf.timeline.t_ns[-1]))
                                                   if len(tf.timeline) else end_ns)))
    if truth is not None:
        bands.append(Band(f"truth: {channel}", read_intervals(truth, channel)))
    return bands


def session_plot(options: SessionPlotOptions, reporter: Reporter = NO_REPORT) -> SessionPlotResult:
    """Draw a session's |F|, |torque|, audio level and label timelines against time (s from
    its first sample) as stacked panels, and write them as a PNG."""
    from lmaps.formats.figures import save_png
    from lmaps.formats.plot_session import session_figure
    from lmaps.formats.session import audio_track, read_session
    from lmaps.formats.session_blocks import stream_info

    o = options
    o.check()
    with step_scope():
        # every stream read in blocks (checked as read_session checks it), the labels whole
        info = stream_info(o.session, "force")
        spans = (_stream_span(o.session, "force"), _stream_span(o.session, "pose"))
        s = read_session(o.session, streams=("labels",))
        audio = audio_track(o.session)  # its level is computed block by block from the file
        t0, end = _span_ns(s, audio, spans)
        force = None if info is None else _SessionForce(o.session, info.length)
        bands = session_bands(s, end, o.classes, o.truth, o.channel)
        if force is None and audio is None and not bands:
            raise InputError(f"{o.session}: no force, audio or label stream to plot")
        with reporter.task("drawing", 1) as advance:
            fig = session_figure(t0_ns=t0, force=force, audio=audio, bands=bands,
                                 title=f"{o.session.parent.name}/{o.session.name}")
            panels = tuple(ax.get_ylabel() or "timelines" for ax in fig.axes)
            legend = fig.axes[-1].get_legend() if bands else None
            names = tuple(t.get_text() for t in legend.get_texts()) if legend is not None else ()
            save_png(fig, o.output, o.command_line())
            advance(1)
    return SessionPlotResult(
        output=o.output,
        t0_ns=t0,
        duration_s=(end - t0) / 1e9,
        panels=panels,
        timelines=tuple(b.name for b in bands),
        labels=names,
    )
