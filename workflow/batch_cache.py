"""Resuming a batch: a step whose artefact exists and whose recorded provenance matches is
not run again.

A step is skipped when its ``output`` file exists, the command line in the artefact's
provenance is the step's, every input the artefact recorded still has the SHA-256 it had,
and the step's result (the values the pipeline needs from it, e.g. a map's voxel count) was
kept in ``OUT/.lmaps-batch/`` when the step ran, against the artefact's own SHA-256.

Results are pickles of the pipeline's own records, read back through an allow-list: lmaps's
own dataclasses and enums, numpy arrays and paths. An entry that names any other global (a
function to call, a module) is refused before anything of it runs, and the step runs again;
so a resumed folder that someone else could write to costs a re-run, not code execution.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from lmaps.errors import LmapsError
from lmaps.workflow._step import Reporter, StepOptions
from lmaps.workflow.manifest import Manifest
from lmaps.workflow.pipeline_milling import Run

R = TypeVar("R")
CACHE_FOLDER = ".lmaps-batch"

# what numpy arrays and scalars and pathlib paths pickle as (numpy 1 and 2 spell the module apart)
_ALLOWED = frozenset({
    ("pathlib", "PosixPath"), ("pathlib", "WindowsPath"), ("pathlib", "PurePosixPath"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    *((m, n) for m in ("numpy._core.multiarray", "numpy.core.multiarray") for n in ("_reconstruct", "scalar")),
})


class _Records(pickle.Unpickler):
    """Unpickles the pipeline's records only (see the module's docstring)."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        if (module == "lmaps" or module.startswith("lmaps.")) and "." not in name:
            found = super().find_class(module, name)
            if isinstance(found, type) and (dataclasses.is_dataclass(found) or issubclass(found, enum.Enum)):
                return found
        raise pickle.UnpicklingError(f"{module}.{name} is not one of the pipeline's records")


def load_records(fh: Any) -> Any:
    """Unpickle ``fh`` (a binary file) through the allow-list."""
    return _Records(fh).load()


@dataclass(frozen=True)
class StepCache:
    """Where step results are kept (``folder``), and which of them count: with ``force`` only
    those of this batch (``batch_id``), else any whose artefact still matches."""

    folder: Path
    batch_id: str
    force: bool = False

    def _entry(self, line: str) -> Path:
        return self.folder / (hashlib.sha256(line.encode()).hexdigest()[:40] + ".pickle")

    def lookup(self, options: StepOptions) -> tuple[bool, Any]:
        """(True, result) when the step may be skipped, else (False, None)."""
        from lmaps.formats.provenance import sha256_file

        output = getattr(options, "output", None)
        line = options.command_line()
        entry = self._entry(line)
        if not isinstance(output, Path) or not output.is_file() or not entry.is_file():
            return False, None
        try:
            with entry.open("rb") as fh:
                batch_id, kept_line, output_sha, result = load_records(fh)
            if kept_line != line or (self.force and batch_id != self.batch_id):
                return False, None
            if sha256_file(output) != output_sha or not _provenance_matches(output, line):
                return False, None
        except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError):
            return False, None
        return True, result

    def store(self, options: StepOptions, result: Any) -> None:
        from lmaps.formats._atomic import atomic_path
        from lmaps.formats.provenance import sha256_file

        output = getattr(options, "output", None)
        if not isinstance(output, Path) or not output.is_file():
            return
        self.folder.mkdir(exist_ok=True)
        line = options.command_line()
        with atomic_path(self._entry(line)) as tmp, tmp.open("wb") as fh:
            pickle.dump((self.batch_id, line, sha256_file(output), result), fh)


def _provenance_matches(artefact: Path, line: str) -> bool:
    """The artefact records ``line`` and its inputs are unchanged (SHA-256)."""
    import h5py

    from lmaps.formats.provenance import Provenance, sha256_file

    try:
        with h5py.File(artefact, "r") as f:
            prov = Provenance.from_attrs(dict(f.attrs))
    except OSError:
        return False
    if prov.command_line != line:
        return False
    return all(Path(p).is_file() and sha256_file(p) == h for p, h in prov.inputs)


class BatchRun(Run):
    """The pipeline's bookkeeping in a batch task: steps found complete are skipped (counted
    in ``skipped``), results of steps that ran are kept for the next run."""

    def __init__(
        self, manifest: Manifest, reporter: Reporter, advance: Callable[[float], None], cache: StepCache | None
    ) -> None:
        super().__init__(manifest, reporter, advance)
        self.cache = cache
        self.skipped = 0
        self.ran = 0

    def step(self, fn: Callable[..., R], options: StepOptions, where: str) -> R:
        if self.cache is not None:
            hit, result = self.cache.lookup(options)
            if hit:
                self.lines.append(options.command_line())
                self.skipped += 1
                self.advance(1)
                return result  # type: ignore[no-any-return]
        result = super().step(fn, options, where)
        self.ran += 1
        if self.cache is not None:
            self.cache.store(options, result)
        return result


class TrainingDoneError(LmapsError):
    """Raised by :class:`TrainingRun` at the map's build, after every classifier's training."""


class TrainingRun(BatchRun):
    """Runs a milling recording's training steps only: the batch trains each recording's
    classifiers as a task of its own, with the very options the milling task will find
    complete (so the choice of training recordings stays in one place, milling_run)."""

    def step(self, fn: Callable[..., R], options: StepOptions, where: str) -> R:
        from lmaps.workflow.build import build
        from lmaps.workflow.classify import train_classifier

        if fn is build:
            raise TrainingDoneError(where)
        if fn is not train_classifier:
            return None  # type: ignore[return-value]  # apply, evaluate, fuse: the milling task's
        return super().step(fn, options, where)
