"""Plans for power control: a box, or a label volume from an lmaps map, volume or truth file.

``--plan box:X0,Y0,Z0,X1,Y1,Z1`` (mm, the recording's base frame): the working volume is the
voxels whose centres lie in the box, on a grid of ``voxel`` mm that holds the box grown by
``margin`` mm on every side; a box knows no labels (its known part is empty, it has no risk
voxels of its own).

``--plan FILE.h5``: a label volume of an lmaps map, volume or milling truth file (``volume``:
by name; default ``initial`` where there is one, else the only volume) on that file's grid
and label table, in the recording's base frame (the file records no other frame, so no
transform is applied): the working volume is its voxels labelled ``working`` (default bone),
its known part where it is not unknown, its risk voxels those labelled ``risk``.

``--plan FILE.seg.nrrd`` / ``FILE.nrrd``: a 3D Slicer segmentation or label volume
(:mod:`lmaps.formats.plan_nrrd`: its frame, voxels and label names), read as the label volume
of an h5 plan is.

``registration``: a plan on another frame (a CT's) through a registration file: its
transform (base frame -> plan frame) carries the plan into the base frame
(:meth:`lmaps.navigation.plan.Plan.moved`, nearest neighbour, on the plan's box carried back).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats.map_file import read_volumes
from lmaps.formats.plan_nrrd import check_plan_size, is_nrrd, read_nrrd_plan
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.navigation.plan import Plan, base_grid

__all__ = ["read_plan"]


def _box(spec: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in spec.removeprefix("box:").split(","))
    except ValueError:
        raise InputError(f"--plan {spec!r}: a box is box:X0,Y0,Z0,X1,Y1,Z1 in mm") from None
    if len(values) != 6 or not all(np.isfinite(values)):
        raise InputError(f"--plan {spec!r}: a box is six finite numbers box:X0,Y0,Z0,X1,Y1,Z1 in mm")
    return values


def _check_names(path: Path | str, table: LabelTable, names: tuple[str, ...]) -> None:
    for name in names:
        if name not in table.names:
            raise InputError(f"{path}: its labels {list(table.names)} have no {name!r}")


def read_plan(
    spec: str,
    *,
    voxel_mm: float,
    margin_mm: float,
    working: tuple[str, ...] = ("bone",),
    risk: tuple[str, ...] = ("dura",),
    volume: str | None = None,
    in_base_frame: bool = False,
    registration: str | Path | None = None,
    allow_unpinned: bool = False,
) -> tuple[Plan, LabelTable]:
    """The plan named by ``spec`` (see the module notes) and the label table of its grid.
    ``registration``: a registration file (``lmaps register``) whose transform takes the
    recording's base frame to the plan's frame; the plan is moved into the base frame
    through it (a Slicer file on a CT's frame is then accepted); one that lists directions its
    map could not pin only with ``allow_unpinned``."""
    if registration is None:
        return _read_plan(spec, voxel_mm, margin_mm, working, risk, volume, in_base_frame)
    from lmaps.formats.registration_file import read_applied_transform

    if spec.startswith("box:"):
        raise InputError(f"--plan {spec!r}: a box is given in the base frame; --registration is for plan files")
    transform = read_applied_transform(registration, allow_unpinned=allow_unpinned)
    plan, table = _read_plan(spec, voxel_mm, margin_mm, working, risk, volume, True)
    try:
        grid = base_grid(plan.grid, transform)
        check_plan_size(f"--plan {spec}", grid.shape, grid.voxel_mm)
        return plan.moved(transform, grid), table
    except InputError as err:
        raise InputError(f"{registration}: {err}") from None


def _read_plan(
    spec: str,
    voxel_mm: float,
    margin_mm: float,
    working: tuple[str, ...],
    risk: tuple[str, ...],
    volume: str | None,
    in_base_frame: bool,
) -> tuple[Plan, LabelTable]:
    if spec.startswith("box:"):
        b = _box(spec)
        if not (np.isfinite(margin_mm) and margin_mm >= 0):
            raise InputError(f"--grid-margin must be a number >= 0 mm, got {margin_mm}")
        lo, hi = np.asarray(b[:3]), np.asarray(b[3:])
        if np.any(hi <= lo):
            raise InputError(f"--plan {spec!r}: the box is empty (each upper corner must exceed the lower)")
        # The voxel count before any array: a box of 1e6 mm at 0.25 mm ended in a traceback from
        # numpy (or, a little smaller, in an attempt to allocate terabytes), 1e300 in an overflow.
        with np.errstate(over="ignore"):
            check_plan_size(f"--plan {spec!r}", (hi - lo + 2 * margin_mm) / voxel_mm, voxel_mm)
        grid = Grid.from_bounds(lo - margin_mm, hi + margin_mm, voxel_mm)
        table = LabelTable.default()
        _check_names(f"--plan {spec!r}", table, risk)  # a bare LabelError named neither plan nor option
        return Plan.box(grid, lo, hi, risk=risk), table
    path = Path(spec)
    if not path.exists():
        raise FormatError(f"{path}: no such plan file (or give box:X0,Y0,Z0,X1,Y1,Z1)")
    if is_nrrd(path):
        if volume is not None:
            raise InputError(f"{path}: an NRRD plan holds one volume; --plan-volume is for lmaps files")
        grid, table, labels = read_nrrd_plan(path, in_base_frame=in_base_frame)
        _check_names(path, table, (*working, *risk))
        return _from_labels(path, grid, labels, table, working, risk), table
    grid, table, volumes = read_volumes(path)
    if volume is None:
        volume = "initial" if "initial" in volumes else (next(iter(volumes)) if len(volumes) == 1 else None)
        if volume is None:
            raise InputError(f"{path}: holds the volumes {sorted(volumes)}; choose one with --plan-volume")
    if volume not in volumes:
        raise InputError(f"{path}: no volume {volume!r}; it holds {sorted(volumes)}")
    _check_names(path, table, (*working, *risk))
    labels = np.asarray(volumes[volume]).reshape(grid.shape)
    return _from_labels(path, grid, labels, table, working, risk), table


def _from_labels(
    path: Path, grid: Grid, labels: np.ndarray, table: LabelTable, working: tuple[str, ...], risk: tuple[str, ...]
) -> Plan:
    try:
        return Plan.from_labels(grid, labels, table, working=working, risk=risk)
    except InputError as err:  # "the plan's working volume is empty" named no file
        raise InputError(f"{path}: {err}") from None
