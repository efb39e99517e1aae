"""Shared HDF5 plumbing: opening with clear errors, format and version checks."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lmaps.errors import FormatError

FORMAT_ATTR = "lmaps_format"
VERSION_ATTR = "lmaps_format_version"


def open_h5(path: str | Path, mode: str = "r") -> Any:
    """Open an HDF5 file, turning h5py's errors into one clear line."""
    import h5py

    path = Path(path)
    if mode == "r" and not path.exists():
        raise FormatError(f"{path}: no such file")
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, not a file")
    try:
        return h5py.File(path, mode)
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
