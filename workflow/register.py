"""The register step: a map's PTM (or TFM) registered rigidly to a label volume (``lmaps register``).

The map's known voxels give the boundary points of each label asked for (unknown is not
empty), the volume's voxels the target boundary (an lmaps volume file, a map's volumes, a
synthetic truth's environment, or a 3D Slicer ``.nrrd`` / ``.seg.nrrd`` in its own LPS
frame); :func:`lmaps.registration.icp` pairs them label by label. Labels are matched by
name. Writes the transform, its uncertainty and the agreement of the map's known voxels with
the volume after registration (:mod:`lmaps.formats.registration_file`). See docs/registration.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN
from lmaps.mapping.lattice import Lattice
from lmaps.workflow._step import StepOptions, StepResult, arg, check_distinct, step_scope

__all__ = ["RegisterOptions", "RegisterResult", "parse_init", "register"]

VIEWS = ("ptm", "tfm", "votes")
#: registration methods: the ICP alone (SimpleITK's volume registration was compared in
#: benchmarks/bench_register_methods.py and did not earn its place, docs/registration.md)
METHODS = ("icp",)


@dataclass(frozen=True)
class RegisterOptions(StepOptions):
    """Options of :func:`register`. ``init``: 16 numbers (a 4x4 row by row, comma-separated) or
    a file (.npy, a text file of 4 rows, or a registration file)."""

    command: ClassVar[tuple[str, ...]] = ("register",)

    map: Path = arg(positional=True)
    to: Path = arg()
    output: Path = arg(flag="-o")
    view: str = arg("ptm")
    labels: tuple[str, ...] = arg(("bone", "dura"))
    init: str | None = arg(None)
    volume: str | None = arg(None)
    max_pair: float = arg(3.0)
    cluster: float = arg(5.0)
    probe: float = arg(1.0)
    bias_mm: float | None = arg(None)
    method: str = arg("icp")

    def check(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"--method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.view not in VIEWS:
            raise InputError(f"--view must be one of {', '.join(VIEWS)}, got {self.view!r}")
        if not self.labels:
            raise InputError("--labels needs at least one label name, e.g. bone,dura")
        if not (np.isfinite(self.max_pair) and self.max_pair > 0):
            raise InputError(f"--max-pair must be a positive number of mm, got {self.max_pair}")
        if not (np.isfinite(self.cluster) and self.cluster >= 0):
            raise InputError(f"--cluster must be a number of mm >= 0, got {self.cluster}")
        if not (np.isfinite(self.probe) and 0 <= self.probe <= self.max_pair):
            raise InputError(f"--probe must be a number of mm in [0, --max-pair], got {self.probe}")
        if self.bias_mm is not None and not (np.isfinite(self.bias_mm) and self.bias_mm >= 0):
            raise InputError(f"--bias-mm must be a number of mm >= 0, got {self.bias_mm}")


@dataclass(frozen=True)
class RegisterResult(StepResult):
    """What ``lmaps register --json`` prints (the issue's keys first): the transform takes the
    map's base frame to the volume's frame; rotation_deg a rotation vector; a standard
    deviation the data cannot bound is None and its direction is in ``unconstrained``. The
    standard deviations hold the noise's part and the map's bias model's (``bias_mm``);
    ``sd_noise_*`` the noise's alone (docs/registration.md)."""

    transform: list[list[float]]
    translation_mm: list[float]
    rotation_deg: list[float]
    rms_mm: float
    agreement: float | None
    sd_translation_mm: list[float | None]
    sd_rotation_deg: list[float | None]
    unconstrained: list[str]
    sd_noise_translation_mm: list[float | None]
    sd_noise_rotation_deg: list[float | None]
    bias_mm: float
    pairs: int
    map_points: int
    volume_points: int
    iterations: int
    eigenvalues: list[float]
    output: Path


def parse_init(text: str) -> NDArray[np.float64]:
    """A rigid 4x4 from ``--init`` (see :class:`RegisterOptions`); refuses one that is not rigid."""
    from lmaps.errors import FormatError

    try:
        numbers = [float(x) for x in text.split(",")]
    except ValueError:
        numbers = None
    if numbers is not None:
        m = np.array(numbers)
        where = "--init"
    else:
        path = Path(text)
        if not path.is_file():
            raise FormatError(f"{path}: no such --init file (give 16 numbers or a .npy / text / registration file)")
        if path.suffix == ".npy":
            try:
                m = np.load(path, allow_pickle=False)
            except ValueError as err:
                raise FormatError(f"{path}: not a NumPy array file ({err})") from None
        elif path.suffix in (".h5", ".hdf5"):
            from lmaps.formats.registration_file import read_registration

            m = read_registration(path)[0]
        else:
            try:
                m = np.loadtxt(path, delimiter="," if "," in path.read_text(errors="replace") else None)
            except (ValueError, UnicodeDecodeError) as err:
                raise InputError(f"{path}: not a 4x4 matrix of numbers ({err})") from None
        where = str(path)
    m = np.asarray(m, dtype=np.float64)
    if m.size != 16:
        raise InputError(f"{where}: a 4x4 transform has 16 numbers, got {m.size}")
    m = m.reshape(4, 4)
    r = m[:3, :3]
    if (
        not np.all(np.isfinite(m))
        or not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9)
        or not np.allclose(r @ r.T, np.eye(3), atol=1e-6)
        or np.linalg.det(r) < 0
    ):
        raise InputError(f"{where}: not a rigid transform (a rotation and a translation, last row 0,0,0,1)")
    return m


def _volume(o: RegisterOptions) -> tuple[Lattice, Any, NDArray[np.integer], str]:
    """The target's lattice, label table, label volume and frame name."""
    from lmaps.formats.map_file import read_volumes
    from lmaps.formats.plan_nrrd import is_nrrd, read_nrrd_labels

    if is_nrrd(o.to):
        if o.volume is not None:
            raise InputError(f"{o.to}: an NRRD file holds one volume; --volume is for lmaps files")
        lattice, table, labels = read_nrrd_labels(o.to)
        # value 0 lies outside every segment: imaged, so known (a bone surface against it counts);
        # it gets a code of its own beyond the table
        return lattice, table, np.where(labels == UNKNOWN, len(table.names), labels), "LPS"
    grid, table, volumes = read_volumes(o.to)
    name = o.volume or ("initial" if "initial" in volumes else (next(iter(volumes)) if len(volumes) == 1 else None))
    if name is None:
        raise InputError(f"{o.to}: holds the volumes {sorted(volumes)}; choose one with --volume")
    if name not in volumes:
        raise InputError(f"{o.to}: no volume {name!r}; it holds {sorted(volumes)}")
    return Lattice.of_grid(grid), table, np.asarray(volumes[name]).reshape(grid.shape), "base"


#: the volume is searched this far around the map's known voxels (at the initial transform):
#: pairs lie within --max-pair of the moved map, so 20 mm leaves the fit room to move and the
#: smoothing (two voxels) its edge; a whole CT's boundary would cost gigabytes (bench_register)
NEAR_MM = 20.0

_G = TypeVar("_G", Grid, Lattice)


def volume_near_map(
    map_grid: Grid,
    map_labels: NDArray[np.integer],
    init: NDArray[np.float64] | None,
    grid: _G,
    labels: NDArray[np.integer],
) -> tuple[_G, NDArray[np.integer]]:
    """The part of the volume (on a grid or any lattice) within NEAR_MM of the map's known
    voxels carried by ``init``: its grid or lattice and labels (the whole volume if that
    part is empty)."""
    known = np.argwhere(np.asarray(map_labels).reshape(map_grid.shape) != UNKNOWN)
    if known.size == 0:
        return grid, labels
    lat = grid if isinstance(grid, Lattice) else Lattice.of_grid(grid)
    lo, hi = map_grid.centres(known.min(axis=0)), map_grid.centres(known.max(axis=0))
    T = np.eye(4) if init is None else init
    moved = _corners(lo, hi) @ T[:3, :3].T + T[:3, 3]
    # the index box enclosing the mm box around the moved map (a turned lattice's too)
    idx = lat.to_index(_corners(moved.min(axis=0) - NEAR_MM, moved.max(axis=0) + NEAR_MM))
    shape = np.asarray(lat.shape)
    a = np.clip(np.floor(idx.min(axis=0) + 0.5).astype(np.int64), 0, shape)
    b = np.clip(np.floor(idx.max(axis=0) + 0.5).astype(np.int64) + 1, 0, shape)
    if np.any(b <= a):
        return grid, labels
    part = np.asarray(labels).reshape(lat.shape)[a[0] : b[0], a[1] : b[1], a[2] : b[2]]
    if isinstance(grid, Lattice):
        return grid.crop(a, b), part
    origin = tuple(float(v) for v in grid.origin + a * grid.voxel_mm)
    return Grid(origin, grid.voxel_mm, tuple(int(v) for v in b - a)), part  # type: ignore[arg-type]


def _corners(lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _agreement(
    map_grid: Grid,
    map_labels: NDArray[np.integer],
    map_names: tuple[str, ...],
    T: NDArray[np.float64],
    lattice: Lattice,
    labels: NDArray[np.integer],
    names: tuple[str, ...],
    wanted: tuple[str, ...],
) -> float | None:
    """The share of the map's voxels labelled with one of ``wanted``, inside the volume after
    registration, that the volume labels the same."""
    flat = np.asarray(map_labels).reshape(-1)
    known = np.flatnonzero(np.isin(flat, [map_names.index(n) for n in wanted]))
    if known.size == 0:
        return None
    centres = map_grid.centres(map_grid.unravel(known)) @ T[:3, :3].T + T[:3, 3]
    idx = np.floor(lattice.to_index(centres) + 0.5).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < np.asarray(lattice.shape)), axis=1)
    if not inside.any():
        return None
    to_volume = np.array([names.index(n) if n in names else -1 for n in map_names], dtype=np.int64)
    i = idx[inside]
    theirs = np.asarray(labels).reshape(lattice.shape)[i[:, 0], i[:, 1], i[:, 2]]
    return float(np.mean(to_volume[flat[known[inside]]] == theirs))


def register(options: RegisterOptions) -> RegisterResult:
    """Register a map to a label volume (see the module notes)."""
    from lmaps.formats.map_file import read_map
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.registration_file import write_registration
    from lmaps.mapping.views import project
    from lmaps.registration import AXES, IcpSettings, boundary_points, icp, map_bias_mm

    o = options
    o.check()
    init = parse_init(o.init) if o.init is not None else None
    inputs = [o.map, o.to] + ([Path(o.init)] if o.init is not None and Path(o.init).is_file() else [])
    with step_scope():
        check_distinct([o.output], inputs)
        mf = read_map(o.map)
        m = mf.map
        if o.view == "votes":
            from lmaps.workflow.maps import vote_view

            flat = vote_view(o.map, m)
        else:
            flat = m.tail_labels() if o.view == "tfm" else project(m.histories(), "ptm")
        mine = flat.reshape(m.grid.shape)
        lattice, table, theirs, frame = _volume(o)
        for name in o.labels:
            for what, names in ((f"the map {o.map}", m.labels.names), (f"the volume {o.to}", table.names)):
                if name not in names:
                    raise InputError(f"{what} has no label {name!r}; it has {list(names)}")
        # both sides labelled by the position of their name in --labels, so pairs match by name
        src = boundary_points(m.grid, mine, tuple(m.labels.code(n) for n in o.labels))
        near_lattice, near = volume_near_map(m.grid, mine, init, lattice, theirs)
        tgt = boundary_points(near_lattice, near, tuple(table.code(n) for n in o.labels))
        if tgt.n == 0:
            raise InputError(
                f"{o.to}: no boundary of {', '.join(o.labels)} within {NEAR_MM:g} mm of the map at the initial "
                "transform; give an initial transform closer (--init)"
            )
        src = type(src)(src.points_mm, src.normals, _by_name(src.labels, m.labels.names, o.labels),
                        None if src.across is None else _by_name(src.across, m.labels.names, o.labels))
        tgt = type(tgt)(tgt.points_mm, tgt.normals, _by_name(tgt.labels, table.names, o.labels))
        bias_mm = map_bias_mm(m.settings.shapes, m.grid.voxel_mm) if o.bias_mm is None else o.bias_mm
        reg = icp(src, tgt, init, IcpSettings(max_pair_mm=o.max_pair, cluster_mm=o.cluster, probe_mm=o.probe,
                                              bias_mm=bias_mm))
        T = reg.transform
        agreement = _agreement(m.grid, mine, m.labels.names, T, lattice, theirs, table.names, o.labels)
        (sd_rot, sd_t), (noise_rot, noise_t) = _sds(reg.sd), _sds(reg.sd_noise)
        result = RegisterResult(
            transform=T.tolist(),
            translation_mm=reg.translation_mm.tolist(),
            rotation_deg=np.rad2deg(reg.rotation_vector).tolist(),
            rms_mm=reg.rms_mm,
            agreement=agreement,
            sd_translation_mm=sd_t,
            sd_rotation_deg=sd_rot,
            unconstrained=list(reg.unconstrained),
            sd_noise_translation_mm=noise_t,
            sd_noise_rotation_deg=noise_rot,
            bias_mm=bias_mm,
            pairs=reg.pairs,
            map_points=src.n,
            volume_points=tgt.n,
            iterations=reg.iterations,
            eigenvalues=reg.eigenvalues.tolist(),
            output=o.output,
        )
        params = {
            "view": o.view,
            "labels": list(o.labels),
            "init": None if init is None else init.tolist(),
            "volume": o.volume,
            "max_pair_mm": o.max_pair,
            "cluster_mm": o.cluster,
            "probe_mm": o.probe,
            "bias_mm": bias_mm,
            "method": o.method,
            "axes": list(AXES),
            "map_frame": mf.frame_id,
            "volume_frame": frame,
        }
        summary = {k: v for k, v in result.to_json().items() if k != "output"}
        write_registration(
            o.output,
            T,
            reg.eigenvalues,
            summary,
            (mf.frame_id, frame),
            Provenance.capture(params, inputs, o.command_line()),
        )
    return result


def _sds(sd: NDArray[np.float64]) -> tuple[list[float | None], list[float | None]]:
    """Standard deviations in AXES order (rad, mm) as (rotation deg, translation mm), None
    where unbounded."""
    out = [None if not np.isfinite(x) else float(x) for x in np.r_[np.rad2deg(sd[:3]), sd[3:]]]
    return out[:3], out[3:]


def _by_name(codes: NDArray[np.int64], names: tuple[str, ...], wanted: tuple[str, ...]) -> NDArray[np.int64]:
    """Label codes of ``names`` as positions in ``wanted`` (-1 for others), one lookup per point."""
    lut = np.array([wanted.index(n) if n in wanted else -1 for n in names], dtype=np.int64)
    out: NDArray[np.int64] = lut[codes]
    return out
