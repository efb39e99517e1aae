"""The manifest's ``[navigation]`` table: power control replayed on every milling recording.

::

    [navigation]
    plan = "plan.seg.nrrd"            # or an lmaps volume / truth file, or "box:X0,Y0,Z0,X1,Y1,Z1" (mm)
    risk = ["dura"]                   # labels the tool must not reach
    working = ["bone"]                # labels of a plan volume that form the working volume
    safety = 2.0                      # mm: OFF within it
    warning = 3.0                     # mm: REDUCED within it
    latency_ms = 20.0
    outside_off = true                # poses beyond the plan's grid: OFF (false: refuse the replay)
    plan_in_base_frame = false        # an NRRD plan's coordinates are the base frame (unregistered)

With a plan (here or ``lmaps pipeline --plan``), the pipeline runs ``lmaps navigate replay``
on each milling recording after its map and the report gains a navigation section. The
values are checked by the replay step itself (one line naming the recording if they are bad).

``outside_off`` is true by default here, unlike ``lmaps navigate replay``'s ``--outside-off``:
a recording starts with the tool's approach from afar, beyond any plan's grid, and a pipeline
over a folder should not need a manifest to say so. OFF outside the plan is Navigated
Control's own rule; the decisions file counts those poses (``poses_off_grid``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lmaps.errors import FormatError, InputError

__all__ = ["NAVIGATION_KEYS", "NavigationSpec", "parse_navigation"]

NAVIGATION_KEYS = {"plan", "risk", "working", "safety", "warning", "latency_ms", "outside_off", "plan_in_base_frame"}


@dataclass(frozen=True)
class NavigationSpec:
    """What the pipeline's navigation replay needs; ``plan`` a path (absolute) or a ``box:``."""

    plan: str
    risk: tuple[str, ...] = ("dura",)
    working: tuple[str, ...] = ("bone",)
    safety: float = 2.0
    warning: float = 3.0
    latency_ms: float = 20.0
    outside_off: bool = True
    plan_in_base_frame: bool = False


def resolve_plan(plan: str, base: Path, where: str) -> str:
    """A plan given on the command line or in a manifest: ``box:...`` as is, a path made
    absolute against ``base`` and required to exist."""
    if plan.startswith("box:"):
        return plan
    p = Path(plan)
    p = p if p.is_absolute() else base / p
    if p.is_dir():  # "does not exist" misled about a folder given as the plan
        raise FormatError(
            f"{where}: {p} is a folder, not a plan file (a volume file, a .nrrd or box:X0,Y0,Z0,X1,Y1,Z1)"
        )
    if not p.is_file():
        raise FormatError(f"{where}: {p} does not exist (a plan is a volume file, a .nrrd or box:X0,Y0,Z0,X1,Y1,Z1)")
    return str(p)


def _labels(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise InputError(f'{where}: expected a list of label names, e.g. ["dura"], got {value!r}')
    return tuple(value)


def _number(value: Any, where: str, most: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise InputError(f"{where}: expected a number >= 0, got {value!r}")
    if value > most:
        raise InputError(f"{where}: expected at most {most:g}, got {value!r}")
    return float(value)


def _most(key: str) -> float:
    """The largest value of a number key: the latency is bounded by the control core (a huge
    one sweeps without end); the margins are checked against the plan later."""
    if key != "latency_ms":
        return math.inf
    from lmaps.navigation.plan import MAX_LATENCY_S

    return MAX_LATENCY_S * 1e3


def _flag(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"{where}: expected true or false, got {value!r}")
    return value


def parse_navigation(table: Any, base: Path, where: str) -> NavigationSpec:
    """The ``[navigation]`` table of the manifest at ``where`` (paths relative to ``base``)."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: [navigation] must be a table")
    unknown = sorted(set(table) - NAVIGATION_KEYS)
    if unknown:
        raise InputError(
            f"{where}: [navigation]: unknown key {unknown[0]!r}; expected one of {sorted(NAVIGATION_KEYS)}"
        )
    if "plan" not in table:
        raise InputError(f"{where}: [navigation] needs a plan (a volume file, a .nrrd or box:X0,Y0,Z0,X1,Y1,Z1)")
    if not isinstance(table["plan"], str) or not table["plan"]:
        raise InputError(f"{where}: navigation.plan: expected a path or box:... (a string), got {table['plan']!r}")
    values: dict[str, Any] = {"plan": resolve_plan(table["plan"], base, f"{where}: navigation.plan")}
    for key in ("risk", "working"):
        if key in table:
            values[key] = _labels(table[key], f"{where}: navigation.{key}")
    for key in ("safety", "warning", "latency_ms"):
        if key in table:
            values[key] = _number(table[key], f"{where}: navigation.{key}", _most(key))
    # Checked here as well as by the control settings, so that the line names the manifest.
    safety, warning = values.get("safety", NavigationSpec.safety), values.get("warning", NavigationSpec.warning)
    if warning < safety:
        raise InputError(
            f"{where}: navigation.warning ({warning:g} mm) must not be smaller than navigation.safety ({safety:g} mm)"
        )
    for key in ("outside_off", "plan_in_base_frame"):
        if key in table:
            values[key] = _flag(table[key], f"{where}: navigation.{key}")
    return NavigationSpec(**values)
