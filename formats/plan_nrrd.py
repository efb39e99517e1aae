"""Plans from 3D Slicer: a segmentation (``.seg.nrrd``) or a label volume (``.nrrd``).

The voxels must be cubes along the file's space axes (``space directions`` diagonal, one
size): the control fields live on an axis-aligned isotropic grid, and resampling a plan is
the job of the tool that made it (Slicer: *Crop Volume* / *Resample Scalar Volume*, isotropic
spacing, no rotation). Axes pointing backwards (Slicer's usual -x, -y directions in LPS) are
flipped, not refused. ``space`` must be left-posterior-superior or right-anterior-superior
(converted to LPS).

**Frame.** lmaps reads an NRRD's LPS millimetres as the recording's base frame, as
``lmaps map export`` writes them (:mod:`lmaps.formats.export_nrrd`). A file that says so
(``lmaps_frame`` with an identity ``lmaps_transform``) is read as it is. Any other file, made
on a CT or exported with ``--transform``, lies in a patient frame, and using it unregistered
would put the working volume wherever the scanner's origin happens to be: it is refused
unless ``in_base_frame`` says its coordinates are the base frame's.

**Labels.** A ``.seg.nrrd``: one segment per label, named by ``SegmentN_Name`` (matched
case-insensitively to lmaps's labels: ``Bone`` is ``bone``), valued ``SegmentN_LabelValue``,
all in one layer (overlapping segments, stored by Slicer as several layers, are refused: a
voxel would carry two plan labels). A plain ``.nrrd`` label volume needs ``lmaps_labels``
(names by code) to say what its codes mean. Value 0 is unknown; voxels of a value no segment
names are refused. The plan's label table is the paper's (unknown, empty, bone, dura) with
the file's other names appended as occupied labels below dura.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError, GridError, InputError, LmapsError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.lattice import Lattice

__all__ = ["MAX_PLAN_MB", "check_plan_size", "is_nrrd", "read_nrrd_labels", "read_nrrd_plan"]

#: Memory of a plan voxel in a replay or a server: the plan's masks and distance fields and
#: the online map on its grid (measured: a 22 M-voxel box plan's replay peaked 1.55 GB above
#: the process's own, about 72 bytes a voxel).
BYTES_PER_PLAN_VOXEL = 72
#: The largest plan accepted (MB of the estimate above), as ``lmaps build``'s --max-memory default.
MAX_PLAN_MB = 8192.0

_SPACES = {"left-posterior-superior": (1.0, 1.0, 1.0), "right-anterior-superior": (-1.0, -1.0, 1.0)}
_SPACE_ALIASES = {"lps": "left-posterior-superior", "ras": "right-anterior-superior"}
_CORE = ("unknown", "empty", "bone", "dura")


def check_plan_size(where: str, counts: Any, voxel_mm: float, error: type[LmapsError] = InputError) -> None:
    """Refuse a plan grid of ``counts`` voxels per axis (floats allowed: a box's extent over
    the voxel, before any array exists) whose replay would need more than :data:`MAX_PLAN_MB`."""
    n = np.asarray(counts, dtype=np.float64)
    mb = float(np.prod(n)) * BYTES_PER_PLAN_VOXEL / 2**20 if np.all(np.isfinite(n)) else np.inf
    if not mb <= MAX_PLAN_MB:
        raise error(
            f"{where}: a grid of {' x '.join(f'{x:.4g}' for x in n)} voxels of {voxel_mm:g} mm needs about "
            f"{mb:.3g} MB for power control, more than {MAX_PLAN_MB:.0f} MB; use a smaller plan or coarser voxels"
        )


def _read(path: Path) -> tuple[NDArray[Any], dict[str, Any]]:
    """The file's data and header, its sizes checked before any data is read.

    pynrrd alone would read whatever the data says: a gzip payload is inflated whole before its
    size is compared with the header's (a 3 MB file inflating to 3 GB took 2 GB and a MemoryError),
    and a header's sizes are trusted to allocate. Here the sizes must be three positive counts
    within :data:`MAX_PLAN_MB`, and a compressed payload is inflated once in bounded chunks,
    counting, before pynrrd reads it; a detached data file must be a regular file.
    """
    import bz2
    import zlib

    import nrrd

    if path.is_file() and path.stat().st_size == 0:
        raise FormatError(f"{path}: the file is empty, not an NRRD plan")
    with open(path, "rb") as fh:
        header = nrrd.read_header(fh)
        start = fh.tell()
        sizes = np.atleast_1d(np.asarray(header.get("sizes", []), dtype=np.float64))
        if sizes.size == 3 and not np.all(sizes >= 1):
            raise FormatError(
                f"{path}: sizes {sizes.astype(np.int64).tolist()}: a plan needs at least one voxel per axis"
            )
        if sizes.size == 3:
            d = np.asarray(header.get("space directions", np.ones((3, 3))), dtype=np.float64)
            check_plan_size(
                str(path), sizes, float(np.abs(np.diag(d)).mean()) if d.shape == (3, 3) else np.nan, FormatError
            )
        name = header.get("datafile", header.get("data file"))
        source = fh
        if name is not None:
            data_path = Path(str(name)) if Path(str(name)).is_absolute() else path.parent / str(name)
            if not data_path.is_file():
                raise FormatError(f"{path}: its data file {str(name)!r} ({data_path}) is not a regular file")
            source = open(data_path, "rb")  # noqa: SIM115 (closed below)
        try:
            encoding = str(header.get("encoding", "")).lower()
            if encoding in ("gzip", "gz", "bzip2", "bz2"):
                itemsize = np.dtype(nrrd.reader._determine_datatype(header)).itemsize
                limit = int(np.prod(sizes)) * itemsize + max(int(header.get("byte skip", header.get("byteskip", 0))), 0)
                inflate = zlib.decompressobj(zlib.MAX_WBITS | 16) if encoding.startswith("g") else bz2.BZ2Decompressor()
                total = 0
                while chunk := source.read(1 << 20):
                    if isinstance(inflate, bz2.BZ2Decompressor):
                        total += len(inflate.decompress(chunk, max_length=limit + 1 - total))
                        pending = not inflate.needs_input and not inflate.eof
                    else:
                        total += len(inflate.decompress(chunk, limit + 1 - total))
                        pending = bool(inflate.unconsumed_tail)
                    if total > limit or pending:
                        raise FormatError(
                            f"{path}: its {encoding} payload inflates to more than its sizes' {limit} bytes"
                        )
                    if getattr(inflate, "eof", False):
                        break
                if not inflate.eof:  # pynrrd takes a stream cut after its data, its CRC unchecked
                    raise FormatError(f"{path}: its {encoding} payload is truncated (the stream does not end)")
        finally:
            if source is not fh:
                source.close()
        fh.seek(start)
        data = nrrd.read_data(header, fh, str(path))
    return data, header


def is_nrrd(path: Path) -> bool:
    return path.name.lower().endswith(".nrrd")


def _header_names(path: Path, header: dict[str, Any]) -> dict[int, str]:
    """Label value -> name, from the segments or from ``lmaps_labels``."""
    names: dict[int, str] = {}
    i = 0
    while f"Segment{i}_LabelValue" in header:
        layer = str(header.get(f"Segment{i}_Layer", "0")).strip()
        if layer != "0":
            raise FormatError(f"{path}: segment {i} lies in layer {layer}: overlapping segments are not a plan")
        try:
            value = int(str(header[f"Segment{i}_LabelValue"]).strip())
        except ValueError:
            raise FormatError(f"{path}: Segment{i}_LabelValue is not an integer") from None
        name = str(header.get(f"Segment{i}_Name", f"Segment{i}")).strip()
        if value in names:
            raise FormatError(f"{path}: segments {names[value]!r} and {name!r} share label value {value}")
        names[value] = name
        i += 1
    if names:
        return names
    if "lmaps_labels" in header:
        return {k: n for k, n in enumerate(str(header["lmaps_labels"]).split("|")) if k != 0}
    raise FormatError(
        f"{path}: no segment names and no lmaps_labels field, so its label values mean nothing here; "
        "save the plan as a segmentation (.seg.nrrd) with named segments"
    )


def _table(path: Path, names: dict[int, str]) -> tuple[LabelTable, NDArray[np.uint8]]:
    """The plan's table and the lookup ``file value -> table code`` (256 entries)."""
    folded = {v: (n.lower() if n.lower() in _CORE else n) for v, n in names.items()}
    if len(set(folded.values())) != len(folded):
        raise FormatError(f"{path}: two segments have the same name: {sorted(names.values())}")
    if "unknown" in folded.values() and folded.get(0) != "unknown":
        raise FormatError(f"{path}: a segment named unknown has a label value other than 0")
    # Value 0 is the background (Slicer never gives it to a segment): a segment named bone at 0
    # would make every unsegmented voxel working volume.
    if folded.get(0, "unknown") != "unknown":
        raise FormatError(f"{path}: segment {names[0]!r} has label value 0, which is the background (unknown)")
    extra = [n for n in folded.values() if n not in _CORE]
    table = LabelTable.from_occupied(["bone", "dura", *extra])
    lut = np.full(256, 255, dtype=np.uint8)
    lut[0] = 0
    for value, name in folded.items():
        if not 0 <= value <= 255:
            raise FormatError(f"{path}: label value {value} of {name!r} is not in 0..255")
        lut[value] = table.code(name)
    return table, lut


def _lattice(path: Path, header: dict[str, Any], shape: tuple[int, ...]) -> Lattice:
    """The file's voxel lattice in LPS mm (RAS converted)."""
    space = str(header.get("space", "")).strip().lower()
    space = _SPACE_ALIASES.get(space, space)
    if space not in _SPACES:
        raise FormatError(f"{path}: space {header.get('space')!r}: a plan must be in left-posterior-superior or RAS mm")
    sign = np.asarray(_SPACES[space])
    try:
        d = np.asarray(header["space directions"], dtype=np.float64) * sign[None, :]
        origin = np.asarray(header["space origin"], dtype=np.float64) * sign
    except (KeyError, TypeError, ValueError):
        raise FormatError(f"{path}: needs 'space directions' and 'space origin' for three spatial axes") from None
    if d.shape != (3, 3) or origin.shape != (3,) or not (np.all(np.isfinite(d)) and np.all(np.isfinite(origin))):
        raise FormatError(f"{path}: needs finite 'space directions' and 'space origin' for three spatial axes")
    try:
        return Lattice(origin, d.T, tuple(int(n) for n in shape))  # type: ignore[arg-type]
    except GridError:
        raise FormatError(
            f"{path}: its voxels are not cubes, nor any boxes: space directions {np.round(d, 6).tolist()} "
            "do not span three dimensions"
        ) from None


def _geometry(path: Path, lat: Lattice) -> tuple[NDArray[np.float64], float, NDArray[np.bool_]]:
    """(first voxel centre in LPS mm after flips, voxel size, which axes to flip) of a
    lattice of cubes along the space axes; refuses any other."""
    d = lat.directions
    step = np.diag(d)
    size = float(np.abs(step).mean())
    off = d - np.diag(step)
    if size <= 0 or np.abs(off).max() > 1e-6 * size or np.abs(np.abs(step) - size).max() > 1e-6 * size:
        raise FormatError(
            f"{path}: its voxels are not cubes along the space axes (space directions {np.round(d.T, 6).tolist()}); "
            "resample the plan to isotropic, axis-aligned voxels"
        )
    flip = step < 0
    first = lat.origin_mm + np.where(flip, step * (np.asarray(lat.shape) - 1), 0.0)
    return first, size, flip


def _frame_stated(header: dict[str, Any]) -> bool:
    """Whether the file says its LPS millimetres are its map's base frame, unchanged."""
    if "lmaps_frame" not in header:
        return False
    try:
        m = np.asarray([float(x) for x in str(header.get("lmaps_transform", "")).split()]).reshape(4, 4)
    except ValueError:
        return False
    return bool(np.allclose(m, np.eye(4)))


def read_nrrd_labels(path: Path) -> tuple[Lattice, LabelTable, NDArray[np.uint8]]:
    """Any NRRD label volume or segmentation: its lattice (LPS mm, any spacing and
    orientation), label table and codes of that table on the lattice's index axes (the
    labels as for a plan; no frame check: a CT's frame is what a registration relates)."""
    return _read_labels(path)[:3]


def _read_labels(path: Path) -> tuple[Lattice, LabelTable, NDArray[np.uint8], dict[str, Any]]:
    try:
        data, header = _read(path)
    except (FormatError, InputError):
        raise
    except Exception as e:  # pynrrd raises its own, OSError, ValueError, zlib errors
        raise FormatError(f"{path}: not a readable NRRD file ({type(e).__name__}: {e})") from None
    if data.ndim != 3:
        raise FormatError(
            f"{path}: a plan is one 3-D label volume; this file has {data.ndim} axes {list(data.shape)} "
            "(a sequence, or segments in several layers)"
        )
    if not np.issubdtype(data.dtype, np.integer):
        raise FormatError(f"{path}: label values must be integers, got {data.dtype}")
    lat = _lattice(path, header, data.shape)
    table, lut = _table(path, _header_names(path, header))
    if data.size and (data.min() < 0 or data.max() > 255):
        raise FormatError(f"{path}: label value {int(data.min() if data.min() < 0 else data.max())} is not in 0..255")
    codes = lut[np.asarray(data, dtype=np.int64)]
    if np.any(codes == 255):
        bad = int(np.asarray(data).flat[int(np.argmax(codes == 255))])
        raise FormatError(f"{path}: label value {bad} has no segment naming it")
    return lat, table, codes, header


def read_nrrd_plan(path: Path, *, in_base_frame: bool = False) -> tuple[Grid, LabelTable, NDArray[np.uint8]]:
    """The plan's grid, label table and (nx, ny, nz) codes of that table (see the module notes)."""
    lat, table, codes, header = _read_labels(path)
    if not (in_base_frame or _frame_stated(header)):
        raise InputError(
            f"{path}: this NRRD does not say it lies in the recording's base frame (no lmaps_frame with an identity "
            "transform); a plan on a CT's frame needs registering first; if its coordinates are the base frame's, "
            "say so with --plan-in-base-frame"
        )
    first, size, flip = _geometry(path, lat)
    for axis in np.flatnonzero(flip):
        codes = np.flip(codes, axis=int(axis))
    grid = Grid(tuple(float(x) for x in first - size / 2), size, lat.shape)  # type: ignore[arg-type]
    return grid, table, np.ascontiguousarray(codes)
