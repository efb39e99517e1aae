"""A rigid registration of a map to a label volume: ``reg.h5`` (format ``registration``, version 1).

Layout (mm, degrees)::

    /   attrs: lmaps_format="registration", lmaps_format_version=1, provenance, summary (JSON:
        what ``lmaps register --json`` prints), length_units="mm", angle_units="deg",
        from_frame (the map's base frame), to_frame (the volume's frame: "LPS" for NRRD)
    /transform      (4, 4) float64: map base frame -> volume frame (x_volume = T x_map)
    /eigenvalues    (6,) float64: of the scaled normal matrix (see lmaps.registration.icp)

:func:`read_registration` reads the 4x4 back (``--init`` accepts the file);
:func:`read_applied_transform` is what commands that *apply* a registration read: it refuses
one whose summary lists unpinned directions unless told to accept it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import check_format, open_h5, read_array, read_attr, stamp_format
from lmaps.formats.provenance import Provenance

KIND, VERSION = "registration", 1


def write_registration(
    path: str | Path,
    transform: NDArray[np.float64],
    eigenvalues: NDArray[np.float64],
    summary: dict[str, Any],
    frames: tuple[str, str],
    provenance: Provenance,
) -> None:
    """Write a registration file atomically."""
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        f.attrs["summary"] = json.dumps(summary)
        f.attrs.update(length_units="mm", angle_units="deg", from_frame=frames[0], to_frame=frames[1])
        f.create_dataset("transform", data=np.asarray(transform, np.float64))
        f.create_dataset("eigenvalues", data=np.asarray(eigenvalues, np.float64))


def read_registration(path: str | Path) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """The 4x4 transform (map base frame -> volume frame) and the summary of a registration file."""
    path = Path(path)
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        transform = read_array(f, "transform", path, "registration", "float", (4, 4), np.float64)
        summary = read_attr(f, "summary", path, "registration file", "json")
    return transform, summary


def read_applied_transform(
    path: str | Path, *, allow_unpinned: bool, flag: str = "--allow-unpinned"
) -> NDArray[np.float64]:
    """The transform of a registration file that a command is about to apply (an export onto a
    CT, a plan carried into the base frame). A registration that lists unpinned directions
    kept them where its start put them: what it says along them is the start's, not the map's,
    so it is refused unless ``allow_unpinned`` (the user's ``flag``) says the start is trusted."""
    transform, summary = read_registration(path)
    unpinned = summary.get("unconstrained") if isinstance(summary, dict) else None
    if not isinstance(unpinned, list):
        raise InputError(f"{path}: the registration's summary has no list of unconstrained directions")
    if unpinned and not allow_unpinned:
        raise InputError(
            f"{path}: the map's boundaries could not pin {', '.join(str(a) for a in unpinned)} (kept where the "
            f"registration started); pass {flag} to apply it anyway"
        )
    return transform
