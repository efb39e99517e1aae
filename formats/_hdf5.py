"""Shared HDF5 plumbing: opening with clear errors, format and version checks."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lmaps.errors import FormatError

if TYPE_CHECKING:
    from lmaps.formats.provenance import Provenance

FORMAT_ATTR = "lmaps_format"
VERSION_ATTR = "lmaps_format_version"


def _h5_error(err: BaseException) -> bool:
    """An error h5py raises for a damaged file (bad object headers, B-trees, heaps, chunks)."""
    if isinstance(err, OSError | RuntimeError):
        return True
    return isinstance(err, KeyError) and str(err).strip("'\"").startswith("Unable to")


@functools.cache
def _reader_class() -> Any:
    import h5py

    class ReadFile(h5py.File):  # type: ignore[misc]
        """h5py.File whose ``with`` block turns h5py's errors on a damaged file (raised while
        the block reads it: RuntimeError 'Unable to synchronously check link existence',
        OSError, KeyError 'Unable to open object') into one FormatError naming the file."""

        def __exit__(self, kind: Any, err: BaseException | None, tb: Any) -> None:
            super().__exit__(kind, err, tb)
            if err is not None and not isinstance(err, FormatError) and _h5_error(err):
                why = (str(err).splitlines() or [type(err).__name__])[0].strip("'\"")
                raise FormatError(f"{self._lmaps_path}: damaged HDF5 file ({why})") from err

    return ReadFile


def open_h5(path: str | Path, mode: str = "r") -> Any:
    """Open an HDF5 file, turning h5py's errors into one clear line (for reading, also the
    errors of a damaged file met inside the ``with`` block)."""
    import h5py

    path = Path(path)
    if mode == "r" and not path.exists():
        raise FormatError(f"{path}: no such file")
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, not a file")
    try:
        if mode != "r":
            return h5py.File(path, mode)
        f = _reader_class()(path, mode)
        f._lmaps_path = path
        return f
    except OSError as err:
        why = str(err).splitlines()[0].split(" (")[0]  # h5py's messages run over several lines
        raise FormatError(f"{path}: not a readable HDF5 file ({why})") from err


def kind_of(f: Any) -> str | None:
    """The lmaps format (``map``, ``volume``, ``truth``, ``session``, ``tool``, ...) of an open
    HDF5 file, or None for an HDF5 file that is not an lmaps file."""
    found = f.attrs.get(FORMAT_ATTR)
    return None if found is None else attr_text(found)


def file_kind(path: str | Path) -> str | None:
    """What kind of lmaps HDF5 file ``path`` is (its ``lmaps_format``), or None for a file
    that is not HDF5 or not an lmaps file. A missing file or a folder is a FormatError.

    This is the one check every command uses to decide what it was given."""
    import h5py

    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file")
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, not a file")
    try:
        with h5py.File(path, "r") as f:
            return kind_of(f)
    except OSError:  # not HDF5 (or unreadable): no lmaps HDF5 file either way
        return None


def check_format(f: Any, path: str | Path, kind: str, supported: int) -> int:
    """Check that an open file is an lmaps ``kind`` file of a version we can read."""
    found = kind_of(f)
    if found != kind:
        what = f"an lmaps {found!r} file" if found else "not an lmaps file"
        raise FormatError(f"{path}: expected an lmaps {kind!r} file, found {what}")
    version = int(f.attrs.get(VERSION_ATTR, 0))
    if version > supported:
        raise FormatError(
            f"{path}: {kind} format version {version} is newer than this lmaps reads ({supported}); upgrade lmaps"
        )
    if version < 1:
        raise FormatError(f"{path}: {kind} file without a valid format version")
    return version


def stamp_format(f: Any, kind: str, version: int) -> None:
    f.attrs[FORMAT_ATTR] = kind
    f.attrs[VERSION_ATTR] = version


def attr_text(value: Any) -> str:
    """An HDF5 string attribute as str (h5py gives bytes or str)."""
    return value.decode() if isinstance(value, bytes) else str(value)


def write_dataset(
    g: Any, name: str, data: Any, units: str | None = None, *, compress_above: int = 64, **attrs: Any
) -> Any:
    """A dataset with its units (gzip + shuffle above ``compress_above`` elements)."""
    import numpy as np

    arr = np.asarray(data)
    kwargs: dict[str, Any] = {"compression": "gzip", "shuffle": True} if arr.size > compress_above else {}
    ds = g.create_dataset(name, data=arr, **kwargs)
    if units is not None:
        ds.attrs["units"] = units
    ds.attrs.update(attrs)
    return ds


def read_dataset(g: Any, name: str, path: str | Path, what: str, dtype: Any = None) -> Any:
    """A dataset's values, or a FormatError naming the file and the missing or unreadable part."""
    import numpy as np

    if name not in g:
        raise FormatError(f"{path}: {what} has no dataset '{g.name.rstrip('/')}/{name}'")
    try:
        return np.asarray(g[name][()], dtype=dtype)
    except OSError as err:
        raise FormatError(f"{path}: cannot read {g.name}/{name} ({err})") from err


# Accepted dtype kinds per expected kind: integers are read as floats without loss of
# meaning, never floats as integers (a float time stamp would be cut silently).
_KINDS = {"int": "iu", "float": "fiu", "bool": "biu", "str": "OSU"}
_KIND_NAMES = {"int": "integers", "float": "numbers", "bool": "booleans", "str": "text"}


def _shape_text(shape: tuple[int | None, ...]) -> str:
    dims = ["N" if d is None else str(d) for d in shape]
    return "(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")"


def read_array(
    g: Any,
    name: str,
    path: str | Path,
    what: str,
    kind: str,
    shape: tuple[int | None, ...] | None = None,
    dtype: Any = None,
) -> Any:
    """A dataset's values, checked: present, holding ``kind`` values (``int``, ``float``,
    ``bool`` or ``str``), of ``shape`` (None: any length on that axis; None for ``shape``:
    any shape), cast to ``dtype`` without wrapping; else a FormatError naming the file, the
    dataset and what was found (a damaged or foreign file, never a traceback)."""
    import h5py
    import numpy as np

    full = f"{g.name.rstrip('/')}/{name}"
    if name not in g:
        raise FormatError(f"{path}: {what} has no dataset '{full}'")
    ds = g[name]
    if not isinstance(ds, h5py.Dataset):
        raise FormatError(f"{path}: {what}: '{full}' is a group, not a dataset")
    found = ds.dtype
    if found.kind not in _KINDS[kind]:
        raise FormatError(f"{path}: {what}: '{full}' holds {found} values; expected {_KIND_NAMES[kind]}")
    if shape is not None and (
        len(ds.shape) != len(shape) or any(w is not None and d != w for d, w in zip(ds.shape, shape, strict=True))
    ):
        raise FormatError(f"{path}: {what}: '{full}' has shape {ds.shape}; expected {_shape_text(shape)}")
    try:
        values = np.asarray(ds[()])
    except (OSError, ValueError, TypeError) as err:  # a damaged chunk or filter
        why = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise FormatError(f"{path}: cannot read {full} ({why})") from err
    if kind == "bool" and found.kind != "b" and values.size and not np.isin(values, (0, 1)).all():
        raise FormatError(f"{path}: {what}: '{full}' holds values other than 0 and 1; expected booleans")
    if kind == "str":
        return np.asarray([v.decode(errors="replace") if isinstance(v, bytes) else str(v) for v in values.ravel()],
                          dtype=object).reshape(values.shape)
    if dtype is None:
        return values
    want = np.dtype(dtype)
    if want.kind in "iu" and values.size:
        info = np.iinfo(want)
        if values.min() < info.min or values.max() > info.max:
            raise FormatError(f"{path}: {what}: '{full}' holds values outside the range of {want}")
    return values.astype(want)


def read_attr(obj: Any, name: str, path: str | Path, what: str, kind: str, default: Any = None) -> Any:
    """A scalar attribute, checked: ``kind`` is ``int``, ``float``, ``bool``, ``str`` or
    ``json`` (a JSON text, parsed); ``default`` when absent (None: required, a FormatError)."""
    import json

    import numpy as np

    where = obj.name.rstrip("/") or "/"
    if name not in obj.attrs:
        if default is not None:
            return default
        raise FormatError(f"{path}: {what}: '{where}' lacks the attribute '{name}'")
    value = obj.attrs[name]
    try:
        if kind in ("str", "json"):
            if not isinstance(value, str | bytes | np.str_ | np.bytes_):
                raise TypeError(type(value).__name__)
            text = attr_text(value)
            return json.loads(text) if kind == "json" else text
        arr = np.asarray(value)
        if arr.ndim or arr.dtype.kind not in _KINDS[kind]:
            raise TypeError(str(arr.dtype))
        if kind == "float":
            out = float(arr)
            if not np.isfinite(out):
                raise ValueError(out)
            return out
        return bool(arr) if kind == "bool" else int(arr)
    except (TypeError, ValueError) as err:
        raise FormatError(f"{path}: {what}: attribute '{where}@{name}' is not a valid {kind} ({value!r:.40})") from err


def read_provenance(f: Any, path: str | Path) -> Provenance:
    """The Provenance of an open lmaps file; its JSON attributes damaged: a FormatError."""
    from lmaps.formats.provenance import Provenance

    try:
        return Provenance.from_attrs(f.attrs)
    except (ValueError, TypeError, KeyError, AttributeError) as err:
        raise FormatError(f"{path}: damaged provenance attributes ({err})") from err
