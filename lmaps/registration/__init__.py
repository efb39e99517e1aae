"""Rigid registration of a map to a label volume (issue 19; pure numpy/scipy, no file I/O):
:func:`boundary_points` of each label, then :func:`icp` (point-to-plane, label-aware, robust)
with the uncertainty and the directions the boundaries cannot pin down."""

from lmaps.registration.boundary import BoundaryPoints, boundary_points
from lmaps.registration.icp import AXES, MIN_POINTS, IcpSettings, Registration, icp, map_bias_mm

__all__ = [
    "AXES",
    "MIN_POINTS",
    "BoundaryPoints",
    "IcpSettings",
    "Registration",
    "boundary_points",
    "icp",
    "map_bias_mm",
]
