"""The removal-law file: a fitted law ``|F| = c rate^p`` (lmaps.mapping.removal), with the
windows it was fitted on.

Layout (format ``removal-law``, version 1)::

    /             attrs: lmaps_format="removal-law", lmaps_format_version, provenance,
                         c_n (N at 1 mm^3/s), p, window_s, floor_n, tare_s, reading,
                         law="|F| = c_n * rate_mm3_s ** p", points, log_rms
    /fit/rate_mm3_s, /fit/force_n   (M,) float64: the windows the fit used (for a plot)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
from lmaps.mapping.removal import LawFit, RemovalLaw

KIND = "removal-law"
VERSION = 1
LAW = "|F| = c_n * rate_mm3_s ** p"


@dataclass(frozen=True)
class RemovalLawFile:
    """What a removal-law file holds."""

    fit: LawFit
    provenance: Provenance


def write_removal_law(path: str | Path, fit: LawFit, provenance: Provenance) -> None:
    """Write a removal-law file atomically."""
    law = fit.law
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs.update(c_n=law.c_n, p=law.p, window_s=law.window_s, floor_n=law.floor_n, tare_s=law.tare_s,
                       reading=law.reading, law=LAW, points=fit.points, log_rms=fit.log_rms)
        g = f.create_group("fit")
        write_dataset(g, "rate_mm3_s", fit.rate_mm3_s, "mm^3/s")
        write_dataset(g, "force_n", fit.force_n, "N")


def read_removal_law(path: str | Path) -> RemovalLawFile:
    """Read a removal-law file written by :func:`write_removal_law`."""
    path = Path(path)
    what = "removal-law file"
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        try:
            law = RemovalLaw(
                read_attr(f, "c_n", path, what, "float"),
                read_attr(f, "p", path, what, "float"),
                read_attr(f, "window_s", path, what, "float"),
                read_attr(f, "floor_n", path, what, "float"),
                read_attr(f, "reading", path, what, "str"),
                read_attr(f, "tare_s", path, what, "float"),
            )
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
        if "fit" not in f:
            raise FormatError(f"{path}: {what} has no group '/fit'")
        rate = read_array(f["fit"], "rate_mm3_s", path, what, "float", (None,), np.float64)
        force = read_array(f["fit"], "force_n", path, what, "float", rate.shape, np.float64)
        fit = LawFit(law, rate, force, read_attr(f, "log_rms", path, what, "float"))
        provenance = read_provenance(f, path)
    return RemovalLawFile(fit, provenance)
