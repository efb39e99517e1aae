"""CSV logs read a block of lines at a time are the logs read at once.

Vendor CSV logs are the long recordings users bring (an hour of 1 kHz force is 200 MB of
text). ``stream_csv`` reads them in blocks of ``BLOCK_BYTES`` and writes each block into the
session's columns; here blocks as small as one line are compared with one block holding the
whole file (the reader as it was: every check over all rows at once): the session's datasets
byte for byte, the sources and warnings, and every refusal's text (line numbers and counts
of the whole file) when the problem lies beyond the first block.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmaps.errors import FormatError, InputError
from lmaps.formats import csv_lines
from lmaps.formats.csv_conventions import CsvConventions, CsvFile
from lmaps.formats.csv_log import read_csv
from lmaps.formats.ingest import IngestOptions, ingest, ingest_to
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import read_session, write_session
from tests.longrec.common import assert_same_datasets, chunk_count

pytestmark = pytest.mark.slow

PROV = Provenance(command_line="lmaps ingest (test)", parameters={"a": 1}, inputs=())
HEADER = "t,fx,fy,fz,tx,ty,tz,x,y,z,qx,qy,qz,qw"
WHOLE = 1 << 30  # one block holds the file


def rows(n: int = 600, seed: int = 0) -> list[str]:
    """Lines of a force + pose log at ~1 kHz: 3-decimal seconds, 4-decimal values."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.integers(1, 3, n)) * 0.001
    f = rng.normal(size=(n, 6)).round(4)
    p = (rng.normal(size=(n, 3)) * 10).round(3)
    q = rng.normal(size=(n, 4))
    q = (q / np.linalg.norm(q, axis=1, keepdims=True)).round(6)
    return [",".join([f"{t[i]:.3f}", *map(str, f[i]), *map(str, p[i]), *map(str, q[i])]) for i in range(n)]


def write(path: Path, lines: list[str], header: str = HEADER, newline: str = "\n") -> Path:
    path.write_text(header + newline + newline.join(lines) + newline)
    return path


def messy(tmp_path: Path) -> Path:
    """CRLF, blank lines, a trailing delimiter, exact duplicates (one on each side of many
    block boundaries when blocks are one line), a repeated stamp with other values."""
    lines = rows()
    lines[100] = lines[99]
    lines[300] = lines[299] = lines[298]
    a = lines[400].split(",")
    lines[401] = ",".join([a[0], *lines[401].split(",")[1:]])  # same stamp, other values: kept
    lines.insert(200, "")
    lines.insert(450, "   ")
    lines[10] += ","
    return write(tmp_path / "log.csv", lines, newline="\r\n")


def sessions(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, inputs: list[Path], opts: IngestOptions,
             block: int) -> tuple[Path, Path]:
    """(session read in one block and written at once, session streamed in ``block``-byte
    blocks into 128-byte chunks)."""
    once, blocks = tmp_path / f"once{block}.h5", tmp_path / f"blocks{block}.h5"
    write_session(once, ingest(list(inputs), opts).session, PROV)  # type: ignore[arg-type]
    with monkeypatch.context() as m:
        m.setattr(csv_lines, "BLOCK_BYTES", block)
        got = ingest_to(blocks, list(inputs), opts, lambda chosen: PROV, chunk_bytes=128)  # type: ignore[arg-type]
    assert got.session.force is None and got.written["force"] > 0  # streamed, not held
    return once, blocks


@pytest.mark.parametrize("block", [1, 300, 4096])
def test_streamed_session_equals_the_session_read_at_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          block: int) -> None:
    log = messy(tmp_path)
    once, blocks = sessions(tmp_path, monkeypatch, [log], IngestOptions(), block)
    assert_same_datasets(once, blocks, provenance=True)
    for name in ("force/t_ns", "force/force", "pose/position", "pose/orientation"):
        assert chunk_count(blocks, name) > 1, name
    s = read_session(blocks)
    assert s.force is not None and s.force.t_ns.size == 600 - 3  # the three duplicates dropped
    assert s.force.frame_id == "sensor" and s.pose is not None and s.pose.child_frame_id == "flange"


@pytest.mark.parametrize("opts", [
    IngestOptions(drop_nonfinite=True),
    IngestOptions(strict_time=False, drop_nonfinite=True),
], ids=["drop-nonfinite", "sort-time"])
def test_dropping_and_sorting_agree_across_blocks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  opts: IngestOptions) -> None:
    lines = rows(seed=1)
    lines[5] = lines[5].replace(lines[5].split(",")[2], "nan", 1)
    lines[520] = lines[520].replace(lines[520].split(",")[8], "inf", 1)  # a pose column
    if not opts.strict_time:
        lines[300], lines[301] = lines[301], lines[300]
    log = write(tmp_path / "log.csv", lines)
    once, blocks = sessions(tmp_path, monkeypatch, [log], opts, 1)
    assert_same_datasets(once, blocks, provenance=True)
    s = read_session(blocks)
    assert s.force is not None and s.pose is not None
    assert (s.force.t_ns.size, s.pose.t_ns.size) == (599, 599)  # a NaN in each stream


def test_fixed_rate_and_separate_force_and_pose_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A --rate force file (times continue from block to block) and a KUKA pose file."""
    rng = np.random.default_rng(2)
    force = write(tmp_path / "ft.csv", [";".join(map(str, r)) for r in rng.normal(size=(500, 3)).round(3)],
                  header="fx;fy;fz")
    kuka = [f"{i * 0.004:.3f},{10 + i * 0.01:.2f},{i * 0.02:.2f},3.0,{i * 0.1:.1f},10.0,-5.0" for i in range(400)]
    pose = write(tmp_path / "robot.csv", kuka, header="t,x,y,z,a,b,c")

    opts = IngestOptions(csv_files=(CsvFile(force, CsvConventions(rate_hz=1000.0)),
                                    CsvFile(pose, CsvConventions())), start_ns=0)
    once, blocks = sessions(tmp_path, monkeypatch, [force, pose], opts, 7)
    assert_same_datasets(once, blocks, provenance=True)
    t = read_session(blocks).force.t_ns  # type: ignore[union-attr]
    assert np.array_equal(t, np.arange(500) * 1_000_000)  # t = i / rate, whatever the block


def test_values_are_the_file_s_numbers(tmp_path: Path) -> None:
    """Independent of the reader: numpy's own parse of the file, the stamps in integer ns."""
    log = write(tmp_path / "log.csv", rows(n=300, seed=4))
    force, pose, _, _ = read_csv(log, block_bytes=64)
    table = np.loadtxt(log, delimiter=",", skiprows=1)
    text = np.loadtxt(log, delimiter=",", skiprows=1, usecols=[0], dtype=str)
    assert force is not None and pose is not None
    ms = np.array([int(s.replace(".", "")) for s in text])
    assert np.array_equal(force.t_ns, ms * 1_000_000)
    assert np.array_equal(force.force, table[:, 1:4]) and np.array_equal(force.torque, table[:, 4:7])
    assert np.array_equal(pose.position, table[:, 7:10])
    assert np.allclose(pose.orientation, table[:, 10:14], atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 60), block=st.integers(1, 400), dups=st.lists(st.integers(1, 59), max_size=6),
       seed=st.integers(0, 1000))
def test_any_block_size_reads_the_same_logs(tmp_path_factory: pytest.TempPathFactory, n: int, block: int,
                                            dups: list[int], seed: int) -> None:
    lines = rows(n, seed)
    for i in dups:
        if i < n:
            lines[i] = lines[i - 1]
    log = write(tmp_path_factory.mktemp("csv") / "log.csv", lines)
    a, b = read_csv(log, block_bytes=WHOLE), read_csv(log, block_bytes=block)
    assert a[2:] == b[2:]  # sources, warnings
    for x, y in zip(a[:2], b[:2], strict=True):
        assert x is not None and y is not None
        for name in ("t_ns", "force", "torque", "position", "orientation"):
            if hasattr(x, name):
                assert getattr(x, name).tobytes() == getattr(y, name).tobytes(), name


def _refusal(path: Path, block: int, **kw: object) -> str:
    with pytest.raises((FormatError, InputError)) as err:
        read_csv(path, block_bytes=block, **kw)  # type: ignore[arg-type]
    return str(err.value)


@pytest.mark.parametrize("damage, expected", [
    ("nan", "NaN or inf in 2 of 600 samples (first on line 402)"),
    ("backwards", "time stamps go backwards on line 452"),
    ("cells", "line 502 has 13 cells, the header 14"),
    ("text", "non-numeric cell on line 552, column 'fy': 'abc', not a number"),
    ("quaternion", "line 582"),
    ("time", "line 592 has time '12:00:01', not a number of seconds"),
], ids=lambda x: x if isinstance(x, str) and " " not in x else "")
def test_refusals_beyond_the_first_block_read_as_at_once(tmp_path: Path, damage: str, expected: str) -> None:
    lines = rows()
    if damage == "nan":
        for i in (400, 590):
            c = lines[i].split(",")
            c[1] = "nan"
            lines[i] = ",".join(c)
    elif damage == "backwards":
        lines[449], lines[450] = lines[450], lines[449]
    elif damage == "cells":
        lines[500] = lines[500].rsplit(",", 1)[0]
    elif damage == "text":
        c = lines[550].split(",")
        c[2] = "abc"
        lines[550] = ",".join(c)
    elif damage == "quaternion":
        c = lines[580].split(",")
        c[10:14] = ["0.5", "0.5", "0.5", "0.9"]
        lines[580] = ",".join(c)
    else:
        c = lines[590].split(",")
        c[0] = "12:00:01"
        lines[590] = ",".join(c)
    log = write(tmp_path / "log.csv", lines)
    whole = _refusal(log, WHOLE)
    assert expected in whole
    for block in (1, 500):
        assert _refusal(log, block) == whole


def test_a_bad_byte_late_in_the_file_is_named_by_its_offset(tmp_path: Path) -> None:
    log = write(tmp_path / "log.csv", rows())
    data = bytearray(log.read_bytes())
    at = len(data) - 40
    data[at] = 0xFF
    log.write_bytes(bytes(data))
    for block in (WHOLE, 1, 333):
        assert _refusal(log, block) == f"{log}: not UTF-8 text (byte {at}); save the CSV as UTF-8"


def test_a_refused_log_leaves_no_session(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lines = rows()
    lines[580] = lines[579]
    lines[590], lines[591] = lines[591], lines[590]
    log = write(tmp_path / "log.csv", lines)
    monkeypatch.setattr(csv_lines, "BLOCK_BYTES", 100)
    with pytest.raises(InputError, match="go backwards on line 593"):
        ingest_to(tmp_path / "s.h5", [log], IngestOptions(), lambda c: PROV)  # type: ignore[arg-type]
    assert not (tmp_path / "s.h5").exists() and list(tmp_path.iterdir()) == [log]
