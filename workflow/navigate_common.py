"""What the navigate steps (replay, serve) and the pipeline's navigation share: the latency
check and the plan with its control settings, built once from the same option fields."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from lmaps.errors import InputError

if TYPE_CHECKING:
    from lmaps.mapping.labels import LabelTable
    from lmaps.mapping.voxel_map import MapSettings
    from lmaps.navigation import ControlSettings, Plan

__all__ = ["PlanOptions", "check_latency_ms", "plan_and_settings"]


class PlanOptions(Protocol):
    """The option fields of a plan and its control (ReplayOptions, ServeOptions)."""

    @property
    def plan(self) -> str: ...
    @property
    def risk(self) -> tuple[str, ...]: ...
    @property
    def working(self) -> tuple[str, ...]: ...
    @property
    def plan_volume(self) -> str | None: ...
    @property
    def plan_in_base_frame(self) -> bool: ...
    @property
    def plan_registration(self) -> Path | None: ...
    @property
    def allow_unpinned(self) -> bool: ...
    @property
    def voxel(self) -> float: ...
    @property
    def grid_margin(self) -> float: ...
    @property
    def safety(self) -> float: ...
    @property
    def warning(self) -> float: ...
    @property
    def latency_ms(self) -> float: ...
    @property
    def dwell(self) -> float: ...
    @property
    def opt(self) -> str: ...
    @property
    def tool_diameter(self) -> float: ...
    @property
    def active_diameter(self) -> float: ...


def check_latency_ms(value: float, flag: str = "--latency-ms") -> None:
    """A latency in ms: a number from 0 to the core's bound (a huge one sweeps without end)."""
    from lmaps.navigation.plan import MAX_LATENCY_S

    if not (np.isfinite(value) and value >= 0):
        raise InputError(f"{flag} must be a number >= 0 ms, got {value}")
    if value > MAX_LATENCY_S * 1e3:
        raise InputError(f"{flag} must be at most {MAX_LATENCY_S * 1e3:g} ms, got {value:g}")


def plan_and_settings(o: PlanOptions) -> tuple[Plan, LabelTable, ControlSettings, MapSettings]:
    """The plan (with its grid's label table), the control settings and the map settings."""
    from lmaps.formats.plan_file import read_plan
    from lmaps.mapping.shapes import ShapeSpec
    from lmaps.mapping.voxel_map import MapSettings
    from lmaps.navigation import ControlSettings

    plan, table = read_plan(
        o.plan,
        voxel_mm=o.voxel,
        margin_mm=o.grid_margin,
        working=o.working,
        risk=o.risk,
        volume=o.plan_volume,
        in_base_frame=o.plan_in_base_frame,
        registration=o.plan_registration,
        allow_unpinned=o.allow_unpinned,
    )
    settings = ControlSettings(o.safety, o.warning, o.latency_ms / 1e3, o.dwell)
    return plan, table, settings, MapSettings.from_level(o.opt, ShapeSpec(o.tool_diameter, o.active_diameter))
