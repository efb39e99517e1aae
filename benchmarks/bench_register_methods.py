"""Registration methods compared (issue 19): lmaps's ICP on label-boundary points against a
SimpleITK volume registration, on cases of the registration experiment.

    python benchmarks/bench_register_methods.py [--seeds 5] [--cases NAME,...] [--sitk NAME,...]

SimpleITK is not a dependency of lmaps: install it only to run this (``pip install SimpleITK``).

Cases (:class:`RegistrationSetup` defaults: a 30 x 30 x 24 mm block at 0.5 mm, a CT at 0.4 mm
misaligned by 2 mm and 3 degrees about the seed's directions, blurred by a voxel):

- ``sanity``: the ridged environment itself, every voxel known, against the CT (both methods
  must come back close to exact: this checks the frames);
- ``ridged-raster-50``, ``ridged-raster-100``, ``ridged-brownian-100``, ``flat-raster-100``: the
  Opt 1+2 PTM of a complete milling after that share of its steps (as ``map_points`` builds it);
- ``speed``: bench_register.py's case in-process, a 0.25 mm map of 98,304 known voxels (a 16 x 16
  mm patch) against a 512 x 512 x 200 volume at 0.4 mm, one registration.

Both methods start from the identity and see the CT within ``NEAR_MM`` of the map (as ``lmaps
register`` crops it; the whole CT in the experiment's cases). Seconds are per registration from the
two label volumes: the ICP's boundary points of both sides and the fit; SimpleITK's distance
maps of both sides and the fit.

- ``none``: the identity, the error left without a registration (the baseline).
- ``icp``: :func:`register_points` of the map's bone and dura boundary points to the CT's.
- ``sitk-*``: a rigid Euler3DTransform of the map (fixed image) to the CT (moving image): the
  signed distance (mm) to the bone's boundary in each, MeanSquares, the metric's fixed mask the
  map's known voxels (unknown is not empty: a map's distances are taken to its known non-bone
  voxels only), linear interpolation, shrink factors 4, 2, 1 with smoothing sigmas 2, 1, 0
  voxels, scales from physical shift, all masked voxels sampled, the rotation about the known
  voxels' centroid. The optimizer (:data:`OPTIMIZERS`, every one tried is kept): ``rsgd``,
  ``rsgd-fine``: RegularStepGradientDescent, first step 1, relaxation 0.5, down to a step of
  0.001 (200 iterations per level) or 1e-5 (500); ``gd``, ``gd-once``, ``gd-each``:
  GradientDescent, 200 iterations, convergence 1e-6 over 10, the learning rate 1 or estimated
  by ITK once per level or every iteration. A fit whose metric ends with no valid points (the
  map moved off the CT) counts as failed.

Errors as :func:`register_points`: E = T_est T^-1 as the translation at the map's boundary
points' centroid (mm) and the rotation angle (degrees).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt
from scipy.spatial.transform import Rotation

from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import UNKNOWN, LabelTable
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import MapSettings, VoxelMap
from lmaps.registration import boundary_points
from lmaps.simulation.miller import SimulationRun
from lmaps.simulation.registration_experiment import RegistrationSetup, ct_points, register_points

Volume = tuple[Grid, NDArray[np.uint8]]
# map grid and PTM, CT grid and labels, the true map -> CT transform: error_mm, error_deg
Method = Callable[[Volume, Volume, NDArray[np.float64]], tuple[float, float]]

TABLE = LabelTable.default()
BONE, DURA = TABLE.code("bone"), TABLE.code("dura")


def _gradient_descent(R: Any, estimate: Any) -> None:
    """GradientDescent, 200 iterations, convergence 1e-6 over 10; ``estimate``: the learning
    rate's estimation (Never: 1, Once per level, EachIteration)."""
    R.SetOptimizerAsGradientDescent(
        learningRate=1.0,
        numberOfIterations=200,
        convergenceMinimumValue=1e-6,
        convergenceWindowSize=10,
        estimateLearningRate=estimate,
    )


# the optimizers tried (all reported): RegularStepGradientDescent with a first step of 1 (about a
# mm, with scales from physical shift) and relaxation 0.5, stopped at a step of 0.001 or 1e-5;
# GradientDescent at a learning rate of 1, or estimated by ITK once per level or every iteration
OPTIMIZERS: dict[str, Callable[[Any], None]] = {
    "rsgd": lambda R: R.SetOptimizerAsRegularStepGradientDescent(
        learningRate=1.0, minStep=1e-3, numberOfIterations=200, relaxationFactor=0.5
    ),
    "rsgd-fine": lambda R: R.SetOptimizerAsRegularStepGradientDescent(
        learningRate=1.0, minStep=1e-5, numberOfIterations=500, relaxationFactor=0.5, gradientMagnitudeTolerance=1e-10
    ),
    "gd": lambda R: _gradient_descent(R, R.Never),
    "gd-once": lambda R: _gradient_descent(R, R.Once),
    "gd-each": lambda R: _gradient_descent(R, R.EachIteration),
}
CASES = {  # environment, path, share of the steps ("" path: the environment itself)
    "sanity": ("ridged", "", 1.0),
    "ridged-raster-50": ("ridged", "raster", 0.5),
    "ridged-raster-100": ("ridged", "raster", 1.0),
    "ridged-brownian-100": ("ridged", "brownian", 1.0),
    "flat-raster-100": ("flat", "raster", 1.0),
    "speed": ("ridged", "", 1.0),
}


def _sitk() -> Any:
    import SimpleITK

    return SimpleITK


def score(T_est: NDArray[np.float64], T: NDArray[np.float64], centre: NDArray[np.float64]) -> tuple[float, float]:
    """As register_points: the error E = T_est T^-1 at ``centre`` (mm) and its angle (degrees)."""
    E = T_est @ np.linalg.inv(T)
    e_t = E[:3, :3] @ centre + E[:3, 3] - centre
    e_r = Rotation.from_matrix(E[:3, :3]).as_rotvec()
    return float(np.linalg.norm(e_t)), float(np.degrees(np.linalg.norm(e_r)))


def near(m: Volume, ct: Volume) -> Volume:
    """The part of the CT that ``lmaps register`` searches: within NEAR_MM of the map's known voxels."""
    from lmaps.workflow.register import volume_near_map

    g, part = volume_near_map(m[0], m[1], None, ct[0], ct[1])
    return g, np.asarray(part, dtype=np.uint8)


def no_method(m: Volume, ct: Volume, T: NDArray[np.float64]) -> tuple[float, float]:
    """The identity: the error left without registering (the misalignment at the map's centroid)."""
    return score(np.eye(4), T, boundary_points(m[0], m[1], (BONE, DURA)).points_mm.mean(axis=0))


def icp_method(m: Volume, ct: Volume, T: NDArray[np.float64]) -> tuple[float, float]:
    source = boundary_points(m[0], m[1], (BONE, DURA))
    got = register_points(source, ct_points(near(m, ct)), T)
    if got["failed"]:
        raise RuntimeError(str(got["failed"]))
    return float(str(got["error_mm"])), float(str(got["error_deg"]))


def signed_distance(grid: Grid, labels: NDArray[np.uint8], code: int) -> NDArray[np.float32]:
    """Signed distance (mm, negative inside) to the boundary between ``code`` and the known
    voxels of other labels (unknown voxels are neither: no boundary against them)."""
    inside = labels == code
    outside = (labels != UNKNOWN) & ~inside
    if not inside.any() or not outside.any():
        raise RuntimeError(f"no boundary of label {code}")
    v = grid.voxel_mm
    d_out: NDArray[np.float64] = distance_transform_edt(~inside, sampling=v)  # to the nearest inside voxel's centre
    d_in: NDArray[np.float64] = distance_transform_edt(~outside, sampling=v)
    return np.where(inside, v / 2 - d_in, d_out - v / 2).astype(np.float32)


def image(grid: Grid, values: NDArray[Any]) -> Any:
    """A SimpleITK image of an lmaps array: indexed [ix, iy, iz], so [z, y, x] for sitk; its
    origin the first voxel's centre."""
    img = _sitk().GetImageFromArray(np.ascontiguousarray(values.transpose(2, 1, 0)))
    img.SetSpacing((grid.voxel_mm,) * 3)
    img.SetOrigin(tuple(float(x) for x in grid.origin + grid.voxel_mm / 2))
    return img


def affine(transform: Any) -> NDArray[np.float64]:
    """The 4x4 of a sitk transform, whatever its parametrisation (x -> A x + b)."""
    b = np.asarray(transform.TransformPoint((0.0, 0.0, 0.0)))
    out = np.eye(4)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.0
        out[:3, i] = np.asarray(transform.TransformPoint(tuple(e))) - b
    out[:3, 3] = b
    return out


def sitk_method(optimizer: str) -> Method:
    def run(m: Volume, ct: Volume, T: NDArray[np.float64]) -> tuple[float, float]:
        sitk = _sitk()
        part = near(m, ct)
        known = m[1] != UNKNOWN
        fixed = image(m[0], signed_distance(m[0], m[1], BONE))
        moving = image(part[0], signed_distance(part[0], part[1], BONE))
        R = sitk.ImageRegistrationMethod()
        R.SetMetricAsMeanSquares()
        R.SetMetricFixedMask(image(m[0], known.astype(np.uint8)))
        R.SetMetricSamplingStrategy(R.NONE)
        R.SetInterpolator(sitk.sitkLinear)
        OPTIMIZERS[optimizer](R)
        R.SetOptimizerScalesFromPhysicalShift()
        R.SetShrinkFactorsPerLevel([4, 2, 1])
        R.SetSmoothingSigmasPerLevel([2, 1, 0])
        R.SmoothingSigmasAreSpecifiedInPhysicalUnitsOff()
        tx = sitk.Euler3DTransform()
        tx.SetCenter(tuple(float(x) for x in m[0].centres(np.argwhere(known)).mean(axis=0)))
        R.SetInitialTransform(tx, inPlace=True)
        R.Execute(fixed, moving)  # tx: fixed (map) points -> moving (CT) points, i.e. map -> CT
        if not R.GetMetricValue() < 1e300:  # ITK's "no valid points": the map moved off the CT
            raise RuntimeError(f"no overlap left ({R.GetOptimizerStopConditionDescription()})")
        centre = boundary_points(m[0], m[1], (BONE, DURA)).points_mm.mean(axis=0)
        return score(affine(tx), T, centre)

    return run


def maps(setup: RegistrationSetup, run: SimulationRun, fractions: list[float]) -> list[NDArray[np.uint8]]:
    """The PTM (on setup.grid) after each share of ``run``'s steps, as map_points builds it."""
    g = setup.grid
    m = VoxelMap(g, TABLE, MapSettings.from_level("opt1+2", setup.shapes))
    out: list[NDArray[np.uint8]] = []
    done = 0
    for f in sorted(fractions):
        k = max(1, round(f * run.steps))
        if k > done:
            sl = slice(done, k)
            m.insert_batch(run.readings[sl], run.times[sl], run.map_positions[sl], run.directions[sl])
            done = k
        out.append(project(m.histories(), "ptm").reshape(g.shape))
    return out


def speed_case() -> tuple[Volume, Volume, NDArray[np.float64]]:
    """bench_register.py's map, volume and true transform."""
    shape, v = (512, 512, 200), 0.4
    env = RegistrationSetup(block_mm=(shape[0] * v, shape[1] * v, shape[2] * v), bone_top_mm=shape[2] * v / 2)
    ct = Grid((0.0, 0.0, 0.0), v, shape)
    vol = np.empty(shape, np.uint8)
    for i in range(shape[0]):  # a slab at a time
        idx = np.stack(np.meshgrid([i], np.arange(shape[1]), np.arange(shape[2]), indexing="ij"), -1).reshape(-1, 3)
        vol[i] = env.labels_at("ridged", ct.centres(idx)).reshape(shape[1], shape[2])
    from bench_register import patch_and_truth  # the same patch and transform (this script's folder)

    g, T = patch_and_truth(shape[0] * v / 2, shape[1] * v / 2, shape[2] * v / 2)
    lab = env.labels_at("ridged", g.all_centres() @ T[:3, :3].T + T[:3, 3]).reshape(g.shape)
    z = np.arange(g.shape[2])[None, None, :]
    ptm = np.where((z >= 12) & (z < 36), lab, UNKNOWN).astype(np.uint8)  # 24 voxels deep around the surface
    return (g, ptm), (ct, vol), T


def cases(setup: RegistrationSetup, names: list[str], seeds: int) -> Any:
    """(case, seed, map, CT, true transform) of every case and seed; a raster's map once per case."""
    for name in names:
        kind, path, fraction = CASES[name]
        if name == "speed":
            m, ct, T = speed_case()
            yield name, 0, m, ct, T
            continue
        ptm: NDArray[np.uint8] | None = None
        for seed in range(seeds):
            if path == "":
                ptm = setup.environment(kind).volume
            elif ptm is None or path != "raster":
                ptm = maps(setup, setup.run(kind, path, "complete", seed), [fraction])[0]
            T = setup.misalignment(seed)
            yield name, seed, (setup.grid, ptm), setup.ct(kind, T, seed), T


def stats(x: list[float]) -> str:
    a = np.asarray(x)
    if a.size == 0:
        return "-"
    return f"{a.mean():.3f} ± {a.std(ddof=1) if a.size > 1 else 0.0:.3f} (worst {a.max():.3f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds per case (default 5)")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--sitk", default=",".join(OPTIMIZERS), help=f"SimpleITK optimizers, of {', '.join(OPTIMIZERS)}")
    args = ap.parse_args()
    try:
        sitk = _sitk()
    except ImportError:
        print("SimpleITK is not installed (not an lmaps dependency): pip install SimpleITK", file=sys.stderr)
        sys.exit(2)
    names = [c for c in args.cases.split(",") if c]
    bad = [c for c in names if c not in CASES] + [o for o in args.sitk.split(",") if o not in OPTIMIZERS]
    if bad:
        ap.error(f"unknown case or optimizer: {', '.join(bad)}")
    methods: dict[str, Method] = {"none": no_method, "icp": icp_method}
    methods.update({f"sitk-{o}": sitk_method(o) for o in args.sitk.split(",") if o})
    sitk.ProcessObject.SetGlobalWarningDisplay(False)  # "no valid points" is counted as a failure
    print(f"SimpleITK {sitk.Version.VersionString()}, {sitk.ProcessObject.GetGlobalDefaultNumberOfThreads()} threads")
    setup = RegistrationSetup()
    results: dict[tuple[str, str], list[tuple[float, float, float] | str]] = {}
    t_all = time.perf_counter()
    for name, seed, m, ct, T in cases(setup, names, args.seeds):
        for method, fn in methods.items():
            t0 = time.perf_counter()
            try:
                mm, deg = fn(m, ct, T)
                got: tuple[float, float, float] | str = (mm, deg, time.perf_counter() - t0)
                line = f"{mm:.3f} mm {deg:.3f} deg"
            except RuntimeError as err:
                got = str(err).splitlines()[0][:120]
                line = f"failed: {got}"
            results.setdefault((name, method), []).append(got)
            print(
                f"  {name} seed {seed} {method}: {line} ({time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True
            )
    print()
    print("| case | method | seeds | error mm: mean ± sd (worst) | error deg: mean ± sd (worst) | s / reg | failed |")
    print("|---|---|---:|---|---|---:|---:|")
    for (name, method), rows in results.items():
        ok = [r for r in rows if not isinstance(r, str)]
        sec = f"{np.mean([r[2] for r in ok]):.2f}" if ok else "-"
        print(
            f"| {name} | {method} | {len(rows)} | {stats([r[0] for r in ok])} | {stats([r[1] for r in ok])} | "
            f"{sec} | {len(rows) - len(ok)} |"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak RSS {peak:.0f} MB; {time.perf_counter() - t_all:.0f} s in all")


if __name__ == "__main__":
    main()
