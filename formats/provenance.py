"""Provenance of every artefact: who wrote it, from what, with which parameters."""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lmaps import __version__


def sha256_file(path: str | Path) -> str:
    """SHA-256 of a file, or of every file below a folder (sorted by relative path)."""
    path = Path(path)
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class Provenance:
    """What an artefact records about its making. Stored as HDF5 root attributes."""

    command_line: str
    parameters: Mapping[str, Any] = field(default_factory=dict)
    inputs: tuple[tuple[str, str], ...] = ()  # (path, sha256)
    lmaps_version: str = __version__

    @classmethod
    def capture(
        cls,
        parameters: Mapping[str, Any] | None = None,
        inputs: Iterable[str | Path] = (),
        command_line: str | None = None,
    ) -> Provenance:
        """Provenance of the running command, hashing each input file."""
        from lmaps.formats._atomic import protect

        paths = tuple(Path(p) for p in inputs)
        protect(paths)
        argv = command_line if command_line is not None else " ".join(["lmaps", *sys.argv[1:]])
        return cls(
            command_line=argv,
            parameters=dict(parameters or {}),
            inputs=tuple((str(p), sha256_file(p)) for p in paths),
        )

    def to_attrs(self) -> dict[str, str]:
        return {
            "lmaps_version": self.lmaps_version,
            "command_line": self.command_line,
            "parameters": json.dumps(self.parameters, sort_keys=True, default=str),
            "inputs": json.dumps([{"path": p, "sha256": h} for p, h in self.inputs]),
        }

    @classmethod
    def from_attrs(cls, attrs: Mapping[str, Any]) -> Provenance:
        def text(key: str, default: str) -> str:
            value = attrs.get(key, default)
            return value.decode() if isinstance(value, bytes) else str(value)

        inputs = json.loads(text("inputs", "[]"))
        return cls(
            command_line=text("command_line", ""),
            parameters=json.loads(text("parameters", "{}")),
            inputs=tuple((d["path"], d["sha256"]) for d in inputs),
            lmaps_version=text("lmaps_version", "unknown"),
        )
