"""The removal-law file: what is written reads back; a damaged or foreign file is refused in
one FormatError naming it."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from lmaps.errors import FormatError
from lmaps.formats.provenance import Provenance
from lmaps.formats.removal_file import read_removal_law, write_removal_law
from lmaps.mapping.removal import fit_law


def _written(path: Path) -> None:
    rate = np.geomspace(1.0, 500.0, 40)
    write_removal_law(path, fit_law(rate, 2.5 * rate**0.4, 0.05, 0.8, "bone", 0.25),
                      Provenance.capture({"window_s": 0.05}, command_line="lmaps removal fit ..."))


def test_a_law_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "law.h5"
    _written(path)
    f = read_removal_law(path)
    law = f.fit.law
    assert (law.window_s, law.floor_n, law.reading, law.tare_s) == (0.05, 0.8, "bone", 0.25)
    assert law.c_n == pytest.approx(2.5) and law.p == pytest.approx(0.4)
    assert f.fit.points == 40 and f.provenance.command_line == "lmaps removal fit ..."
    np.testing.assert_allclose(f.fit.force_n, 2.5 * f.fit.rate_mm3_s**0.4)
    with h5py.File(path) as h:  # the units are in the file, for anyone reading it without lmaps
        assert h["fit/rate_mm3_s"].attrs["units"] == "mm^3/s" and h.attrs["law"] == "|F| = c_n * rate_mm3_s ** p"


def test_damaged_and_foreign_files_are_refused(tmp_path: Path) -> None:
    good = tmp_path / "law.h5"
    _written(good)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(good.read_bytes()[:3000])
    with pytest.raises(FormatError, match=r"cut\.h5"):
        read_removal_law(cut)
    with h5py.File(good, "a") as h:
        h.attrs["p"] = -1.0
    with pytest.raises(FormatError, match=r"law\.h5: removal law: p must be a positive number"):
        read_removal_law(good)
    with h5py.File(good, "a") as h:
        h.attrs["p"] = 0.4
        del h["fit/force_n"]
    with pytest.raises(FormatError, match="force_n"):
        read_removal_law(good)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as h:
        h.attrs["lmaps_format"] = "tool"
        h.attrs["lmaps_format_version"] = 1
    with pytest.raises(FormatError, match=r"other\.h5"):
        read_removal_law(other)
