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
from lmaps.formats._hdf5 import (
    attr_text,
    check_format,
    open_h5,
    read_array,
    read_attr,
    read_provenance,
    stamp_format,
    write_dataset,
)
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
        f.attrs.update(
            model=compliance.model,
            force_frame="tool",
            deflection_frame="tool",
            deflection_model=DEFLECTION_MODEL,
            force_convention=FORCE_CONVENTION,
        )
        write_dataset(f, "matrix_mm_per_n", compliance.matrix_mm_per_n, "mm/N")
        if estimate is None:
            return
        est = estimate
        g = f.create_group("fit")
        ap = est.approaches
        g.attrs.update(
            noise_floor_n=ap.noise_floor_n,
            contact_threshold_n=ap.contact_threshold_n,
            release_threshold_n=ap.release_threshold_n,
            f_max_n=ap.f_max_n,
        )
        write_dataset(g, "std_mm_per_n", est.std_mm_per_n, "mm/N")
        if est.full_matrix_mm_per_n is not None:
            write_dataset(g, "full_matrix_mm_per_n", est.full_matrix_mm_per_n, "mm/N")
        write_dataset(g, "force_n", est.force_n, "N")
        write_dataset(g, "deflection_mm", est.deflection_mm, "mm")
        write_dataset(g, "residual_mm", est.residual_mm, "mm")
        write_dataset(g, "approach", est.approach, "index")
        write_dataset(g, "contact_mm", est.contact_mm, "mm")
        write_dataset(g, "error_before_mm", est.error_before_mm, "mm")
        write_dataset(g, "error_after_mm", est.error_after_mm, "mm")
        if est.error_after_cv_mm is not None:
            write_dataset(g, "error_after_cv_mm", est.error_after_cv_mm, "mm")
        a = g.create_group("approaches")
        write_dataset(a, "start", ap.start, "sample")
        write_dataset(a, "stop", ap.stop, "sample")
        write_dataset(a, "end", ap.end, "sample")
        write_dataset(a, "reached_f_max", ap.reached_f_max, "bool")
        write_dataset(a, "used", est.used_approaches, "bool")
        write_dataset(a, "contact_t_ns", est.contact_t_ns, "ns")


def read_compliance_file(path: str | Path) -> ComplianceFile:
    """Read a compliance file written by :func:`write_compliance`."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        model = read_attr(f, "model", path, "compliance file", "str")
        if model not in ("diagonal", "full"):
            raise FormatError(f"{path}: compliance model {model!r}; expected 'diagonal' or 'full'")
        units = attr_text(f["matrix_mm_per_n"].attrs.get("units", "mm/N")) if "matrix_mm_per_n" in f else "mm/N"
        if units != "mm/N":
            raise FormatError(f"{path}: compliance in {units!r}; lmaps reads compliances in mm/N")
        try:
            comp = Compliance(_arr(f, "matrix_mm_per_n", path, "float", (3, 3)), model)
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
        estimate = _read_fit(f["fit"], comp, path) if "fit" in f else None
        provenance = read_provenance(f, path)
    return ComplianceFile(comp, estimate, provenance)


def read_compliance(path: str | Path) -> Compliance:
    """The compliance model of a compliance file."""
    return read_compliance_file(path).compliance


def _arr(g: Any, name: str, path: Path, kind: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """A dataset of the compliance file, checked (present, kind, shape; floats finite)."""
    dtype = {"float": np.float64, "int": np.int64, "bool": bool}[kind]
    arr = np.asarray(read_array(g, name, path, "compliance file", kind, shape, dtype))
    if kind == "float" and not np.all(np.isfinite(arr)):
        raise FormatError(f"{path}: compliance file {g.name.rstrip('/')}/{name} holds non-finite values")
    return arr


def _read_fit(g: Any, comp: Compliance, path: Path) -> ComplianceEstimate:
    if "approaches" not in g:
        raise FormatError(f"{path}: compliance file /fit has no 'approaches' group")
    a = g["approaches"]
    what = "compliance file"
    start = _arr(a, "start", path, "int", (None,))
    k = start.size
    approaches = Approaches(
        start=start,
        stop=_arr(a, "stop", path, "int", (k,)),
        end=_arr(a, "end", path, "int", (k,)),
        reached_f_max=_arr(a, "reached_f_max", path, "bool", (k,)),
        noise_floor_n=read_attr(g, "noise_floor_n", path, what, "float"),
        contact_threshold_n=read_attr(g, "contact_threshold_n", path, what, "float"),
        release_threshold_n=read_attr(g, "release_threshold_n", path, what, "float"),
        f_max_n=read_attr(g, "f_max_n", path, what, "float"),
    )
    used = _arr(a, "used", path, "bool", (k,))
    force = _arr(g, "force_n", path, "float", (None, 3))
    m = force.shape[0]
    return ComplianceEstimate(
        compliance=comp,
        std_mm_per_n=_arr(g, "std_mm_per_n", path, "float", (3, 3)),
        full_matrix_mm_per_n=(
            _arr(g, "full_matrix_mm_per_n", path, "float", (3, 3)) if "full_matrix_mm_per_n" in g else None
        ),
        force_n=force,
        deflection_mm=_arr(g, "deflection_mm", path, "float", (m, 3)),
        residual_mm=_arr(g, "residual_mm", path, "float", (m, 3)),
        approach=_arr(g, "approach", path, "int", (m,)),
        approaches=approaches,
        used_approaches=used,
        contact_t_ns=_arr(a, "contact_t_ns", path, "int", (k,)),
        contact_mm=_arr(g, "contact_mm", path, "float", (int(used.sum()), 3)),
        error_before_mm=_arr(g, "error_before_mm", path, "float", (m,)),
        error_after_mm=_arr(g, "error_after_mm", path, "float", (m,)),
        error_after_cv_mm=(_arr(g, "error_after_cv_mm", path, "float", (m,)) if "error_after_cv_mm" in g else None),
    )
