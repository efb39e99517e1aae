"""The batch's step cache reads back the pipeline's records only: an entry naming anything
else (a function to call) is refused before it runs, and the step runs again."""

from __future__ import annotations

import io
import os
import pickle
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from lmaps.mapping.grid import Grid
from lmaps.workflow._step import StepOptions, arg
from lmaps.workflow.batch_cache import StepCache, load_records
from lmaps.workflow.pipeline import run_pipeline


def test_records_arrays_and_paths_round_trip() -> None:
    grid = Grid(origin_mm=np.array([1.0, 2.0, 3.0]), voxel_mm=0.5, shape=(4, 5, 6))
    kept = (grid, Path("/data/a.h5"), np.arange(6, dtype=np.int32).reshape(2, 3), np.float64(2.5), {"n": (1, 2.0)})
    back = load_records(io.BytesIO(pickle.dumps(kept)))
    assert back[0] == grid and back[1] == Path("/data/a.h5") and back[3] == 2.5 and back[4] == {"n": (1, 2.0)}
    np.testing.assert_array_equal(back[2], kept[2])
    assert back[2].dtype == np.int32


@pytest.mark.parametrize("payload", [
    pickle.dumps(os.system),  # a function outside lmaps
    pickle.dumps(shutil.rmtree),
    pickle.dumps(run_pipeline),  # a function inside lmaps: not a record
    b"\x80\x04clmaps.workflow.pipeline\nshutil.rmtree\n.",  # a dotted name reaching through a module
    b"\x80\x04clmaps.workflow.pipeline\nshutil\n.",  # a module
])
def test_anything_but_a_record_is_refused(payload: bytes) -> None:
    with pytest.raises(pickle.UnpicklingError, match="is not one of the pipeline's records"):
        load_records(io.BytesIO(payload))


@dataclass(frozen=True)
class _Options(StepOptions):
    command = ("build",)
    output: Path = arg(flag="-o")


class _Touch:
    """Unpickling this with plain pickle would create ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (Path.touch, (str(self.marker),))


def test_a_planted_entry_is_ignored_and_runs_nothing(tmp_path: Path) -> None:
    output = tmp_path / "map.h5"
    output.write_bytes(b"an artefact")
    cache = StepCache(tmp_path / ".lmaps-batch", "batch-1")
    options = _Options(output=output)
    cache.folder.mkdir()
    marker = tmp_path / "ran"
    entry = cache._entry(options.command_line())
    entry.write_bytes(pickle.dumps(("batch-1", options.command_line(), "sha", _Touch(marker))))
    assert cache.lookup(options) == (False, None)
    assert not marker.exists()
