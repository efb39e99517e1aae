"""Rigid registration of label boundaries against analytic environments moved by known transforms."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.mapping.grid import Grid
from lmaps.registration import boundary_points, icp

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

EMPTY, BONE, DURA = 1, 2, 3


def layered(grid: Grid, transform: NDArray[np.float64] | None = None, *, flat: bool = False) -> NDArray[np.uint8]:
    """Air over bone over dura with curved interfaces, voxelised exactly at the grid's centres
    after ``transform`` (the environment seen from a frame moved by it: the label at centre p
    is the environment's at T p)."""
    c = grid.all_centres()
    if transform is not None:
        c = c @ transform[:3, :3].T + transform[:3, 3]
    return layered_at(c, flat=flat).reshape(grid.shape)


def layered_at(c: NDArray[np.float64], *, flat: bool = False) -> NDArray[np.uint8]:
    """The layered block's labels at points (N, 3), mm."""
    x, y, z = c[:, 0], c[:, 1], c[:, 2]
    top = 10 + (0.0 if flat else 1.5 * np.sin(x / 4) * np.cos(y / 5))
    dura = 6 + (0.0 if flat else 1.0 * np.cos(x / 6 + y / 7))
    return np.where(z > top, EMPTY, np.where(z > dura, BONE, DURA)).astype(np.uint8)


def rigid(rot_deg: list[float], t_mm: list[float]) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(rot_deg)).as_matrix()
    T[:3, 3] = t_mm
    return T


def errors(got: NDArray[np.float64], want: NDArray[np.float64]) -> tuple[float, float]:
    d = got @ np.linalg.inv(want)
    return float(np.linalg.norm(d[:3, 3])), float(
        np.rad2deg(np.linalg.norm(Rotation.from_matrix(d[:3, :3]).as_rotvec()))
    )


GRID = Grid((0.0, 0.0, 0.0), 0.25, (120, 120, 64))


@pytest.mark.parametrize(
    ("rot", "t"),
    [([1.0, -2.0, 3.0], [0.8, -0.6, 0.4]), ([0.0, 0.0, 0.0], [0.1, 0.05, -0.12]), ([2.0, 1.0, -3.0], [-1.5, 1.2, 0.9])],
)
def test_a_volume_moved_by_a_known_transform_comes_back_within_a_tenth_of_a_voxel(
    rot: list[float], t: list[float]
) -> None:
    truth = rigid(rot, t)
    target = boundary_points(GRID, layered(GRID), (BONE, DURA))
    source = boundary_points(GRID, layered(GRID, truth), (BONE, DURA))
    reg = icp(source, target)
    mm, deg = errors(reg.transform, truth)
    assert mm < 0.1 * GRID.voxel_mm and deg < 0.05
    assert reg.unconstrained == () and np.all(np.isfinite(reg.sd))
    assert reg.rms_mm < 0.5 * GRID.voxel_mm


def test_a_map_on_another_voxel_size() -> None:
    truth = rigid([1.5, 0.5, -2.0], [0.7, 0.9, -0.5])
    ct = Grid((-2.0, -2.0, 0.0), 0.4, (85, 85, 40))  # the "CT": coarser, another origin
    target = boundary_points(ct, layered(ct), (BONE, DURA))
    source = boundary_points(GRID, layered(GRID, truth), (BONE, DURA))
    mm, deg = errors(icp(source, target).transform, truth)
    assert mm < 0.1 * ct.voxel_mm and deg < 0.1


def test_flat_layers_cannot_pin_sliding_or_turning_in_their_plane() -> None:
    truth = rigid([0.0, 0.0, 0.0], [0.0, 0.0, 0.6])
    reg = icp(
        boundary_points(GRID, layered(GRID, truth, flat=True), (BONE, DURA)),
        boundary_points(GRID, layered(GRID, flat=True), (BONE, DURA)),
    )
    assert reg.unconstrained == ("rz", "tx", "ty")
    assert np.all(np.isnan(reg.sd[[2, 3, 4]])) and np.all(np.isfinite(reg.sd[[0, 1, 5]]))
    # a plane on the grid's axes is voxelised at a voxel face: its depth is known to half a voxel
    assert reg.transform[2, 3] == pytest.approx(0.6, abs=0.5 * GRID.voxel_mm)


def _rough(labels: NDArray[np.uint8], seed: int) -> NDArray[np.uint8]:
    """A CT's blur: each voxel beside another label takes that label with probability 1/2."""
    rng = np.random.default_rng(seed)
    out = labels.copy()
    for axis in range(3):
        for shift in (1, -1):
            other = np.roll(labels, shift, axis=axis)
            take = (other != labels) & (out == labels) & (rng.random(labels.shape) < 0.5)
            out[take] = other[take]
    return out


def test_flat_layers_against_a_rough_ct_are_found_unpinned_by_the_probe_not_by_eigenvalues() -> None:
    # a blurred CT's noisy normals pin sliding in the plane by the eigenvalues alone (the
    # probe switched off reports every direction pinned); moved 1 mm and re-paired, nothing
    # pulls the fit back along the plane, while depth and tilt pull hard. What the data
    # cannot see stays where the start put it: the 0.8 / -0.5 mm in-plane shift is not
    # recovered (it cannot be) and the fit does not wander either
    from lmaps.registration import IcpSettings

    truth = rigid([0.0, 0.0, 0.0], [0.8, -0.5, 0.6])
    source = boundary_points(GRID, _rough(layered(GRID, truth, flat=True), 1), (BONE, DURA))
    target = boundary_points(GRID, _rough(layered(GRID, flat=True), 2), (BONE, DURA))
    assert icp(source, target, settings=IcpSettings(probe_mm=0.0)).unconstrained == ()
    reg = icp(source, target)
    assert reg.unconstrained == ("rz", "tx", "ty")
    assert np.all(np.isfinite(reg.sd[[0, 1, 5]])) and np.all(np.isnan(reg.sd[[2, 3, 4]]))
    c = source.points_mm.mean(axis=0)
    moved = reg.transform[:3, :3] @ c + reg.transform[:3, 3] - c
    assert moved[2] == pytest.approx(0.6, abs=GRID.voxel_mm)
    assert np.abs(moved[:2]).max() < 0.1 * GRID.voxel_mm
    assert abs(reg.rotation_vector[2]) < 1e-4  # rad: the pinned eigenvectors mix it in a trace


def test_unknown_is_not_empty_and_the_grid_edge_is_no_boundary() -> None:
    g = Grid((0.0, 0.0, 0.0), 1.0, (14, 1, 1))
    row = np.array([EMPTY] * 4 + [BONE] * 6 + [0] * 4, np.uint8).reshape(14, 1, 1)
    b = boundary_points(g, row, (BONE,))
    # only the bone voxel facing the empty one; the one facing unknown, and the grid's ends, give
    # nothing; the point lies on the face between them (x = 4 mm), the normal out of the bone
    assert b.n == 1 and b.labels.tolist() == [BONE]
    assert b.points_mm[0] == pytest.approx([4.0, 0.5, 0.5], abs=0.1)
    assert b.normals[0] == pytest.approx([-1.0, 0.0, 0.0])


def test_too_few_points_are_refused_with_the_number_needed() -> None:
    g = Grid((0.0, 0.0, 0.0), 1.0, (4, 1, 1))
    few = boundary_points(g, np.array([EMPTY, BONE, BONE, 0], np.uint8).reshape(4, 1, 1), (BONE,))
    with pytest.raises(InputError, match="at least 12"):
        icp(few, boundary_points(GRID, layered(GRID), (BONE,)))
    both = boundary_points(GRID, layered(GRID), (BONE, DURA))
    with pytest.raises(InputError, match="initial transform closer"):
        icp(both, both, init=rigid([0.0, 0.0, 0.0], [0.0, 0.0, 20.0]))


def _noisy_fits(kind: str, cluster_mm: float, trials: int = 30) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(trials, 6) errors (rotation vector, translation at the centroid) and the mean reported
    sd of 3,000 boundary points of the layered volume moved along their normals by noise:
    ``iid`` 0.1 mm per point, or ``patch`` 0.1 mm shared by every point in a 4 mm cube (plus
    0.02 mm per point): residuals coherent over millimetres, as a map's are."""
    from lmaps.registration import IcpSettings
    from lmaps.registration.boundary import BoundaryPoints

    target = boundary_points(GRID, layered(GRID), (BONE, DURA))
    pick = np.random.default_rng(0).choice(target.n, 3000, replace=False)
    p, n, lab = target.points_mm[pick], target.normals[pick], target.labels[pick]
    _, cube = np.unique(np.floor(p / 4.0).astype(np.int64), axis=0, return_inverse=True)
    errs, sds = [], []
    for seed in range(trials):
        rng = np.random.default_rng(seed)
        if kind == "iid":
            off = rng.normal(0, 0.1, p.shape[0])
        else:
            off = rng.normal(0, 0.1, int(cube.max()) + 1)[cube.ravel()] + rng.normal(0, 0.02, p.shape[0])
        src = BoundaryPoints(p + off[:, None] * n, n, lab)
        reg = icp(src, target, settings=IcpSettings(cluster_mm=cluster_mm))
        c = src.points_mm.mean(axis=0)
        R = reg.transform[:3, :3]
        errs.append(np.r_[Rotation.from_matrix(R).as_rotvec(), R @ c + reg.transform[:3, 3] - c])
        sds.append(reg.sd)
    return np.array(errs), np.mean(sds, axis=0)


def test_the_reported_sd_matches_the_spread_of_fits_to_independent_noise() -> None:
    errs, sd = _noisy_fits("iid", 5.0)
    ratio = sd / errs.std(axis=0, ddof=1)
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio  # 30 trials: the spread is known to ~15 %


def test_clusters_see_noise_coherent_over_millimetres_that_a_per_point_covariance_misses() -> None:
    errs, per_point = _noisy_fits("patch", 0.0)
    _, clustered = _noisy_fits("patch", 5.0)
    spread = errs.std(axis=0, ddof=1)  # the same noise and fits: the clusters change only the sd
    assert np.all(per_point / spread < 0.45), per_point / spread  # two to five times too confident
    assert np.all((clustered / spread > 0.45) & (clustered / spread < 1.6)), clustered / spread


def test_the_bias_model_is_the_spread_of_fits_to_surfaces_offset_as_it_assumes() -> None:
    # the map's surfaces moved along their normals as the model says a map's may be: each
    # interface (bone|air, bone|dura) as a whole and each 5 mm cube of it, by offsets uniform
    # within +-b. The model's part of the reported variance (the total's less the noise's) is
    # the spread of the fits; the total is above it (the residuals see the cubes' offsets too)
    from lmaps.registration import IcpSettings
    from lmaps.registration.boundary import BoundaryPoints

    b = 0.3
    target = boundary_points(GRID, layered(GRID), (BONE, DURA))
    assert target.across is not None
    pick = np.random.default_rng(0).choice(target.n, 3000, replace=False)
    p, n, lab, acr = target.points_mm[pick], target.normals[pick], target.labels[pick], target.across[pick]
    assert set(zip(lab.tolist(), acr.tolist(), strict=True)) == {(BONE, EMPTY), (BONE, DURA), (DURA, BONE)}
    iface = np.unique(np.column_stack([np.minimum(lab, acr), np.maximum(lab, acr)]), axis=0, return_inverse=True)[1]
    cube = np.unique(np.column_stack([iface.ravel(), np.floor(p / 5.0).astype(np.int64)]), axis=0,
                     return_inverse=True)[1].ravel()
    sign = np.where(lab <= acr, 1.0, -1.0)  # one offset moves both sides of an interface the same way
    errs, model, total, noise = [], [], [], []
    for seed in range(30):
        rng = np.random.default_rng(seed)
        off = rng.uniform(-b, b, int(iface.max()) + 1)[iface.ravel()] + rng.uniform(-b, b, int(cube.max()) + 1)[cube]
        reg = icp(BoundaryPoints(p + (sign * off)[:, None] * n, n, lab, acr), target,
                  settings=IcpSettings(bias_mm=b, probe_mm=0.0))  # the covariance, not the probe, under test
        c = p.mean(axis=0)
        R = reg.transform[:3, :3]
        errs.append(np.r_[Rotation.from_matrix(R).as_rotvec(), R @ c + reg.transform[:3, 3] - c])
        model.append(np.sqrt(reg.sd**2 - reg.sd_noise**2))
        total.append(reg.sd)
        noise.append(reg.sd_noise)
    spread = np.array(errs).std(axis=0, ddof=1)
    ratio = np.mean(model, axis=0) / spread
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio
    assert np.all(np.mean(total, axis=0) >= 0.9 * spread)
    # the noise's sd alone misses the interfaces' shared offsets, which the fit absorbs as depth
    assert np.mean(noise, axis=0)[5] < 0.3 * spread[5]


def test_a_refit_that_walks_off_along_a_falsely_pinned_direction_is_caught() -> None:
    # sample_data's two recordings, classified and mapped from their logs (no truth), both in
    # the robot's base frame: the Brownian map against the raster's PTM, whose true registration
    # is the identity (tests/registration/data/make_sample_pair.py). The free fit fell into a
    # wrong minimum where two mixed directions seemed pinned; refitted from the start along
    # them, it walked 38 degrees while reporting every axis unconstrained. Probed again where
    # the refit ends, they pin nothing either, and the fit stays at the start
    from pathlib import Path

    from lmaps.registration import AXES
    from lmaps.registration.boundary import BoundaryPoints

    data = np.load(Path(__file__).with_name("data") / "sample_pair.npz")

    def side(name: str) -> BoundaryPoints:
        return BoundaryPoints(data[f"{name}_points"].astype(np.float64), data[f"{name}_normals"].astype(np.float64),
                              data[f"{name}_labels"].astype(np.int64))

    source = side("source")
    reg = icp(source, side("target"))
    c = source.points_mm.mean(axis=0)
    assert np.linalg.norm(reg.transform[:3, :3] @ c + reg.transform[:3, 3] - c) < 0.05
    assert np.rad2deg(np.linalg.norm(reg.rotation_vector)) < 0.05
    assert reg.unconstrained == AXES and np.all(np.isnan(reg.sd))
