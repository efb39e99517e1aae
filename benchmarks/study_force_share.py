"""Issue 17 study (not a benchmark, not a method of lmaps): how far could the force take the
raster recording's PTM towards 75 %?

Every voxel is cut by one entry, the first whose tool body covers it (the reading votes'
"cut"). The cutting force grows with the material removal rate (|F| ~ c rate^p), so the force
over a short window says how many of the voxels cut then were material; the reaction force
points from the material to the tool, so the voxels furthest against the force are the likely
material ones. The rule: a voxel of the PTM read as bone stays bone only if it is among its
crescent's n voxels furthest against the force, where n is the crescent's share of the
window's material count; the others become empty. Nothing else changes (the TFM is the map's).

Rows: the count from the truth (an oracle, the ceiling of the idea), ranked by the truth itself
(the best any keep-or-empty rule on the cut bone voxels can do), downwards (a prior that the
material is below, right for this block) or along the force;
then the count from the force, with (c, p) fitted on the *other* recording's truth, for two
windows. Run on a pipeline output of sample_data (the maps keep their /timeline):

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
from scipy.spatial.transform import Rotation, Slerp

from lmaps.formats.map_file import read_map, read_timeline
from lmaps.mapping.views import project
from lmaps.mapping.votes import VoteCounter
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.scoring import score

SAMPLES = Path(__file__).resolve().parents[1] / "sample_data"
NAMES = ("milling-raster", "milling-brownian")
STILL_SAMPLES = 50  # the recordings start still, out of contact: the force sensor's offset


@dataclass(frozen=True)
class Recording:
    m: VoxelMap
    initial: NDArray[np.uint8]
    ptm: NDArray[np.uint8]  # the map's PTM, flat
    times_s: NDArray[np.float64]
    centres: NDArray[np.float64]  # (N, 3) the entries' tool centres
    force: NDArray[np.float64]  # (N, 3) base frame, at the entries
    cut: NDArray[np.int64]  # the voxels cut
    cut_by: NDArray[np.int64]  # the entry that cut each


def load(out: Path, name: str) -> Recording:
    path = out / name / "map.h5"
    m = read_map(path).map
    tl = read_timeline(path)
    with h5py.File(SAMPLES / name / "truth.h5") as f:
        initial = f["volumes/initial"][()]
    counter = VoteCounter(m.stencils, len(m.labels.names))
    counter.add(tl["labels"], tl["positions_mm"], tl["directions"])
    cut_at = counter.cut_entries()
    cut = np.flatnonzero(cut_at >= 0)
    with h5py.File(out / name / "session.h5") as f:
        ft, fs = f["force/t_ns"][()].astype(float), f["force/force"][()]
        pt, q = f["pose/t_ns"][()].astype(float), f["pose/orientation"][()]
    te = tl["t_ns"].astype(float)
    fs = fs - np.median(fs[:STILL_SAMPLES], axis=0)
    sensor = np.stack([np.interp(te, ft, fs[:, i]) for i in range(3)], axis=1)
    base = Slerp(pt, Rotation.from_quat(q))(np.clip(te, pt[0], pt[-1])).apply(sensor)
    ptm = project(m.histories(), "ptm")
    return Recording(m, initial, ptm, tl["times_s"], tl["positions_mm"], base, cut, cut_at[cut])


def windowed(r: Recording, x: NDArray[np.float64], w: float) -> NDArray[np.float64]:
    """Sum of ``x`` over the entries within ``w`` s of each entry."""
    cs = np.r_[0.0, np.cumsum(x)]
    lo = np.searchsorted(r.times_s, r.times_s - w)
    hi = np.searchsorted(r.times_s, r.times_s + w, side="right")
    out: NDArray[np.float64] = cs[hi] - cs[lo]
    return out


def material_cut(r: Recording) -> NDArray[np.float64]:
    """Per entry, the true bone voxels it cut (the oracle)."""
    bone = r.initial.reshape(-1)[r.cut] == r.m.labels.code("bone")
    return np.bincount(r.cut_by, weights=bone.astype(float), minlength=r.times_s.size)


def fit_power_law(r: Recording, w: float) -> tuple[float, float]:
    """(c, p) of |F| = c rate^p, rate the true bone voxels cut per second over the window."""
    span = windowed(r, np.r_[np.diff(r.times_s), 0.0], w)
    rate = windowed(r, material_cut(r), w) / np.maximum(span, 1e-3)
    f = np.linalg.norm(r.force, axis=1)
    ok = (rate > 1) & (f > 1)
    p, log_c = np.polyfit(np.log(rate[ok]), np.log(f[ok]), 1)
    return float(np.exp(log_c)), float(p)


def counts_from_force(r: Recording, c: float, p: float, w: float) -> NDArray[np.int64]:
    f = np.linalg.norm(r.force, axis=1)
    rate = np.where(f > 1, (np.maximum(f, 1e-9) / c) ** (1 / p), 0.0)
    dt = np.clip(np.diff(r.times_s, prepend=r.times_s[0]), 0.0, 0.05)
    sizes = np.bincount(r.cut_by, minlength=r.times_s.size).astype(float)
    share = windowed(r, rate * dt, w) / np.maximum(windowed(r, sizes, w), 1e-9)
    return np.rint(np.clip(share, 0, 1) * sizes).astype(np.int64)


def apply(r: Recording, keep_n: NDArray[np.int64], ranking: str) -> tuple[int, int]:
    m, labels, ptm = r.m, r.m.labels, r.ptm
    xyz = m.grid.centres(np.stack(np.unravel_index(r.cut, m.grid.shape), axis=1))
    rel = xyz - r.centres[r.cut_by]
    if ranking == "truth":  # the true bone first: the best any such rule can do
        key = (r.initial.reshape(-1)[r.cut] != labels.code("bone")).astype(float)
    elif ranking == "down":
        key = rel[:, 2]
    else:  # along the force on the tool: the material lies against it
        d = r.force[r.cut_by]
        key = np.einsum("ij,ij->i", rel, d / np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None])
    order = np.lexsort((key, r.cut_by))
    by = r.cut_by[order]
    rank = np.arange(order.size) - np.searchsorted(by, by)
    voxels = r.cut[order]
    drop = (ptm[voxels] == labels.code("bone")) & (rank >= keep_n[by])
    out = ptm.copy()
    out[voxels[drop]] = labels.code("empty")
    s = score(out.reshape(m.grid.shape), r.initial, labels)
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
        s = score(r.ptm.reshape(r.m.grid.shape), r.initial, r.m.labels)
        return s.correct, s.incorrect

    row("the PTM (Opt 1+2)", [ptm(rec[n]) for n in NAMES])
    for ranking in ("truth", "down", "force"):
        row(f"true bone count per crescent, ranked {ranking} (oracle)",
            [apply(rec[n], material_cut(rec[n]).astype(np.int64), ranking) for n in NAMES])
    for w in (0.05, 0.1):
        cells, fits = [], []
        for n in NAMES:
            other = rec[NAMES[1 - NAMES.index(n)]]
            c, p = fit_power_law(other, w)
            fits.append(f"{c:.2f} rate^{p:.2f}")
            cells.append(apply(rec[n], counts_from_force(rec[n], c, p, w), "force"))
        row(f"count from the force (+-{w * 1000:.0f} ms, fitted on the other), along it", cells)
        print(f"{'':58} " + "  ".join(f"{'|F| = ' + s:>22}" for s in fits))


if __name__ == "__main__":
    main()
