"""Ground truth of a synthetic session: ``truth.h5`` (format ``truth``, version 1).

Layout (all times int64 ns on the recording's clock, lengths mm)::

    /                      attrs: lmaps_format="truth", lmaps_format_version=1, kind
                           (milling | pivot | compliance), provenance, time_units="ns",
                           length_units="mm", plus the session attrs (seed, ...)
    /tool                  tip_offset_mm (3,), blueprint_offset_mm (3,) flange frame;
                           compliance_mm_per_n (3, 3) tool frame; attrs nonlinearity_per_n,
                           deflection_model
    /intervals/<channel>   t_start_ns (K,), t_end_ns (K,) int64, label (K,) int16;
                           attrs names (JSON list: names[label])
    /grid, /labels         (milling) the simulation grid and label table, as in map files
    /volumes/initial|final (milling) (nx, ny, nz) uint8 label volumes
    /<group>/<name>        further arrays (path, trajectory, force_true, ...)

Arrays that grow with the recording may be given as :class:`StagedRows` (rows kept in a file
while the session is made): they are copied in slabs and give the same bytes.

HDF5 objects are written without time stamps so that the same content gives the same bytes.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import attr_text, check_format, file_kind, open_h5, read_provenance, stamp_format
from lmaps.formats.provenance import Provenance
from lmaps.sensing.timeline import Intervals
from lmaps.synthesis.records import EnvironmentTruth, Truth

TRUTH_KIND, TRUTH_VERSION = "truth", 1
_GZ: dict[str, Any] = {"compression": "gzip", "shuffle": True, "track_times": False}
_RESERVED = {"tool", "intervals", "grid", "labels", "volumes"}


class StagedRows:
    """A truth array that grows by rows, kept on disk (raw bytes in ``path``) until
    :func:`write_truth` copies it into ``truth.h5`` a few MB at a time: the file is the same
    as if the whole array had been in memory."""

    def __init__(self, path: str | Path, first: np.ndarray) -> None:
        self.path = Path(path)
        self.dtype = np.asarray(first).dtype
        self.row_shape: tuple[int, ...] = tuple(np.asarray(first).shape[1:])
        self.rows = 0
        self._fh = self.path.open("wb")

    def append(self, rows: np.ndarray) -> None:
        a = np.ascontiguousarray(rows, dtype=self.dtype)
        if tuple(a.shape[1:]) != self.row_shape:
            raise FormatError(f"truth: rows of shape {a.shape[1:]} for an array of {self.row_shape}")
        self._fh.write(a.tobytes())
        self.rows += a.shape[0]

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.rows, *self.row_shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def read(self, i0: int, i1: int) -> np.ndarray:
        """Rows ``i0:i1``."""
        self.close()
        per = int(np.prod(self.row_shape)) if self.row_shape else 1
        with self.path.open("rb") as fh:
            fh.seek(i0 * per * self.dtype.itemsize)
            flat = np.fromfile(fh, dtype=self.dtype, count=(i1 - i0) * per)
        return flat.reshape((i1 - i0, *self.row_shape))


#: bytes of a staged array copied into truth.h5 at a time (rounded to whole chunks)
STAGE_SLAB_BYTES = 8 << 20


def _ds(g: Any, name: str, data: Any) -> None:
    if isinstance(data, StagedRows):
        _ds_staged(g, name, data)
        return
    arr = np.asarray(data)
    opts = dict(_GZ) if arr.size > 16 else {"track_times": False}
    if arr.size > 16:
        opts["chunks"] = True
    g.create_dataset(name, data=arr, **opts)


def _ds_staged(g: Any, name: str, data: StagedRows) -> None:
    """As ``_ds(g, name, <the whole array>)``: same layout, chunks written in the same order."""
    if data.size <= 16:
        g.create_dataset(name, data=data.read(0, data.rows), track_times=False)
        return
    ds = g.create_dataset(name, shape=data.shape, dtype=data.dtype, chunks=True, **_GZ)
    chunk_rows = int(ds.chunks[0])
    row_bytes = max(data.dtype.itemsize * int(np.prod(data.row_shape or (1,))), 1)
    slab = max(STAGE_SLAB_BYTES // row_bytes // chunk_rows, 1) * chunk_rows
    for i0 in range(0, data.rows, slab):
        i1 = min(i0 + slab, data.rows)
        ds[i0:i1] = data.read(i0, i1)


def _json_attr(value: Any) -> Any:
    if isinstance(value, bool | int | float | str):
        return value
    return json.dumps(value)


def write_truth(path: str | Path, truth: Truth, provenance: Provenance) -> None:
    """Write ``truth`` atomically."""
    import h5py

    with atomic_path(path) as tmp, h5py.File(tmp, "w", track_order=False) as f:
        stamp_format(f, TRUTH_KIND, TRUTH_VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs["kind"] = truth.kind
        f.attrs["time_units"] = "ns"
        f.attrs["length_units"] = "mm"
        for k, v in sorted(truth.attrs.items()):
            f.attrs[k] = _json_attr(v)
        tg = f.create_group("tool")
        _ds(tg, "tip_offset_mm", np.asarray(truth.tip_offset_mm, np.float64))
        _ds(tg, "blueprint_offset_mm", np.asarray(truth.blueprint_offset_mm, np.float64))
        _ds(tg, "compliance_mm_per_n", np.asarray(truth.compliance_mm_per_n, np.float64))
        tg.attrs["nonlinearity_per_n"] = float(truth.nonlinearity_per_n)
        tg.attrs["deflection_model"] = (
            "true_tip = commanded_tip + R @ ((1 + nonlinearity_per_n "
            "* |F|) * C @ F), F on the tool in the tool/sensor frame"
        )
        tg.attrs["frames"] = "offsets in the flange frame; compliance in the tool frame"
        ig = f.create_group("intervals")
        for name in sorted(truth.intervals):
            iv = truth.intervals[name]
            g = ig.create_group(name)
            _ds(g, "t_start_ns", iv.t_start_ns.astype(np.int64))
            _ds(g, "t_end_ns", iv.t_end_ns.astype(np.int64))
            _ds(g, "label", iv.codes.astype(np.int16))
            g.attrs["names"] = json.dumps(list(iv.names))
        if truth.environment is not None:
            e = truth.environment
            gg = f.create_group("grid")
            gg.attrs["origin_mm"] = np.asarray(e.origin_mm, np.float64)
            gg.attrs["voxel_mm"] = float(e.voxel_mm)
            gg.attrs["shape"] = np.asarray(e.initial.shape, np.int64)
            gg.attrs["units"] = "mm"
            gg.attrs["frame"] = "base"
            lg = f.create_group("labels")
            lg.create_dataset(
                "names", data=np.array(e.label_names, dtype=object), dtype=h5py.string_dtype(), track_times=False
            )
            _ds(lg, "ranks", np.asarray(e.label_ranks, np.int64))
            vg = f.create_group("volumes")
            _ds(vg, "initial", e.initial.astype(np.uint8))
            _ds(vg, "final", e.final.astype(np.uint8))
        for gname in sorted(truth.arrays):
            if gname in _RESERVED:
                raise FormatError(f"truth: array group name {gname!r} is reserved")
            g = f.create_group(gname)
            for name in sorted(truth.arrays[gname]):
                _ds(g, name, truth.arrays[gname][name])


def read_truth(path: str | Path, arrays: Collection[str] | None = None) -> Truth:
    """Read a truth file; refuses other files and newer versions. ``arrays``: the groups of
    per-sample arrays to read (default: all; their size grows with the recording's length,
    see :func:`truth_blocks` to stream one)."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, TRUTH_KIND, TRUTH_VERSION)
        try:
            tg = f["tool"]
            intervals = {}
            for name, g in f["intervals"].items():
                intervals[name] = Intervals(
                    np.asarray(g["t_start_ns"][()], np.int64),
                    np.asarray(g["t_end_ns"][()], np.int64),
                    np.asarray(g["label"][()], np.int16),
                    tuple(json.loads(attr_text(g.attrs["names"]))),
                )
            env = None
            if "volumes" in f:
                ga = f["grid"].attrs
                names = tuple(attr_text(n) for n in f["labels/names"][()])
                env = EnvironmentTruth(
                    tuple(float(x) for x in ga["origin_mm"]),  # type: ignore[arg-type]
                    float(ga["voxel_mm"]),
                    names,
                    tuple(int(r) for r in f["labels/ranks"][()]),
                    np.asarray(f["volumes/initial"][()], np.uint8),
                    np.asarray(f["volumes/final"][()], np.uint8),
                )
            wanted = [g for g in f if g not in _RESERVED and (arrays is None or g in arrays)]
            per_sample = {g: {k: np.asarray(v[()]) for k, v in f[g].items()} for g in wanted}
            skip = {
                "lmaps_format",
                "lmaps_format_version",
                "lmaps_version",
                "command_line",
                "parameters",
                "inputs",
                "kind",
                "time_units",
                "length_units",
            }
            attrs = {
                k: (v.item() if isinstance(v, np.generic) else attr_text(v) if isinstance(v, bytes) else v)
                for k, v in f.attrs.items()
                if k not in skip
            }
            return Truth(
                kind=attr_text(f.attrs["kind"]),
                tip_offset_mm=np.asarray(tg["tip_offset_mm"][()], np.float64),
                blueprint_offset_mm=np.asarray(tg["blueprint_offset_mm"][()], np.float64),
                compliance_mm_per_n=np.asarray(tg["compliance_mm_per_n"][()], np.float64),
                nonlinearity_per_n=float(tg.attrs["nonlinearity_per_n"]),
                intervals=intervals,
                arrays=per_sample,
                attrs=attrs,
                environment=env,
            )
        except (KeyError, ValueError, TypeError) as err:
            raise FormatError(f"{path}: damaged truth file ({err})") from err


def truth_blocks(
    path: str | Path, group: str, names: tuple[str, ...], rows: int = 1 << 18
) -> Iterator[dict[str, NDArray[Any]]]:
    """The arrays ``names`` of the truth's per-sample ``group``, ``rows`` rows at a time (in
    order; nothing if the group or one of the arrays is missing)."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, TRUTH_KIND, TRUTH_VERSION)
        g = f.get(group)
        if g is None or not all(n in g for n in names):
            return
        n_rows = int(g[names[0]].shape[0])
        for start in range(0, n_rows, rows):
            yield {n: np.asarray(g[n][start : start + rows]) for n in names}


def truth_kind(path: str | Path) -> str | None:
    """The session kind (milling, pivot or compliance) a truth file describes, or None when
    ``path`` is no lmaps truth file (see :func:`lmaps.formats._hdf5.file_kind`)."""
    import h5py

    if file_kind(path) != TRUTH_KIND:
        return None
    with h5py.File(path, "r") as f:
        kind = f.attrs.get("kind")
    return None if kind is None else attr_text(kind)


def read_truth_provenance(path: str | Path) -> Provenance:
    with open_h5(path) as f:
        return read_provenance(f, path)
