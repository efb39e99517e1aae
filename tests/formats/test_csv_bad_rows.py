"""Issue 12: CSV rows as spreadsheets and loggers write them: a cell too many, a BOM, blank
lines, CRLF; every message names the 1-based file line (the header is line 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lmaps.errors import FormatError, InputError
from lmaps.formats.csv_conventions import CsvConventions
from lmaps.formats.csv_log import read_csv


def _write(tmp_path: Path, text: str, name: str = "f.csv") -> Path:
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8"))
    return path


def test_a_row_with_a_cell_too_many_is_refused_naming_the_line(tmp_path: Path) -> None:
    # a decimal comma in one force cell used to shift the columns (Fy = 5 N, Fz = 3 ... )
    path = _write(tmp_path, "t,fx,fy,fz\n0.0,1.0,2.0,3.0\n0.1,1.0,61,285,3.0\n0.2,1,2,3\n")
    with pytest.raises(FormatError, match=r"f\.csv: line 3 has 5 cells, the header 4 \(a "
                                          r"decimal comma\?"):
        read_csv(path)
    path = _write(tmp_path, "t,fx,fy,fz\n0.0,1.0,2.0,3.0\n0.1,1.0\n")
    with pytest.raises(FormatError, match=r"line 3 has 2 cells, the header 4"):
        read_csv(path)


def test_a_trailing_delimiter_is_no_extra_cell(tmp_path: Path) -> None:
    path = _write(tmp_path, "t,fx,fy,fz\n0.0,1.0,2.0,3.0,\n0.1,1.0,2.5,3.0,\n")
    force, _, _, _ = read_csv(path)
    assert force is not None and force.force[:, 1].tolist() == [2.0, 2.5]


def test_a_utf8_bom_and_crlf_are_read_transparently(tmp_path: Path) -> None:
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbft,fx,fy,fz\r\n0.0,1,2,3\r\n0.1,1,2.5,3\r\n")
    force, _, _, _ = read_csv(path)
    assert force is not None and force.t_ns.tolist() == [0, 100_000_000]
    assert force.force[:, 1].tolist() == [2.0, 2.5]


def test_blank_lines_are_skipped_silently_and_lines_still_counted(tmp_path: Path) -> None:
    path = _write(tmp_path, "t,fx,fy,fz\n0.0,1,2,3\n\n  \n0.1,1,2.5,3\n\n")
    force, _, _, _ = read_csv(path)  # pytest runs with warnings as errors: no UserWarning
    assert force is not None and force.force[:, 1].tolist() == [2.0, 2.5]
    path = _write(tmp_path, "t,fx,fy,fz\n0.0,1,2,3\n\n0.1,1,abc,3\n")
    with pytest.raises(FormatError, match=r"non-numeric cell on line 4, column 'fy': 'abc'"):
        read_csv(path)


@pytest.mark.parametrize(
    ("body", "error", "text"),
    [
        ("0.0,1,2,3\n\nx,1,2,3\n", FormatError, r"time column 't': line 4 has time 'x'"),
        ("0.0,1,2,3\n\n0.1,1,nan,3\n", InputError, r"force: NaN or inf .*first on line 4"),
        ("0.2,1,2,3\n\n0.1,1,2,3\n", InputError, r"go backwards on line 4 .* line 2\)"),
        ("0.0,1,2,3\n\n0.1,1,,3\n", FormatError, r"line 4, column 'fy': empty"),
        ("0.0,1,2,3\n\n1e30,1,2,3\n", InputError, r"line 4 has time '1e30'"),
    ],
)
def test_every_row_message_names_the_file_line(tmp_path: Path, body: str,
                                                error: type[Exception], text: str) -> None:
    path = _write(tmp_path, "t,fx,fy,fz\n" + body)
    with pytest.raises(error, match=text):
        read_csv(path)


def test_pose_messages_name_the_file_line_across_blank_lines(tmp_path: Path) -> None:
    path = _write(tmp_path, "t,x,y,z,qx,qy,qz,qw\n0,1,2,3,0,0,0,1\n\n0.1,1,2,3,0,0,0,2\n")
    with pytest.raises(InputError, match=r"line 4: quaternion"):
        read_csv(path)
    path = _write(tmp_path, "t,x,y,z,rx,ry,rz\n0,1,2,3,0,0,0\n\n0.1,1,2,3,0,0,90\n")
    with pytest.raises(InputError, match=r"line 4: angles"):
        read_csv(path)
    path = _write(tmp_path, "x,y,z,qx,qy,qz,qw\n1,2,3,0,0,0,1\n\n1,2,3,0,0,0,1\n")
    _, pose, _, _ = read_csv(path, conventions=CsvConventions(rate_hz=10.0))
    assert pose is not None and np.allclose(pose.t_ns, [0, 100_000_000])


def test_a_file_that_is_not_utf8_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "latin.csv"
    path.write_bytes(b"t,fx,fy,fz\n0,1,2,3\n0.1,1,2,\xe9\n")
    with pytest.raises(FormatError, match=r"latin\.csv: not UTF-8 text"):
        read_csv(path)
