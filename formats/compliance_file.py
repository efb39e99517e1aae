"""The compliance file: a tool compliance, with the fit that produced it.

Layout (format ``compliance``, version 1)::

    /                  attrs: lmaps_format="compliance", lmaps_format_version, provenance,
                              model ("diagonal" | "full"), force_frame="tool",
                              deflection_frame="tool", deflection_model, force_convention
    /matrix_mm_per_n   (3, 3) float64, attrs units="mm/N"
    /fit/              (optional) attrs noise_floor_n, contact_threshold_n,
                       release_threshold_n, f_max_n
    /fit/std_mm_per_n, /fit/full_matrix_mm_per_n (optional)       (3, 3)
    /fit/force_n, /fit/deflection_mm, /fit/residual_mm            (M, 3) tool frame
    /fit/approach (M,) int64; /fit/error_before_mm, /fit/error_after_mm (M,) mm;
    /fit/error_after_cv_mm (M,) (optional)
    /fit/approaches/{start, stop, end} (K,) int64 sample indices, reached_f_max (K,) bool,
                    used (K,) bool, contact_t_ns (K,) int64; /fit/contact_mm (K_used, 3) base

The tool frame has its axes parallel to the flange; see docs/calibration.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.calibration.compliance import Compliance, ComplianceEstimate
from lmaps.calibration.contact import Approaches
from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import check_format, open_h5, stamp_format
from lmaps.formats.provenance import Provenance

KIND = "compliance"
VERSION = 1
DEFLECTION_MODEL = "true_tip = commanded_tip + R_flange_in_base @ (C @ F_tool)"
FORCE_CONVENTION = "force exerted on the tool by the environment, sensor axes = flange axes"


@dataclass(frozen=True)
class ComplianceFile:
    """What a compliance file holds."""

    compliance: Compliance
    estimate: ComplianceEstimate | None
    provenance: Provenance


def _text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _ds(g: Any, name: str, data: Any, units: str) -> None:
    arr = np.asarray(data)
    kwargs: dict[str, Any] = {"compression": "gzip", "shuffle": True} if arr.size > 64 else {}
    ds = g.create_dataset(name, data=arr, **kwargs)
    ds.attrs["units"] = units


def write_compliance(
    path: str | Path,
    compliance: Compliance,
    provenance: Provenance,
    estimate: ComplianceEstimate | None = None,
) -> None:
    """Write a compliance file atomically."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs.update(model=compliance.model, force_frame="tool", deflection_frame="tool",
                       deflection_model=DEFLECTION_MODEL, force_convention=FORCE_CONVENTION)
        _ds(f, "matrix_mm_per_n", compliance.matrix_mm_per_n, "mm/N")
        if estimate is None:
            return
        est = estimate
        g = f.create_group("fit")
        ap = est.approaches
        g.attrs.update(noise_floor_n=ap.noise_floor_n, contact_threshold_n=ap.contact_threshold_n,
                       release_threshold_n=ap.release_threshold_n, f_max_n=ap.f_max_n)
        _ds(g, "std_mm_per_n", est.std_mm_per_n, "mm/N")
        if est.full_matrix_mm_per_n is not None:
            _ds(g, "full_matrix_mm_per_n", est.full_matrix_mm_per_n, "mm/N")
        _ds(g, "force_n", est.force_n, "N")
        _ds(g, "deflection_mm", est.deflection_mm, "mm")
        _ds(g, "residual_mm", est.residual_mm, "mm")
        _ds(g, "approach", est.approach, "index")
        _ds(g, "contact_mm", est.contact_mm, "mm")
        _ds(g, "error_before_mm", est.error_before_mm, "mm")
        _ds(g, "error_after_mm", est.error_after_mm, "mm")
        if est.error_after_cv_mm is not None:
            _ds(g, "error_after_cv_mm", est.error_after_cv_mm, "mm")
        a = g.create_group("approaches")
        _ds(a, "start", ap.start, "sample")
        _ds(a, "stop", ap.stop, "sample")
        _ds(a, "end", ap.end, "sample")
        _ds(a, "reached_f_max", ap.reached_f_max, "bool")
        _ds(a, "used", est.used_approaches, "bool")
        _ds(a, "contact_t_ns", est.contact_t_ns, "ns")


def _get(g: Any, name: str, path: Path) -> np.ndarray:
    if name not in g:
        raise FormatError(f"{path}: compliance file has no dataset '{g.name.rstrip('/')}/{name}'")
    try:
        return np.asarray(g[name][()])
    except OSError as err:
        raise FormatError(f"{path}: cannot read {g.name}/{name} ({err})") from err


def read_compliance_file(path: str | Path) -> ComplianceFile:
    """Read a compliance file written by :func:`write_compliance`."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        model = _text(f.attrs.get("model", "full"))
        units = _text(f["matrix_mm_per_n"].attrs.get("units", "mm/N")) if "matrix_mm_per_n" in f else "mm/N"
        if units != "mm/N":
            raise FormatError(f"{path}: compliance in {units!r}; lmaps reads compliances in mm/N")
        try:
            comp = Compliance(_get(f, "matrix_mm_per_n", path).astype(np.float64),
                              model)  # type: ignore[arg-type]
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
        estimate = _read_fit(f["fit"], comp, path) if "fit" in f else None
        provenance = Provenance.from_attrs(f.attrs)
    return ComplianceFile(comp, estimate, provenance)


def read_compliance(path: str | Path) -> Compliance:
    """The compliance model of a compliance file."""
    return read_compliance_file(path).compliance


def _read_fit(g: Any, comp: Compliance, path: Path) -> ComplianceEstimate:
    f64, i64 = np.float64, np.int64
    if "approaches" not in g:
        raise FormatError(f"{path}: compliance file /fit has no 'approaches' group")
    a = g["approaches"]
    try:
        approaches = Approaches(
            start=_get(a, "start", path).astype(i64), stop=_get(a, "stop", path).astype(i64),
            end=_get(a, "end", path).astype(i64),
            reached_f_max=_get(a, "reached_f_max", path).astype(bool),
            noise_floor_n=float(g.attrs["noise_floor_n"]),
            contact_threshold_n=float(g.attrs["contact_threshold_n"]),
            release_threshold_n=float(g.attrs["release_threshold_n"]),
            f_max_n=float(g.attrs["f_max_n"]),
        )
    except KeyError as err:
        raise FormatError(f"{path}: compliance file /fit lacks attribute {err}") from err
    return ComplianceEstimate(
        compliance=comp,
        std_mm_per_n=_get(g, "std_mm_per_n", path).astype(f64),
        full_matrix_mm_per_n=(_get(g, "full_matrix_mm_per_n", path).astype(f64)
                              if "full_matrix_mm_per_n" in g else None),
        force_n=_get(g, "force_n", path).astype(f64),
        deflection_mm=_get(g, "deflection_mm", path).astype(f64),
        residual_mm=_get(g, "residual_mm", path).astype(f64),
        approach=_get(g, "approach", path).astype(i64),
        approaches=approaches,
        used_approaches=_get(a, "used", path).astype(bool),
        contact_t_ns=_get(a, "contact_t_ns", path).astype(i64),
        contact_mm=_get(g, "contact_mm", path).astype(f64),
        error_before_mm=_get(g, "error_before_mm", path).astype(f64),
        error_after_mm=_get(g, "error_after_mm", path).astype(f64),
        error_after_cv_mm=(_get(g, "error_after_cv_mm", path).astype(f64)
                           if "error_after_cv_mm" in g else None),
    )
