"""CSV and WAV/FLAC inputs: conventions, units, start times, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from scipy.spatial.transform import Rotation

from lmaps.errors import FormatError, InputError
from lmaps.formats.audio_file import read_audio
from lmaps.formats.csv_log import parse_columns, read_csv, seconds_to_ns
from lmaps.formats.ingest import IngestOptions, ingest


def write_csv(path: Path, header: list[str], rows: np.ndarray | list[list[str]]) -> None:
    lines = [",".join(header)] + [",".join(str(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def test_seconds_parse_exactly_to_nanoseconds() -> None:
    text = np.array(["1700000000.123456789", "-0.5", "3", "12.1", "+2.000000001"])
    np.testing.assert_array_equal(
        seconds_to_ns(text),
        [1_700_000_000_123_456_789, -500_000_000, 3_000_000_000, 12_100_000_000, 2_000_000_001])


def test_force_and_pose_csv_default_columns_metres(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 40
    t_ns = 1_700_000_000_000_000_000 + np.arange(n) * 1_000_000
    f, tq, p = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.uniform(-1, 1, (n, 3))
    q = Rotation.random(n, random_state=1).as_quat()
    rows = [[int(a), *b, *c, *d, *e] for a, b, c, d, e in zip(t_ns, p, q, f, tq, strict=True)]
    path = tmp_path / "log.csv"
    cells = [[repr(float(v)) if i else str(int(v)) for i, v in enumerate(r)] for r in rows]
    write_csv(path, ["t_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "fx", "fy", "fz",
                     "tx", "ty", "tz"], cells)
    force, pose, sources, _ = read_csv(path, length_unit="m")
    np.testing.assert_array_equal(force.t_ns, t_ns)
    np.testing.assert_array_equal(force.force, f)
    np.testing.assert_array_equal(force.torque, tq)
    np.testing.assert_allclose(pose.position, p * 1000.0, rtol=1e-15)
    assert "-> mm" in sources["pose"]


def test_matrix_pose_csv_and_column_mapping(tmp_path: Path) -> None:
    n = 10
    r = Rotation.random(n, random_state=4)
    m = np.zeros((n, 4, 4))
    m[:, :3, :3] = r.as_matrix()
    m[:, :3, 3] = np.arange(n * 3).reshape(n, 3)
    m[:, 3, 3] = 1
    rows = [[f"{i * 0.01:.2f}", *m[i].ravel()] for i in range(n)]
    path = tmp_path / "pose.csv"
    write_csv(path, ["time", *[f"M{i}{j}" for i in range(4) for j in range(4)]], rows)
    mapping = {"t": "time", **{f"m{i}{j}": f"M{i}{j}" for i in range(4) for j in range(4)}}
    _, pose, _, _ = read_csv(path, columns=mapping)
    np.testing.assert_array_equal(pose.t_ns, np.arange(n) * 10_000_000)
    np.testing.assert_allclose(pose.position, m[:, :3, 3])
    np.testing.assert_allclose(Rotation.from_quat(pose.orientation).as_matrix(), m[:, :3, :3],
                               atol=1e-12)
    assert parse_columns("fx=Force X, t=time") == {"fx": "Force X", "t": "time"}
    with pytest.raises(InputError, match="NAME=COLUMN"):
        parse_columns("bogus=col")


def test_csv_missing_columns_and_bad_cells_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "a.csv"
    write_csv(path, ["t", "fx", "fy"], [["0", "1", "2"]])
    with pytest.raises(FormatError, match=r"a\.csv: no force .* --columns"):
        read_csv(path)
    write_csv(path, ["t", "fx", "fy", "fz"], [["0", "1", "2", "3"], ["0.1", "1", "oops", "3"]])
    with pytest.raises(FormatError, match=r"a\.csv: non-numeric"):
        read_csv(path)
    write_csv(path, ["time", "fx", "fy", "fz"], [["0", "1", "2", "3"]])
    with pytest.raises(FormatError, match="no time column"):
        read_csv(path)
    write_csv(path, ["t", "fx", "fy", "fz"], [["0", "1", "nan", "3"]])
    with pytest.raises(InputError, match="NaN or inf"):
        read_csv(path)


def test_csv_backwards_times_sorted_with_warning_or_refused(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    write_csv(path, ["t", "fx", "fy", "fz"], [["0.2", "2", "0", "0"], ["0.1", "1", "0", "0"],
                                              ["0.3", "3", "0", "0"], ["0.3", "3", "0", "0"]])
    force, _, _, warnings = read_csv(path, strict_time=False)
    np.testing.assert_array_equal(force.force[:, 0], [1, 2, 3])
    assert any("sorted" in w for w in warnings) and any("duplicate" in w for w in warnings)
    with pytest.raises(InputError, match=r"backwards.*--sort-time"):
        read_csv(path)  # refused by default


def test_wav_and_flac_with_start_time_sources(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    x = (rng.integers(-20000, 20000, 70_000) / 32768.0).astype(np.float64)
    wav, flac = tmp_path / "mic.wav", tmp_path / "mic.flac"
    sf.write(wav, x, 44_100, subtype="PCM_16")
    with sf.SoundFile(flac, "w", 44_100, 1, subtype="PCM_16", format="FLAC") as f:
        f.comment = "recorded by test; t0_ns=42"
        f.write(x)
    (tmp_path / "mic.wav.json").write_text('{"t0_ns": 1700000000000000001}')
    audio, desc = read_audio(wav, block=4096)
    assert audio.sample_rate == 44_100 and audio.t0_ns == 1_700_000_000_000_000_001
    np.testing.assert_array_equal(audio.samples, x.astype(np.float32))
    assert "companion" in desc
    audio, desc = read_audio(flac)
    assert audio.t0_ns == 42 and "metadata" in desc
    np.testing.assert_array_equal(audio.samples, x.astype(np.float32))
    audio, _ = read_audio(flac, start_ns=7)
    assert audio.t0_ns == 7


def test_audio_refusals(tmp_path: Path) -> None:
    stereo = tmp_path / "st.wav"
    sf.write(stereo, np.zeros((100, 2)), 8000, subtype="PCM_16")
    with pytest.raises(InputError, match=r"2 channels.*--audio-channel"):
        read_audio(stereo, start_ns=0)
    right, _ = read_audio(stereo, start_ns=0, channel=1)
    assert right.samples.shape == (100,)
    ulaw = tmp_path / "u.wav"
    sf.write(ulaw, np.zeros(100), 8000, subtype="ULAW")
    with pytest.raises(FormatError, match="not linear PCM"):
        read_audio(ulaw, start_ns=0)
    empty = tmp_path / "e.wav"
    empty.write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        read_audio(empty, start_ns=0)
    junk = tmp_path / "j.wav"
    junk.write_bytes(b"RIFF\x00\x00\x00\x00WAVEjunkjunk")
    with pytest.raises(FormatError, match=r"j\.wav: not a readable"):
        read_audio(junk, start_ns=0)


def test_ingest_combines_csv_and_wav(tmp_path: Path) -> None:
    csv_path = tmp_path / "ft.csv"
    write_csv(csv_path, ["t", "fx", "fy", "fz", "tx", "ty", "tz"],
              [[f"{i / 100:.2f}", i, 0, 0, 0, 0, 0] for i in range(20)])
    wav = tmp_path / "mic.wav"
    sf.write(wav, np.zeros(800), 8000, subtype="PCM_16")
    with pytest.raises(InputError, match=r"no start time.*--start"):
        ingest([csv_path, wav], IngestOptions())
    res = ingest([csv_path, wav], IngestOptions(start_ns=5))
    assert res.counts() == {"force": 20, "audio": 800}
    assert res.session.audio.t0_ns == 5


@pytest.mark.parametrize(
    ("cell", "row"),
    [("nan", 1), ("inf", 1), ("12:00:00", 2), ("0,5", 1), ("", 1), ("1.2.3", 1), ("--1", 1), ("1e", 1)],
)
def test_bad_time_cells_are_refused_naming_the_row(tmp_path: Path, cell: str, row: int) -> None:
    path = tmp_path / "f.csv"
    rows = [[cell, "1", "2", "3"]] if row == 1 else [["0.1", "1", "2", "3"], [cell, "1", "2", "3"]]
    delim = ";" if "," in cell else ","
    path.write_text(delim.join(["t", "fx", "fy", "fz"]) + "\n" + "".join(delim.join(r) + "\n" for r in rows))
    with pytest.raises(FormatError, match=rf"line {row + 1} has time"):  # file line, header = 1
        read_csv(path)


def test_header_only_csv_and_exact_epoch_seconds(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    path.write_text("t,fx,fy,fz\n")
    with pytest.raises(FormatError, match="no data rows"):
        read_csv(path)
    path.write_text("t,fx,fy,fz\n1700000000.123456789,1,2,3\n1700000000.2,1,2,3\n1.7000000003e9,1,2,3\n")
    force, _, _, _ = read_csv(path)
    assert force.t_ns.tolist() == [1_700_000_000_123_456_789, 1_700_000_000_200_000_000, 1_700_000_000_300_000_000]
