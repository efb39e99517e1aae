"""The registration experiment (issue 19, ``lmaps experiment registration``): maps from a
simulated milling registered to a misaligned "CT" of the environment they were milled in.

The setup (:class:`RegistrationSetup`, every choice a field):

- **Environments** on the map's grid (``block_mm``, ``voxel_mm``): air over a ``bone_mm``
  bone layer over dura. ``ridged``: the bone top at z = top + a sin(2 pi x / 15) cos(2 pi y /
  20) + tilt (x - x_mid) mm (a = ``ridge_mm``; ridges along both axes and a tilt, so every
  direction is pinned), the dura top ``bone_mm`` below it; ``flat``: the same without ridges
  and tilt (flat layers cannot pin a sliding or turning in their plane: the registration
  reports those directions as unconstrained). Labels at voxel centres, exactly.
- **The CT**: the environment seen from a frame moved by the seed's misalignment T (map ->
  CT, as ``lmaps register`` estimates): its voxel at centre x holds the environment's label at
  T^-1 x, on a ``ct_voxel_mm`` grid covering the block and ``ct_margin_mm`` around it;
  blurred by one voxel: each voxel with a 6-neighbour of another label takes one such
  neighbour's label with probability ``blur`` (seeded): the segmentation's uncertainty.
- **Misalignment**: a rotation of ``rotation_deg`` about an axis and a translation of
  ``translation_mm`` in a direction, both uniform on the sphere from ``default_rng(seed)``.
- **Milling** (:func:`lmaps.simulation.miller.simulate`): ``raster`` (the paper's raster over
  the box from its top: lines 75 % of the tool radius apart, ``raster_step_mm`` along a line,
  layers ``layer_step_mm`` apart) or ``brownian`` (RMS step ``brownian_step_mm``, seed);
  ``complete`` or ``partial`` (stopped at ``contacts`` contacts); the perfect sensor or a
  misclassification probability ``confusion``. The readings enter a map (Opt 1+2, the paper's
  4.5 / 5.5 mm shapes); its PTM after each fraction of the run's steps is registered.
- **Registration**: :func:`lmaps.registration.icp` of the bone and dura boundary points of
  the PTM (only known voxels count) to those of the CT, from the identity. One map per
  milling, its readings entered share by share (:func:`map_points`); the CT's boundary once
  per seed (:func:`ct_points`).

Metrics of one registration (:data:`ROW_KEYS`): the error E = T_est T^-1 as a translation at
the map points' centroid (mm; the ICP's parameters rotate about it) and a rotation angle
(degrees); the reported standard deviations (translation: the norm of the three; rotation:
the norm, degrees), with the map's bias model (``bias_mm``: :func:`lmaps.registration.map_bias_mm`
of the setup's shapes and voxel) and of the noise alone (``sd_noise_*``); ``covered``: every
axis's error within two reported standard deviations (False when an axis is unconstrained or
the registration failed), ``covered_by_noise`` the same with the noise's alone; ``failed``: why not.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import EMPTY, LabelTable
from lmaps.mapping.shapes import ShapeSpec
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import MapSettings, VoxelMap
from lmaps.registration import boundary_points, icp, map_bias_mm
from lmaps.registration.boundary import BoundaryPoints
from lmaps.simulation.environment import Environment
from lmaps.simulation.experiment import Check, misclassification
from lmaps.simulation.miller import SensorModel, SimulationRun, simulate
from lmaps.simulation.paths import brownian_chunks, raster_path

ENVIRONMENTS = ("ridged", "flat")
PATHS = ("raster", "brownian")
EXPLORATIONS = ("complete", "partial")
ROW_KEYS = (
    "method", "environment", "path", "exploration", "fraction_milled", "misalignment_mm", "misalignment_deg", "seed",
    "error_mm", "error_deg", "sd_mm", "sd_deg", "unconstrained", "covered", "sd_noise_mm", "sd_noise_deg",
    "covered_by_noise", "rms_mm", "steps", "map_points", "failed",
)


@dataclass(frozen=True)
class RegistrationSetup:
    """The experiment's parameters (see the module notes); lengths in mm, angles in degrees."""

    block_mm: tuple[float, float, float] = (30.0, 30.0, 24.0)
    voxel_mm: float = 0.5
    bone_top_mm: float = 14.0
    bone_mm: float = 6.0
    ridge_mm: float = 2.0
    tilt: float = 0.1
    ct_voxel_mm: float = 0.4
    ct_margin_mm: float = 6.0
    blur: float = 0.5
    translation_mm: float = 2.0
    rotation_deg: float = 3.0
    tool_diameter_mm: float = 4.5
    active_diameter_mm: float = 5.5
    subvoxel: int = 4
    raster_step_mm: float = 0.5
    layer_step_mm: float = 1.0
    brownian_step_mm: float = 1.0
    brownian_max_steps: int = 400_000
    contacts: int = 200
    dt_s: float = 0.05
    confusion: float = 0.0
    fractions: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0)

    def __post_init__(self) -> None:
        for name in ("voxel_mm", "ct_voxel_mm", "bone_mm", "raster_step_mm", "layer_step_mm", "brownian_step_mm",
                     "dt_s"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number, got {v}")
        for name in ("translation_mm", "rotation_deg", "ridge_mm", "ct_margin_mm"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a number >= 0, got {v}")
        if not 0 <= self.blur <= 1:
            raise InputError(f"blur must be a probability in [0, 1], got {self.blur}")
        if not self.fractions or any(not (0 < f <= 1) for f in self.fractions):
            raise InputError(f"fractions must lie in (0, 1], got {list(self.fractions)}")
        misclassification(4, self.confusion)  # validates it
        ShapeSpec(self.tool_diameter_mm, self.active_diameter_mm, self.subvoxel)

    @property
    def shapes(self) -> ShapeSpec:
        return ShapeSpec(self.tool_diameter_mm, self.active_diameter_mm, self.subvoxel)

    @property
    def grid(self) -> Grid:
        return Grid((0.0, 0.0, 0.0), self.voxel_mm, tuple(round(s / self.voxel_mm) for s in self.block_mm))  # type: ignore[arg-type]

    def labels_at(self, kind: str, points: NDArray[np.float64]) -> NDArray[np.uint8]:
        """The environment's label codes at ``points`` (N, 3), mm."""
        if kind not in ENVIRONMENTS:
            raise InputError(f"unknown environment {kind!r}; use one of {', '.join(ENVIRONMENTS)}")
        table = LabelTable.default()
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        top = np.full(x.shape, self.bone_top_mm)
        if kind == "ridged":
            top = (top + self.ridge_mm * np.sin(2 * np.pi * x / 15.0) * np.cos(2 * np.pi * y / 20.0)
                   + self.tilt * (x - self.block_mm[0] / 2))
        out = np.where(z > top, EMPTY, np.where(z > top - self.bone_mm, table.code("bone"), table.code("dura")))
        return out.astype(np.uint8)

    def environment(self, kind: str) -> Environment:
        g = self.grid
        return Environment(g, LabelTable.default(), self.labels_at(kind, g.all_centres()).reshape(g.shape))

    def misalignment(self, seed: int) -> NDArray[np.float64]:
        """(4, 4) the seed's rigid map -> CT transform."""
        rng = np.random.default_rng(seed)
        axis, direction = rng.normal(size=3), rng.normal(size=3)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(np.radians(self.rotation_deg) * axis / np.linalg.norm(axis)).as_matrix()
        T[:3, 3] = self.translation_mm * direction / np.linalg.norm(direction)
        return T

    def ct(self, kind: str, transform: NDArray[np.float64], seed: int) -> tuple[Grid, NDArray[np.uint8]]:
        """The CT's grid and labels: the environment through ``transform``, blurred."""
        m = self.ct_margin_mm
        g = Grid.from_bounds(np.full(3, -m), np.asarray(self.block_mm) + m, self.ct_voxel_mm)
        inv = np.linalg.inv(transform)
        c = g.all_centres() @ inv[:3, :3].T + inv[:3, 3]
        lab = self.labels_at(kind, c).reshape(g.shape)
        return g, _blur(lab, self.blur, np.random.default_rng([seed, 2]))

    def run(self, kind: str, path: str, exploration: str, seed: int) -> SimulationRun:
        """The simulated milling of one case."""
        if path not in PATHS:
            raise InputError(f"unknown path {path!r}; use one of {', '.join(PATHS)}")
        if exploration not in EXPLORATIONS:
            raise InputError(f"unknown exploration {exploration!r}; use one of {', '.join(EXPLORATIONS)}")
        env = self.environment(kind)
        lo, hi = (0.0, 0.0, 0.0), self.block_mm
        r = self.tool_diameter_mm / 2
        way = (
            raster_path(lo, hi, line_offset_mm=0.75 * r, step_mm=self.raster_step_mm, layer_step_mm=self.layer_step_mm)
            if path == "raster" else brownian_chunks(lo, hi, step_mm=self.brownian_step_mm, seed=seed)
        )
        sensor = SensorModel(confusion=misclassification(len(env.labels), self.confusion), seed=seed)
        return simulate(env, way, shapes=self.shapes, sensor=sensor, exploration=exploration,
                        contacts=self.contacts, dt_s=self.dt_s, max_steps=self.brownian_max_steps)

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _blur(lab: NDArray[np.uint8], p: float, rng: np.random.Generator) -> NDArray[np.uint8]:
    """Each voxel with a 6-neighbour of another label takes one such label with probability p."""
    out = lab.copy()
    if p == 0:
        return out
    order = rng.permutation(6)
    for k in order:
        axis, step = divmod(int(k), 2)
        other = np.roll(lab, 1 if step else -1, axis=axis)
        edge = np.zeros(lab.shape, dtype=bool)
        sl = [slice(None)] * 3
        sl[axis] = slice(1, None) if step else slice(None, -1)  # no wrap-around across the grid's faces
        edge[tuple(sl)] = True
        take = edge & (other != lab) & (out == lab) & (rng.random(lab.shape) < p)
        out[take] = other[take]
    return out


_CODES = (LabelTable.default().code("bone"), LabelTable.default().code("dura"))


def ct_points(ct: tuple[Grid, NDArray[np.uint8]]) -> BoundaryPoints:
    """The bone and dura boundary points of a CT (what every share of the path registers to)."""
    return boundary_points(ct[0], ct[1], _CODES)


def map_points(
    setup: RegistrationSetup, run: SimulationRun, fractions: Sequence[float] | None = None
) -> list[tuple[float, int, BoundaryPoints]]:
    """(fraction, steps, boundary points of the PTM) after each share of ``run``'s steps
    (``fractions`` ascending, default the setup's): one map, its readings entered share by
    share (the same map as entering the first steps at once)."""
    g = setup.grid
    m = VoxelMap(g, LabelTable.default(), MapSettings.from_level("opt1+2", setup.shapes))
    out: list[tuple[float, int, BoundaryPoints]] = []
    done = 0
    for f in sorted(setup.fractions if fractions is None else fractions):
        k = max(1, round(f * run.steps))
        if k > done:
            sl = slice(done, k)
            m.insert_batch(run.readings[sl], run.times[sl], run.map_positions[sl], run.directions[sl])
            done = k
        ptm = project(m.histories(), "ptm").reshape(g.shape)
        out.append((float(f), k, boundary_points(g, ptm, _CODES)))
    return out


def register_points(
    source: BoundaryPoints, target: BoundaryPoints, transform: NDArray[np.float64], bias_mm: float = 0.0
) -> dict[str, object]:
    """Register a map's boundary points to the CT's and score it against the CT's true
    misalignment ``transform`` (the metrics of one row); ``bias_mm`` the bias model's."""
    from lmaps.registration.icp import AXES, IcpSettings

    nan = float("nan")
    try:
        reg = icp(source, target, settings=IcpSettings(bias_mm=bias_mm))
    except InputError as err:
        return {"map_points": source.n, "error_mm": nan, "error_deg": nan, "sd_mm": nan, "sd_deg": nan,
                "unconstrained": "", "covered": False, "sd_noise_mm": nan, "sd_noise_deg": nan,
                "covered_by_noise": False, "rms_mm": nan, "failed": str(err)}
    E = reg.transform @ np.linalg.inv(transform)
    centre = source.points_mm.mean(axis=0)
    e_t = E[:3, :3] @ centre + E[:3, 3] - centre
    e_r = Rotation.from_matrix(E[:3, :3]).as_rotvec()
    error = np.r_[e_r, e_t]

    def covers(sd: NDArray[np.float64]) -> bool:
        return bool(np.all(np.isfinite(sd)) and np.all(np.abs(error) <= 2 * sd))

    sd, noise = reg.sd, reg.sd_noise
    return {
        "map_points": source.n,
        "error_mm": float(np.linalg.norm(e_t)),
        "error_deg": float(np.degrees(np.linalg.norm(e_r))),
        "sd_mm": float(np.linalg.norm(sd[3:])),
        "sd_deg": float(np.degrees(np.linalg.norm(sd[:3]))),
        "unconstrained": ",".join(a for a in AXES if a in reg.unconstrained),
        "covered": covers(sd),
        "sd_noise_mm": float(np.linalg.norm(noise[3:])),
        "sd_noise_deg": float(np.degrees(np.linalg.norm(noise[:3]))),
        "covered_by_noise": covers(noise),
        "rms_mm": reg.rms_mm,
        "failed": "",
    }


def run_experiment(
    setup: RegistrationSetup,
    seeds: int,
    *,
    environments: Sequence[str] = ENVIRONMENTS,
    paths: Sequence[str] = PATHS,
    explorations: Sequence[str] = EXPLORATIONS,
    on_row: Callable[[dict[str, object]], None] | None = None,
) -> list[dict[str, object]]:
    """Rows (:data:`ROW_KEYS`) for every environment, path, exploration, seed and fraction. A
    raster milling is the same for every seed (only the CT's misalignment changes): simulated,
    and its map made, once per environment and exploration."""
    rows: list[dict[str, object]] = []
    for kind in environments:
        for path in paths:
            for exploration in explorations:
                points: list[tuple[float, int, BoundaryPoints]] | None = None
                for seed in range(seeds):
                    if points is None or path != "raster" or setup.confusion > 0:
                        points = map_points(setup, setup.run(kind, path, exploration, seed))
                    T = setup.misalignment(seed)
                    target = ct_points(setup.ct(kind, T, seed))
                    for f, k, source in points:
                        got = register_points(source, target, T, map_bias_mm(setup.shapes, setup.voxel_mm))
                        row = {"method": "icp", "environment": kind, "path": path, "exploration": exploration,
                               "fraction_milled": f, "misalignment_mm": setup.translation_mm,
                               "misalignment_deg": setup.rotation_deg, "seed": seed, "steps": k, **got}
                        row = {key: row[key] for key in ROW_KEYS}
                        rows.append(row)
                        if on_row is not None:
                            on_row(row)
    return rows


def summarise(rows: Sequence[dict[str, object]]) -> list[dict[str, object]]:
    """Per environment x path x exploration x fraction: registrations, failures, mean / sd /
    max of the errors over the seeds that registered, the share covered by the reported
    uncertainty, and the unconstrained axes seen."""
    keys: list[tuple[str, str, str, float]] = []
    for r in rows:
        k = (str(r["environment"]), str(r["path"]), str(r["exploration"]), float(str(r["fraction_milled"])))
        if k not in keys:
            keys.append(k)
    out: list[dict[str, object]] = []
    for k in keys:
        group = [r for r in rows if (r["environment"], r["path"], r["exploration"], r["fraction_milled"]) == k]
        ok = [r for r in group if not r["failed"]]
        row: dict[str, object] = {"environment": k[0], "path": k[1], "exploration": k[2], "fraction_milled": k[3],
                                  "seeds": len(group), "failed": len(group) - len(ok)}
        for name in ("error_mm", "error_deg", "sd_mm", "sd_deg", "sd_noise_mm", "sd_noise_deg", "map_points"):
            x = np.array([float(str(r[name])) for r in ok])
            row[name] = float(x.mean()) if x.size else float("nan")
            row[f"{name}_sd"] = float(x.std(ddof=1)) if x.size > 1 else 0.0
            row[f"{name}_max"] = float(x.max()) if x.size else float("nan")
        row["covered_pct"] = 100.0 * sum(bool(r["covered"]) for r in ok) / len(ok) if ok else 0.0
        row["covered_by_noise_pct"] = 100.0 * sum(bool(r["covered_by_noise"]) for r in ok) / len(ok) if ok else 0.0
        row["unconstrained"] = ";".join(sorted({str(r["unconstrained"]) for r in ok if r["unconstrained"]}))
        out.append(row)
    return out


def check_targets(summary: Sequence[dict[str, object]], setup: RegistrationSetup) -> list[Check]:
    """Issue 19: for a 2 mm / 3 degree misalignment, the ridged environment's raster milling
    registered within 0.5 mm and 0.5 degrees once half of the path is milled (the mean and the
    worst seed over the seeds, complete exploration); and the reported uncertainty covering
    the real error in most (over half of the) runs there."""
    out: list[Check] = []
    r = next((s for s in summary if (s["environment"], s["path"], s["exploration"], s["fraction_milled"])
              == ("ridged", "raster", "complete", 0.5)), None)
    if r is None:
        return out
    mis = f"{setup.translation_mm:g} mm / {setup.rotation_deg:g} deg"
    mm, deg = float(str(r["error_mm"])), float(str(r["error_deg"]))
    mm_max, deg_max = float(str(r["error_mm_max"])), float(str(r["error_deg_max"]))
    out.append(Check(
        f"{mis}, ridged, raster at 50 %: within 0.5 mm and 0.5 deg (mean over the seeds)",
        bool(r["failed"] == 0 and mm <= 0.5 and deg <= 0.5),
        f"{mm:.3f} mm, {deg:.3f} deg (worst seed {mm_max:.3f} mm, {deg_max:.3f} deg; {r['failed']} failed)"))
    out.append(Check(
        f"{mis}, ridged, raster at 50 %: the reported uncertainty covers the error in most runs",
        float(str(r["covered_pct"])) > 50.0,
        f"{float(str(r['covered_pct'])):.0f} % of {r['seeds']} runs within 2 sd on every axis "
        f"(reported sd {float(str(r['sd_mm'])):.3f} mm, {float(str(r['sd_deg'])):.3f} deg; the noise's alone "
        f"{float(str(r['sd_noise_mm'])):.3f} mm, {float(str(r['sd_noise_deg'])):.3f} deg, covering "
        f"{float(str(r['covered_by_noise_pct'])):.0f} %)"))
    return out
