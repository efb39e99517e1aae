"""A row of nine voxels milled by a 7-voxel cross, worked out by hand for every level.

Grid 9 x 3 x 3 (1 mm), layers across x: air x = 0..2, bone 3..5, dura 6..8. Tool and
active diameter 2.2 mm: at a voxel centre both spheres hold the centre and its six face
neighbours. The tool visits x = 0..8 along the middle row, moving +x (the first step has
no motion: naive shape). The sensor feels the tool sphere.

Readings (dominant label before removal): air, air, bone (x=3 ahead), bone, bone,
bone (bone beside x=5 still there), dura, dura, dura; 7 contacts.

Known voxels: the row (9) and the four side voxels of each step (36) = 45. The side voxels
get one entry each, the reading of their step: PTM wrong only at x = 2 (4 voxels), TFM
right only where the reading was air, x = 0, 1 (8 voxels).

Row voxel x gets entries from steps x-1, x, x+1. Naive (Opt -): labels r[x-1], r[x],
r[x+1]: PTM wrong at x = 1, 2 (bone in air) and 5 (dura in bone); TFM right only at x = 0.
Opt 2 blocks the bone after empty at x = 1, 2: PTM wrong only at 5, TFM right at 0, 1, 2.
Opt 1: step x+1 enters its back neighbour x as passive empty, the front part carries the
reading: entries r[x-1] (as front neighbour), r[x], empty. PTM wrong only at x = 2 (bone
from step 2), TFM wrong only at x = 8 (no step after it). Opt 1+2 blocks that bone at
x = 2: PTM all right.
"""

from __future__ import annotations

import numpy as np
import pytest

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.mapping.shapes import ShapeSpec
from lmaps.simulation.environment import Environment
from lmaps.simulation.experiment import build_maps, score_run
from lmaps.simulation.miller import simulate

EXPECTED = {  # level: (PTM correct, incorrect), (TFM correct, incorrect)
    "none": ((32 + 6, 4 + 3), (8 + 1, 28 + 8)),
    "opt2": ((32 + 8, 4 + 1), (8 + 3, 28 + 6)),
    "opt1": ((32 + 8, 4 + 1), (8 + 8, 28 + 1)),
    "opt1+2": ((32 + 9, 4 + 0), (8 + 8, 28 + 1)),
}


@pytest.fixture(scope="module")
def row_case():  # type: ignore[no-untyped-def]
    labels = LabelTable.default()
    vol = np.empty((9, 3, 3), dtype=np.uint8)
    vol[0:3], vol[3:6], vol[6:9] = labels.code("empty"), labels.code("bone"), labels.code("dura")
    env = Environment(Grid((0.0, 0.0, 0.0), 1.0, (9, 3, 3)), labels, vol)
    path = np.column_stack([np.arange(9) + 0.5, np.full(9, 1.5), np.full(9, 1.5)])
    shapes = ShapeSpec(2.2, 2.2, 4)
    run = simulate(env, path, shapes=shapes, exploration="path")
    return env, run, shapes


def test_readings_and_contacts(row_case) -> None:  # type: ignore[no-untyped-def]
    env, run, _ = row_case
    names = [env.labels.names[c] for c in run.readings]
    assert names == ["empty", "empty", "bone", "bone", "bone", "bone", "dura", "dura", "dura"]
    assert run.contacts == 7
    # Left standing: the four corner voxels of each material slice x = 3..8.
    assert int(np.count_nonzero(run.final != env.labels.code("empty"))) == 6 * 4


@pytest.mark.parametrize("level", list(EXPECTED))
def test_scores_match_the_hand_count(row_case, level: str) -> None:  # type: ignore[no-untyped-def]
    env, run, shapes = row_case
    maps = build_maps(env, run, shapes, [level])
    ptm, tfm = score_run(maps[level], run)
    assert ((ptm.correct, ptm.incorrect), (tfm.correct, tfm.incorrect)) == EXPECTED[level]
    assert ptm.known == tfm.known == 45
