"""The tool model: where the tip is in the flange frame, and tip positions from flange poses.

Frames (right-handed, millimetres):

* ``base``: the robot base (or tracker) frame in which the pose log is given;
* ``flange``: the frame whose pose the log records (robot flange or tracked marker);
* ``tool``: origin at the tool tip (centre of the spherical miller head), axes parallel to
  the flange axes. Pivot calibration observes only the tip position, never the tool axes,
  so the tool frame is the flange frame translated by the tip offset.

A tip position is ``tip = p + R @ tip_offset`` with ``(p, R)`` the flange pose in base.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import InputError
from lmaps.types import PoseLog


def as_vector3(value: ArrayLike, what: str) -> NDArray[np.float64]:
    """A finite (3,) float64 vector, or an InputError naming ``what``."""
    vec = np.asarray(value, dtype=np.float64)
    if vec.shape != (3,):
        raise InputError(f"{what}: expected 3 numbers (x, y, z), got shape {vec.shape}")
    if not np.all(np.isfinite(vec)):
        raise InputError(f"{what}: non-finite value in {vec.tolist()}")
    return vec


@dataclass(frozen=True, eq=False)
class ToolModel:
    """A calibrated (or blueprint) tool.

    tip_offset_mm : (3,) float64, millimetres, the tip in the ``flange_frame``
    name : a free name for the tool (e.g. "miller-4.5mm")
    flange_frame : the frame the offset is expressed in, i.e. the ``child_frame_id`` of the
        pose logs this tool applies to
    base_frame : the frame the calibration poses were given in
    """

    tip_offset_mm: NDArray[np.float64]
    name: str = "tool"
    flange_frame: str = "flange"
    base_frame: str = "base"

    def __post_init__(self) -> None:
        object.__setattr__(self, "tip_offset_mm", as_vector3(self.tip_offset_mm, "tip offset"))

    @classmethod
    def from_blueprint(
        cls, tip_offset_mm: ArrayLike, *, name: str = "blueprint", flange_frame: str = "flange"
    ) -> ToolModel:
        """A tool from its drawing: the nominal tip offset in the flange frame."""
        return cls(np.asarray(tip_offset_mm, dtype=np.float64), name=name,
                   flange_frame=flange_frame)


def tip_positions(pose_log: PoseLog, tool: ToolModel) -> NDArray[np.float64]:
    """Tip positions in the pose log's base frame.

    pose_log : flange poses (``child_frame_id`` must be the tool's ``flange_frame``)
    returns : (N, 3) float64, millimetres, ``p_i + R_i @ tip_offset``
    """
    if pose_log.child_frame_id and tool.flange_frame and (
        pose_log.child_frame_id != tool.flange_frame
    ):
        raise InputError(
            f"tip positions: the pose log gives frame {pose_log.child_frame_id!r} but tool "
            f"{tool.name!r} is calibrated for {tool.flange_frame!r}; calibrate the tool on "
            "poses of the same frame"
        )
    if pose_log.t_ns.size == 0:
        return np.zeros((0, 3), dtype=np.float64)
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_quat(pose_log.orientation)
    offsets = np.asarray(rot.apply(tool.tip_offset_mm), dtype=np.float64).reshape(-1, 3)
    return pose_log.position + offsets
