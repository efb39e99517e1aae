"""Atomic output: write beside the target, then rename over it."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from lmaps.errors import FormatError

# The files the running command reads (registered by Provenance.capture): never written over.
_INPUTS: set[Path] = set()


def protect(paths: Iterator[Path] | list[Path] | tuple[Path, ...]) -> None:
    """Mark input files of the running command: atomic_path refuses to replace them."""
    for p in paths:
        if p.is_file():
            _INPUTS.add(p.resolve())


def unprotect_all() -> None:
    """Forget the protected inputs (between the steps of one process, e.g. the pipeline)."""
    _INPUTS.clear()


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it to ``target`` on success.

    A reader never sees a half-written file, and a failed write leaves any old file intact.
    Refuses a target that is a folder or one of the command's inputs.
    """
    target = Path(target)
    folder = target.parent if str(target.parent) else Path()
    if not folder.is_dir():
        raise FormatError(f"{target}: folder {folder} does not exist")
    if target.is_dir():
        raise FormatError(f"{target}: is a folder; give a file name")
    if target.resolve() in _INPUTS:
        raise FormatError(f"{target}: the output would overwrite an input of this command; choose another name")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp makes the file private (0600); give it the permissions a new file would get.
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o666 & ~umask)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
