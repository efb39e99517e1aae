"""The navigate skip step: region skipping of a milling plan (``lmaps navigate skip``).

The plan is a CSV of tool-centre positions (:func:`lmaps.formats.path_file.read_milling_path`)
or a session file: its tool tips at every pose sample (the tip offset of ``--tool`` or
``--tip-offset``; no interpolation, so no gap check; no deflection: a plan is where the tool
is sent). The map (``lmaps build``) is seen through its PTM (default: a voxel ever seen
occupied stays occupied) or its TFM (``--view tfm``: the last label, milled-out voxels
empty), and :func:`lmaps.navigation.skipping.skippable_segments` marks the segments whose
swept active sphere lies in known-empty voxels; segments with an end beyond the map's grid
are never skippable and not sampled. Writes the segments and the summary
(:mod:`lmaps.formats.skip_file`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.workflow._step import StepOptions, StepResult, arg, check_distinct, step_scope

if TYPE_CHECKING:
    from lmaps.mapping.grid import Grid
    from lmaps.navigation.skipping import SkipPlan

__all__ = ["VIEWS", "SkipOptions", "SkipResult", "navigate_skip"]

#: the map views a plan may be checked against
VIEWS = ("ptm", "tfm")


@dataclass(frozen=True)
class SkipOptions(StepOptions):
    """Options of :func:`navigate_skip`. Lengths in mm, speeds in mm/s."""

    command: ClassVar[tuple[str, ...]] = ("navigate", "skip")

    path: Path = arg(positional=True)
    map: Path = arg()
    output: Path = arg(flag="-o")
    tool: Path | None = arg(None)
    tip_offset: tuple[float, float, float] | None = arg(None)
    view: str = arg("ptm")
    active_diameter: float | None = arg(None)  # None: the map's own active shape
    feed: float = arg(10.0)
    rapid: float = arg(50.0)

    def check(self) -> None:
        if self.view not in VIEWS:
            raise InputError(f"--view must be one of {', '.join(VIEWS)}, got {self.view!r}")
        if self.active_diameter is not None and not (np.isfinite(self.active_diameter) and self.active_diameter > 0):
            raise InputError(f"--active-diameter must be a positive number of mm, got {self.active_diameter}")
        for name, speed in (("--feed", self.feed), ("--rapid", self.rapid)):
            if not (np.isfinite(speed) and speed > 0):
                raise InputError(f"{name} must be a positive speed in mm/s, got {speed}")
        if self.rapid < self.feed:
            raise InputError(
                f"--rapid ({self.rapid} mm/s) is slower than --feed ({self.feed} mm/s): skipping would cost time"
            )
        if self.tool is not None and self.tip_offset is not None:
            raise InputError("give at most one of --tool (a calibrated tool file) or --tip-offset (the blueprint)")


@dataclass(frozen=True)
class SkipResult(StepResult):
    """What ``lmaps navigate skip --json`` prints (the issue's keys first). length_mm: milled
    (the segments still milled), skipped; time_s: milling (the whole plan at the feed speed),
    with_skipping, saved."""

    segments: int
    skippable: int
    length_mm: dict[str, float]
    time_s: dict[str, float]
    runs: int
    points: int
    points_off_grid: int
    view: str
    active_diameter_mm: float
    feed_mm_s: float
    rapid_mm_s: float
    output: Path


def _session_tips(o: SkipOptions) -> tuple[NDArray[np.float64], str, list[float]]:
    """The tool tips (mm) at the session's pose samples (the first pose of each time), the
    poses' frame, the tip offset (mm). No interpolation: the samples are the plan's points,
    however far apart in time."""
    from lmaps.calibration.tool import ToolModel, tip_positions
    from lmaps.formats.session import read_session
    from lmaps.formats.tool_file import read_tool
    from lmaps.types import PoseLog

    if o.tool is None and o.tip_offset is None:
        raise InputError(
            f"{o.path}: a session as the plan needs --tool (a calibrated tool file) or --tip-offset X,Y,Z (mm)"
        )
    poses = read_session(o.path, ("pose",)).require("pose", o.path)
    if o.tool is not None:
        tool_model = read_tool(o.tool)
    else:
        assert o.tip_offset is not None
        tool_model = ToolModel.from_blueprint(o.tip_offset, flange_frame=poses.child_frame_id)
    t_ns, first = np.unique(poses.t_ns, return_index=True)
    if t_ns.size < 2:
        raise InputError(f"{o.path}: the session has {t_ns.size} pose times; a milling path needs at least 2")
    at = PoseLog(t_ns, poses.position[first], poses.orientation[first], poses.frame_id, poses.child_frame_id)
    return tip_positions(at, tool_model), poses.frame_id, tool_model.tip_offset_mm.tolist()


def _inside(grid: Grid, points: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which points lie in the grid's box (float comparisons: no integer overflow far away)."""
    u = grid.to_voxel_coords(points)
    inside: NDArray[np.bool_] = np.all((u >= 0) & (u < np.asarray(grid.shape)), axis=1)
    return inside


def _plan(
    grid: Grid,
    labels: NDArray[np.uint8],
    points: NDArray[np.float64],
    lines: NDArray[np.int64] | None,
    o: SkipOptions,
    diameter: float,
) -> SkipPlan:
    """:func:`skippable_segments` on the segments with both ends in the grid's box; the others
    are never skippable (beyond the grid is not known empty), and are not sampled: a segment
    to a point far off the grid would cost memory by its length."""
    from lmaps.navigation.skipping import SkipPlan, skippable_segments

    a, b = points[:-1], points[1:]
    with np.errstate(over="ignore"):
        length = np.linalg.norm(b - a, axis=1)
    if not np.all(np.isfinite(length)):
        i = int(np.flatnonzero(~np.isfinite(length))[0])
        where = f"lines {lines[i]} to {lines[i + 1]}" if lines is not None else f"pose samples {i} to {i + 1}"
        raise InputError(f"{o.path}: the segment of {where} is too long to measure in mm")
    inside = _inside(grid, points)
    idx = np.flatnonzero(inside[:-1] & inside[1:])
    skippable = np.zeros(a.shape[0], dtype=np.bool_)
    if idx.size:
        # the in-grid segments as one path a0, b0, a1, b1, ...: its even segments are theirs
        pairs = np.stack([a[idx], b[idx]], axis=1).reshape(-1, 3)
        sub = skippable_segments(grid, labels, pairs, diameter, feed_mm_s=o.feed, rapid_mm_s=o.rapid)
        skippable[idx] = sub.skippable[::2]
    return SkipPlan(skippable, length, float(o.feed), float(o.rapid))


def navigate_skip(options: SkipOptions) -> SkipResult:
    """Mark the skippable segments of a milling plan (see the module notes)."""
    from lmaps.errors import FormatError
    from lmaps.formats._hdf5 import file_kind
    from lmaps.formats.map_file import read_map
    from lmaps.formats.path_file import read_milling_path
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.skip_file import SkipSegments, write_skip
    from lmaps.mapping.views import project

    o = options
    o.check()
    inputs = [p for p in (o.path, o.map, o.tool) if p is not None]
    with step_scope():
        check_distinct([o.output], inputs)
        kind = file_kind(o.path)
        if kind == "session":
            points, frame, tip_offset = _session_tips(o)
            lines = None
            source = "session"
        elif kind is not None:
            raise FormatError(
                f"{o.path}: a milling path is a CSV of x,y,z (mm) or a session file, not an lmaps {kind!r} file"
            )
        else:
            if o.tool is not None or o.tip_offset is not None:
                raise InputError(f"{o.path}: --tool and --tip-offset apply to a session; a CSV holds tool centres")
            milling = read_milling_path(o.path)
            points, lines, frame, tip_offset = milling.points_mm, milling.line_no, None, None
            source = "csv"
        mf = read_map(o.map)
        if frame is not None and frame != mf.frame_id:
            raise InputError(
                f"{o.path}: the poses are in frame {frame!r}, the map {o.map} in {mf.frame_id!r}; "
                "give a plan in the map's frame"
            )
        m = mf.map
        grid = m.grid
        labels = m.tail_labels() if o.view == "tfm" else project(m.histories(), "ptm")
        diameter = m.settings.shapes.active_diameter_mm if o.active_diameter is None else float(o.active_diameter)
        plan = _plan(grid, labels, points, lines, o, diameter)
        off_grid = int((~_inside(grid, points)).sum())
        s = plan.skippable
        skipped = float(plan.length_mm[s].sum())
        milled = float(plan.length_mm[~s].sum())
        runs = plan.runs()
        result = SkipResult(
            segments=int(s.size),
            skippable=int(s.sum()),
            length_mm={"milled": milled, "skipped": skipped},
            time_s={"milling": plan.milling_time_s, "with_skipping": plan.time_s, "saved": plan.time_saved_s},
            runs=int(runs.shape[0]),
            points=int(points.shape[0]),
            points_off_grid=off_grid,
            view=o.view,
            active_diameter_mm=diameter,
            feed_mm_s=float(o.feed),
            rapid_mm_s=float(o.rapid),
            output=o.output,
        )
        params = {
            "path_source": source,
            "view": o.view,
            "active_diameter_mm": diameter,
            "feed_mm_s": o.feed,
            "rapid_mm_s": o.rapid,
            "tip_offset_mm": tip_offset,
            "voxel_mm": grid.voxel_mm,
            "frame_id": mf.frame_id,
        }
        prov = Provenance.capture(params, inputs, o.command_line())
        attrs = {
            "segments": result.segments,
            "skippable_segments": result.skippable,
            "milled_length_mm": milled,
            "skipped_length_mm": skipped,
            "milling_time_s": plan.milling_time_s,
            "time_with_skipping_s": plan.time_s,
            "time_saved_s": plan.time_saved_s,
            "feed_mm_s": float(o.feed),
            "rapid_mm_s": float(o.rapid),
            "active_diameter_mm": diameter,
            "view": o.view,
        }
        summary = {k: v for k, v in result.to_json().items() if k != "output"}
        segments = SkipSegments(
            start_mm=np.ascontiguousarray(points[:-1]),
            end_mm=np.ascontiguousarray(points[1:]),
            length_mm=plan.length_mm,
            skippable=s,
            runs=runs,
        )
        write_skip(o.output, segments, attrs, summary, prov)
    return result
