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


def check_format(f: Any, path: str | Path, kind: str, supported: int) -> int:
    """Check that an open file is an lmaps ``kind`` file of a version we can read."""
    found = f.attrs.get(FORMAT_ATTR)
    if isinstance(found, bytes):
        found = found.decode()
    if found != kind:
        what = f"an lmaps {found!r} file" if found else "not an lmaps file"
        raise FormatError(f"{path}: expected an lmaps {kind!r} file, found {what}")
    version = int(f.attrs.get(VERSION_ATTR, 0))
    if version > supported:
        raise FormatError(
            f"{path}: {kind} format version {version} is newer than this lmaps reads "
            f"({supported}); upgrade lmaps"
        )
    if version < 1:
        raise FormatError(f"{path}: {kind} file without a valid format version")
    return version


def stamp_format(f: Any, kind: str, version: int) -> None:
    f.attrs[FORMAT_ATTR] = kind
    f.attrs[VERSION_ATTR] = version
