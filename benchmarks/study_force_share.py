"""Issue 17 study (not a benchmark): how far could the force take the raster recording's PTM
towards 75 %, and how far does the removal view (``lmaps removal``, lmaps.mapping.removal)
take it?

Every voxel is cut by one entry, the first whose tool body covers it (the reading votes'
"cut"). The cutting force grows with the material removal rate (|F| ~ c rate^p), so the force
over a short window says how many of the voxels cut then were material; the reaction force
points from the material to the tool, so the voxels furthest against the force are the likely
material ones. The rule: a voxel of the PTM read as bone stays bone only if it is among its
crescent's n voxels furthest against the force, where n is the crescent's share of the
window's material count (the oracle rows: the true bone; the removal view: every material,
as its law counts it); the others become empty. Nothing else changes (the TFM is the map's).

Rows: the count from the truth (an oracle, the ceiling of the idea), ranked by the truth itself
(the best any keep-or-empty rule on the cut bone voxels can do), downwards (a prior that the
material is below, right for this block) or along the force; then the removal view itself:
the count from the force, with (c, p) fitted on the *other* recording's truth, for two
windows (lmaps.mapping.removal, as ``lmaps removal fit`` and ``view`` compute it); then, beyond
keep-or-empty, oracles that relabel the cut voxels as dura, bone or empty from per-cut counts
(exact, noisy, or the force's material count with the true bone): what evidence would pass
75 %. Run on a
pipeline output of sample_data (the maps keep their /timeline):

    lmaps pipeline sample_data -o OUT --quiet
    python benchmarks/study_force_share.py OUT
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from numpy.typing import NDArray

from lmaps.formats.map_file import read_map
from lmaps.mapping.labels import EMPTY
from lmaps.mapping.removal import (
    RemovalLaw,
    against_force,
    fit_law,
    fit_windows,
    keep_first,
    material_counts,
    material_mask,
    material_per_entry,
)
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.scoring import score
from lmaps.workflow.removal import MapEntries, map_entries

SAMPLES = Path(__file__).resolve().parents[1] / "sample_data"
NAMES = ("milling-raster", "milling-brownian")
TARE_S = RemovalLaw(1.0, 1.0).tare_s  # the law's default


@dataclass(frozen=True, eq=False)
class Recording:
    m: VoxelMap
    initial: NDArray[np.uint8]  # flat
    ptm: NDArray[np.uint8]  # the map's PTM, flat
    e: MapEntries
    cut: NDArray[np.int64]  # the voxels cut
    cut_by: NDArray[np.int64]  # the entry that cut each

    @property
    def bone(self) -> int:
        return self.m.labels.code("bone")


def load(out: Path, name: str) -> Recording:
    path = out / name / "map.h5"
    m = read_map(path).map
    with h5py.File(SAMPLES / name / "truth.h5") as f:
        initial = f["volumes/initial"][()].reshape(-1)
    e = map_entries(path, m, out / name / "session.h5", TARE_S)
    cut = np.flatnonzero(e.cut_at >= 0)
    return Recording(m, initial, project(m.histories(), "ptm"), e, cut, e.cut_at[cut])


def material_cut(r: Recording) -> NDArray[np.float64]:
    """Per entry, the true bone voxels it cut (the oracle)."""
    return material_per_entry(r.e.cut_at, r.initial == r.bone, r.e.times_s.size)


def forces(r: Recording) -> NDArray[np.float64]:
    out: NDArray[np.float64] = np.linalg.norm(r.e.force_n, axis=1)
    return out


def fit(r: Recording, w: float) -> RemovalLaw:
    """The law fitted on ``r``'s truth, as lmaps removal fit does (every material counted)."""
    voxel_mm3 = float(r.m.grid.voxel_mm) ** 3
    material = material_per_entry(r.e.cut_at, material_mask(r.initial), r.e.times_s.size)
    return fit_law(*fit_windows(r.e.times_s, forces(r), material, voxel_mm3, w, 1.0), w).law


def apply(r: Recording, keep_n: NDArray[np.int64], ranking: str) -> tuple[int, int]:
    if ranking == "truth":  # the true bone first: the best any such rule can do
        key = (r.initial[r.cut] != r.bone).astype(float)
    elif ranking == "down":
        key = r.m.grid.centres(np.stack(np.unravel_index(r.cut, r.m.grid.shape), axis=1))[:, 2]
    else:  # along the force on the tool: the material lies against it (the removal view)
        key = against_force(r.m.grid, r.cut, r.cut_by, r.e.centres_mm, r.e.force_n)
    out = keep_first(r.ptm, r.cut, r.cut_by, key, keep_n, r.bone, EMPTY)
    s = score(out.reshape(r.m.grid.shape), r.initial.reshape(r.m.grid.shape), r.m.labels)
    return s.correct, s.incorrect


def relabel(r: Recording, n_bone: NDArray[np.int64], n_dura: NDArray[np.int64]) -> tuple[int, int]:
    """Beyond keep-or-empty: every cut voxel the PTM reads bone or dura relabelled by its rank
    against the force in its cut: the first ``n_dura`` dura (the dura lies under the bone,
    furthest along the push), the next ``n_bone`` bone, the rest empty."""
    dura = r.m.labels.code("dura")
    key = against_force(r.m.grid, r.cut, r.cut_by, r.e.centres_mm, r.e.force_n)
    order = np.lexsort((r.cut, key, r.cut_by))
    by = r.cut_by[order]
    rank = np.arange(order.size) - np.searchsorted(by, by)
    voxels = r.cut[order]
    read = np.isin(r.ptm[voxels], [r.bone, dura])
    label = np.where(rank < n_dura[by], dura, np.where(rank < n_dura[by] + n_bone[by], r.bone, EMPTY))
    out = r.ptm.copy()
    out[voxels[read]] = label[read].astype(np.uint8)
    s = score(out.reshape(r.m.grid.shape), r.initial.reshape(r.m.grid.shape), r.m.labels)
    return s.correct, s.incorrect


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="an lmaps pipeline output folder of sample_data")
    args = ap.parse_args()
    rec = {n: load(args.out, n) for n in NAMES}
    print(f"{'rule':58} " + "  ".join(f"{n:>22}" for n in NAMES))

    def row(label: str, cells: list[tuple[int, int]]) -> None:
        print(f"{label:58} " + "  ".join(f"{c:>6} / {i:<6} ({c / (c + i):5.1%})" for c, i in cells))

    def ptm(r: Recording) -> tuple[int, int]:
        s = score(r.ptm.reshape(r.m.grid.shape), r.initial.reshape(r.m.grid.shape), r.m.labels)
        return s.correct, s.incorrect

    row("the PTM (Opt 1+2)", [ptm(rec[n]) for n in NAMES])
    for ranking in ("truth", "down", "force"):
        row(f"true bone count per crescent, ranked {ranking} (oracle)",
            [apply(rec[n], material_cut(rec[n]).astype(np.int64), ranking) for n in NAMES])
    for w in (0.05, 0.1):
        cells, fits = [], []
        for n in NAMES:
            r = rec[n]
            law = fit(rec[NAMES[1 - NAMES.index(n)]], w)
            fits.append(f"{law.c_n:.2f} rate^{law.p:.2f}")
            sizes = np.bincount(r.cut_by, minlength=r.e.times_s.size)
            keep = material_counts(law, r.e.times_s, forces(r), sizes, float(r.m.grid.voxel_mm) ** 3)
            cells.append(apply(r, keep, "force"))
        row(f"removal view (+-{w * 1000:.0f} ms, fitted on the other)", cells)
        print(f"{'':58} " + "  ".join(f"{'|F| = ' + s:>22}" for s in fits))
    # what evidence would pass 75 %: per-cut bone and dura counts, exact or noisy (oracles)
    cells_exact, cells_noisy, cells_force = [], [], []
    for n in NAMES:
        r = rec[n]
        size = r.e.times_s.size
        bone = material_cut(r)
        dura = material_per_entry(r.e.cut_at, r.initial == r.m.labels.code("dura"), size)
        cells_exact.append(relabel(r, bone.astype(np.int64), dura.astype(np.int64)))
        rng = np.random.default_rng(1)
        noisy = [np.rint(x * np.exp(rng.normal(0.0, 0.5, size))).astype(np.int64) for x in (bone, dura)]
        cells_noisy.append(relabel(r, noisy[0], noisy[1]))
        law = fit(rec[NAMES[1 - NAMES.index(n)]], 0.1)
        sizes = np.bincount(r.cut_by, minlength=size)
        material = material_counts(law, r.e.times_s, forces(r), sizes, float(r.m.grid.voxel_mm) ** 3)
        b = bone.astype(np.int64)
        cells_force.append(relabel(r, np.minimum(b, material), np.maximum(material - b, 0)))
    row("true bone and dura counts, relabelled (oracle)", cells_exact)
    row("the same, each count x lognormal(0.5) per entry (oracle)", cells_noisy)
    row("the force's material count (+-100 ms), true bone (oracle)", cells_force)


if __name__ == "__main__":
    main()
