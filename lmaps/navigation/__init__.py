"""Navigation from the map: tool power control and region skipping (pure core, no file I/O).

- :class:`Plan`, :class:`Tool`, :class:`ControlSettings`: what control is given;
- :meth:`ControlField.build` once per map update (distance fields of the risk, outside and
  unknown voxels), then :meth:`ControlField.decide` for many poses at once, and :func:`hold`
  for the hysteresis;
- :func:`skippable_segments`: the milling path's segments the map knows as empty.
"""

from lmaps.navigation.control import ControlField, Decisions, HoldState, PowerState, Reason, classify, hold
from lmaps.navigation.plan import ControlSettings, Plan, Tool
from lmaps.navigation.skipping import SkipPlan, skippable_segments

__all__ = [
    "ControlField",
    "ControlSettings",
    "Decisions",
    "HoldState",
    "Plan",
    "PowerState",
    "Reason",
    "SkipPlan",
    "Tool",
    "classify",
    "hold",
    "skippable_segments",
]
