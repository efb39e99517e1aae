"""The tool file: a calibrated tool model, with the pivot calibration that produced it.

Layout (format ``tool``, version 1)::

    /                     attrs: lmaps_format="tool", lmaps_format_version, provenance,
                                 name, flange_frame, base_frame, tool_frame="tool",
                                 tool_frame_definition
    /tip_offset_mm        (3,) float64, attrs units="mm", frame=<flange_frame>
    /pivot/               (optional) the calibration; attrs rms_mm, sigma_mm, threshold_mm,
                          span_deg, second_axis_deg, poses_used, poses_total
    /pivot/pivot_mm       (3,) base frame
    /pivot/residuals_mm   (N, 3) base frame, one row per pose of the calibration log
    /pivot/used           (N,) bool (False: rejected outlier)
    /pivot/covariance_mm2 (6, 6) of [tip offset; pivot]
    /pivot/bootstrap_std_mm (6,) (optional)
    /pivot/blueprint_mm   (3,) (optional), attrs improvement_mm, blueprint_rms_mm

Readers need only ``/tip_offset_mm`` and the frame attributes to turn flange poses into tip
positions (:func:`lmaps.calibration.tool.tip_positions`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.calibration.pivot import BlueprintComparison, PivotCalibration, RotationSpread
from lmaps.calibration.tool import ToolModel
from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import (
    check_format,
    open_h5,
    read_array,
    read_attr,
    read_provenance,
    stamp_format,
    write_dataset,
)
from lmaps.formats.provenance import Provenance

KIND = "tool"
VERSION = 1
TOOL_FRAME_DEFINITION = "origin at the tool tip, axes parallel to the flange frame"


@dataclass(frozen=True)
class ToolFile:
    """What a tool file holds."""

    tool: ToolModel
    calibration: PivotCalibration | None
    provenance: Provenance


def write_tool(
    path: str | Path,
    tool: ToolModel,
    provenance: Provenance,
    calibration: PivotCalibration | None = None,
) -> None:
    """Write a tool file atomically."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs.update(
            name=tool.name,
            flange_frame=tool.flange_frame,
            base_frame=tool.base_frame,
            tool_frame="tool",
            tool_frame_definition=TOOL_FRAME_DEFINITION,
        )
        write_dataset(f, "tip_offset_mm", tool.tip_offset_mm, "mm", frame=tool.flange_frame)
        if calibration is None:
            return
        cal = calibration
        g = f.create_group("pivot")
        g.attrs.update(
            rms_mm=cal.rms_mm,
            sigma_mm=cal.sigma_mm,
            threshold_mm=cal.threshold_mm,
            span_deg=cal.spread.span_deg,
            second_axis_deg=cal.spread.second_axis_deg,
            poses_used=cal.poses_used,
            poses_total=int(cal.used.size),
            flange_frame=cal.flange_frame,
            base_frame=cal.base_frame,
        )
        write_dataset(g, "tip_offset_mm", cal.tip_offset_mm, "mm", frame=cal.flange_frame)
        write_dataset(g, "pivot_mm", cal.pivot_mm, "mm", frame=cal.base_frame)
        write_dataset(g, "residuals_mm", cal.residuals_mm, "mm", frame=cal.base_frame)
        write_dataset(g, "used", cal.used, "bool")
        write_dataset(g, "covariance_mm2", cal.covariance_mm2, "mm^2")
        write_dataset(g, "main_axis", cal.spread.main_axis, "unit vector", frame=cal.flange_frame)
        if cal.bootstrap_std_mm is not None:
            write_dataset(g, "bootstrap_std_mm", cal.bootstrap_std_mm, "mm")
        if cal.blueprint is not None:
            write_dataset(
                g,
                "blueprint_mm",
                cal.blueprint.blueprint_mm,
                "mm",
                frame=cal.flange_frame,
                improvement_mm=cal.blueprint.improvement_mm,
                blueprint_rms_mm=cal.blueprint.blueprint_rms_mm,
            )


def _attr(obj: Any, name: str, path: Path) -> float:
    """A float attribute of an HDF5 group or dataset; FormatError naming the file if absent."""
    if name not in obj.attrs:
        raise FormatError(
            f"{path}: tool file {obj.name} lacks attribute '{name}'; the file is damaged or "
            "was not written by lmaps: calibrate the tool again"
        )
    try:
        return float(obj.attrs[name])
    except (TypeError, ValueError) as err:
        raise FormatError(
            f"{path}: tool file {obj.name} attribute '{name}' is not a number ({obj.attrs[name]!r})"
        ) from err


def read_tool_file(path: str | Path) -> ToolFile:
    """Read a tool file written by :func:`write_tool`."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        try:
            tool = ToolModel(
                _vec(f, "tip_offset_mm", path, (3,)),
                name=read_attr(f, "name", path, "tool file", "str", "tool"),
                flange_frame=read_attr(f, "flange_frame", path, "tool file", "str", "flange"),
                base_frame=read_attr(f, "base_frame", path, "tool file", "str", "base"),
            )
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
        calibration = _read_pivot(f["pivot"], path) if "pivot" in f else None
        provenance = read_provenance(f, path)
    return ToolFile(tool, calibration, provenance)


def read_tool(path: str | Path) -> ToolModel:
    """The tool model of a tool file."""
    return read_tool_file(path).tool


def _vec(g: Any, name: str, path: Path, shape: tuple[int | None, ...]) -> np.ndarray:
    """A float dataset of the tool file, checked (present, numeric, ``shape``, finite)."""
    arr = np.asarray(read_array(g, name, path, "tool file", "float", shape, np.float64))
    if not np.all(np.isfinite(arr)):
        raise FormatError(f"{path}: tool file {g.name.rstrip('/')}/{name} holds non-finite values")
    return arr


def _read_pivot(g: Any, path: Path) -> PivotCalibration:
    residuals = _vec(g, "residuals_mm", path, (None, 3))
    blueprint = None
    if "blueprint_mm" in g:
        b = _vec(g, "blueprint_mm", path, (3,))
        t = _vec(g, "tip_offset_mm", path, (3,))
        bp = g["blueprint_mm"]
        blueprint = BlueprintComparison(
            blueprint_mm=b,
            correction_mm=t - b,
            improvement_mm=_attr(bp, "improvement_mm", path),
            blueprint_rms_mm=_attr(bp, "blueprint_rms_mm", path),
        )
    return PivotCalibration(
        tip_offset_mm=_vec(g, "tip_offset_mm", path, (3,)),
        pivot_mm=_vec(g, "pivot_mm", path, (3,)),
        residuals_mm=residuals,
        used=read_array(g, "used", path, "tool file", "bool", (residuals.shape[0],), bool),
        covariance_mm2=_vec(g, "covariance_mm2", path, (6, 6)),
        bootstrap_std_mm=(
            _vec(g, "bootstrap_std_mm", path, (6,)) if "bootstrap_std_mm" in g else None
        ),
        sigma_mm=_attr(g, "sigma_mm", path),
        threshold_mm=_attr(g, "threshold_mm", path),
        spread=RotationSpread(
            _attr(g, "span_deg", path),
            _attr(g, "second_axis_deg", path),
            _vec(g, "main_axis", path, (3,)),
        ),
        blueprint=blueprint,
        flange_frame=read_attr(g, "flange_frame", path, "tool file", "str", "flange"),
        base_frame=read_attr(g, "base_frame", path, "tool file", "str", "base"),
    )
