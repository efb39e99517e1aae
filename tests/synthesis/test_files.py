"""Written sessions: MCAP decodes with the mcap library's own readers into the messages
written, same seed -> same bytes, truth.h5 round trip, ingest + calibration recover the truth."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.provenance import Provenance
from lmaps.formats.synth_writer import write_session
from lmaps.formats.truth_file import read_truth
from lmaps.synthesis.config import Topics
from lmaps.synthesis.records import SynthSession
from tests.synthesis.conftest import SMALL_MILLING

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

PROV = Provenance(command_line="test", parameters={})
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def written(milling: SynthSession, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("milling")
    write_session(out, milling, PROV, Topics())
    return out


def test_mcap_decodes_with_the_mcap_readers(milling: SynthSession, written: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    got: dict[str, list] = {}
    schemas: dict[str, str] = {}
    with (written / "recording.mcap").open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, ros in reader.iter_decoded_messages(log_time_order=False):
            got.setdefault(channel.topic, []).append((message.log_time, ros))
            schemas[channel.topic] = schema.name
    t = Topics()
    assert schemas == {t.pose: "geometry_msgs/msg/PoseStamped", "/tf": "tf2_msgs/msg/TFMessage",
                       t.force: "geometry_msgs/msg/WrenchStamped",
                       t.audio: "audio_common_msgs/msg/AudioDataStamped",
                       t.audio + "_info": "audio_common_msgs/msg/AudioInfo",
                       t.labels: "std_msgs/msg/String"}
    poses = got[t.pose]
    assert len(poses) == milling.pose.t_ns.size
    stamp = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in poses])
    assert np.array_equal(stamp, milling.pose.t_ns)
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in poses])
    assert np.allclose(pos * 1000, milling.pose.position, atol=1e-9)
    q = np.array([[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                   m.pose.orientation.w] for _, m in poses])
    assert np.array_equal(q, milling.pose.orientation)
    assert np.all(np.array([lt for lt, _ in poses]) >= stamp)  # log time = stamp + latency
    tf = got["/tf"][5][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("base", "flange")
    assert milling.force is not None
    w = got[t.force]
    f = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in w])
    tq = np.array([[m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z] for _, m in w])
    assert np.array_equal(f, milling.force.force) and np.array_equal(tq, milling.force.torque)
    assert {m.header.frame_id for _, m in w} == {"sensor"}
    assert milling.audio is not None
    pcm = np.frombuffer(b"".join(bytes(m.audio.data) for _, m in got[t.audio]), "<i2")
    assert np.array_equal(pcm, milling.audio.samples.astype(np.float64) * 32768)
    info = got[t.audio + "_info"][0][1]
    assert (info.sample_rate, info.channels, info.sample_format) == (44100, 1, "S16LE")
    assert milling.labels is not None
    assert [m.data for _, m in got[t.labels]] == [milling.labels.names[c] for c in milling.labels.codes]


def test_audio_file_holds_the_track_and_its_start(milling: SynthSession, written: Path) -> None:
    from lmaps.formats.audio_file import read_audio

    assert milling.audio is not None
    log, _ = read_audio(written / "audio.flac")
    assert log.sample_rate == 44100 and log.t0_ns == milling.audio.t0_ns
    assert np.array_equal(log.samples, milling.audio.samples)
    (written / "audio.flac.json").unlink()  # the FLAC comment alone gives it too
    log2, desc2 = read_audio(written / "audio.flac")
    assert log2.t0_ns == milling.audio.t0_ns and "metadata" in desc2


def test_truth_round_trip(milling: SynthSession, written: Path) -> None:
    t = read_truth(written / "truth.h5")
    assert t.kind == "milling"
    assert np.array_equal(t.tip_offset_mm, milling.truth.tip_offset_mm)
    assert np.array_equal(t.compliance_mm_per_n, milling.truth.compliance_mm_per_n)
    for name, iv in milling.truth.intervals.items():
        r = t.intervals[name]
        assert r.names == iv.names
        assert np.array_equal(r.t_start_ns, iv.t_start_ns) and np.array_equal(r.codes, iv.codes)
        assert r.t_start_ns.dtype == np.int64 and r.codes.dtype == np.int16
    assert t.environment is not None and milling.truth.environment is not None
    assert np.array_equal(t.environment.final, milling.truth.environment.final)
    assert (t.environment.final != t.environment.initial).any()
    assert np.array_equal(t.arrays["path"]["tip_mm"], milling.truth.arrays["path"]["tip_mm"])


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path) -> None:
    runner = CliRunner()
    small = ["--set", "path.lower_mm=[8.0, 8.0, 9.5]", "--set", "path.upper_mm=[10.0, 9.0, 11.0]"]
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        res = runner.invoke(app, ["synth", "milling", "--seed", str(seed), *small,
                                  "-o", str(tmp_path / name), "--json"])
        assert res.exit_code == 0, res.output
    files = json.loads(res.output)["files"]
    assert [Path(f).name for f in files] == ["recording.mcap", "audio.flac", "audio.flac.json",
                                             "truth.h5"]
    for f in ("recording.mcap", "audio.flac", "truth.h5"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
        assert (tmp_path / "a" / f).read_bytes() != (tmp_path / "c" / f).read_bytes(), f


def test_unknown_parameters_are_refused(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["synth", "pivot", "--set", "pivot.nope=1", "-o", str(tmp_path)])
    assert res.exit_code == 2 and "unknown parameter 'pivot.nope'" in res.output
    cfg = tmp_path / "c.toml"
    cfg.write_text("[tool]\ncompliance_mm_per_n = [1, 2]\n")
    res = CliRunner().invoke(app, ["synth", "compliance", "--config", str(cfg), "-o", str(tmp_path)])
    assert res.exit_code == 2 and "expected 3 values" in res.output


def _json(args: list[str]) -> dict:
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return json.loads(res.output)


def test_ingest_and_calibration_recover_the_truth(tmp_path: Path) -> None:
    _json(["synth", "pivot", "--seed", "3", "-o", str(tmp_path / "p"), "--json"])
    _json(["ingest", str(tmp_path / "p" / "recording.mcap"), "-o", str(tmp_path / "p.h5"), "--json"])
    piv = _json(["calibrate", "pivot", str(tmp_path / "p.h5"), "--blueprint", "0,0,180",
                 "-o", str(tmp_path / "tool.h5"), "--json"])
    truth = read_truth(tmp_path / "p" / "truth.h5")
    expected = np.asarray(json.loads(truth.attrs["expected_calibration_mm"]))
    assert np.allclose(piv["tip_offset_mm"], expected, atol=0.03)
    assert np.allclose(piv["tip_offset_mm"], truth.tip_offset_mm, atol=0.1)
    assert piv["improvement_mm"] == pytest.approx(
        np.linalg.norm(truth.tip_offset_mm - truth.blueprint_offset_mm), abs=0.1)

    _json(["synth", "compliance", "--seed", "4", "-o", str(tmp_path / "c"), "--json"])
    _json(["ingest", str(tmp_path / "c" / "recording.mcap"), "-o", str(tmp_path / "c.h5"), "--json"])
    est = _json(["compliance", "estimate", str(tmp_path / "c.h5"), "--tool", str(tmp_path / "tool.h5"),
                 "-o", str(tmp_path / "comp.h5"), "--json"])
    ctrue = np.diag(read_truth(tmp_path / "c" / "truth.h5").compliance_mm_per_n)
    # the 3 % non-linearity at 30 N raises the fitted secant compliance by ~1-3 %
    assert np.allclose(est["compliance_mm_per_n"], ctrue, rtol=0.05)


def test_ingest_reads_the_milling_session(written: Path) -> None:
    out = _json(["ingest", str(written / "recording.mcap"), "-o", str(written / "s.h5"), "--json"])
    assert set(out["streams"]) == {"force", "pose", "audio", "labels"}
    out = _json(["ingest", str(written / "recording.mcap"), str(written / "audio.flac"),
                 "--audio", "audio.flac", "-o", str(written / "s2.h5"), "--json"])
    assert "audio.flac" in out["streams"]["audio"]["source"]
    assert SMALL_MILLING  # the fixture's configuration


@pytest.mark.slow
def test_sample_data_regenerates_exactly(tmp_path: Path) -> None:
    lmaps = REPO / ".venv" / "bin" / "lmaps"
    env_cmd = str(lmaps) if lmaps.exists() else "lmaps"
    subprocess.run([str(REPO / "sample_data" / "generate.sh"), str(tmp_path)], check=True,
                   env={"LMAPS": env_cmd, "PATH": "/usr/bin:/bin"}, capture_output=True)
    shipped = REPO / "sample_data"
    milling = ["audio.flac", "audio.flac.json", "recording.mcap", "truth.h5"]
    expected = {"milling-raster": milling, "milling-brownian": milling,
                "pivot": ["recording.mcap", "truth.h5"], "compliance": ["recording.mcap", "truth.h5"]}
    for folder, names in expected.items():
        assert sorted(p.name for p in (shipped / folder).iterdir()) == names, folder
        assert sorted(p.name for p in (tmp_path / folder).iterdir()) == names, folder
        for name in names:  # every byte of every file: MCAP, audio, its sidecar, truth.h5
            a, b = shipped / folder / name, tmp_path / folder / name
            assert a.read_bytes() == b.read_bytes(), f"{folder}/{name} differs"


def test_mcap_messages_are_in_log_time_order_in_short_chunks(written: Path) -> None:
    from mcap.reader import make_reader

    with (written / "recording.mcap").open("rb") as fh:
        reader = make_reader(fh)
        topics = {c.id: c.topic for c in reader.get_summary().channels.values()}
        keys = [(m.log_time, topics[m.channel_id])
                for _, _, m in reader.iter_messages(log_time_order=False)]
        chunks = reader.get_summary().chunk_indexes
    assert keys == sorted(keys)  # file order is (log time, topic) order
    assert len({t for _, t in keys}) == 6
    starts = [c.message_start_time for c in chunks]
    assert len(chunks) > 1 and starts == sorted(starts)
    span = keys[-1][0] - keys[0][0]
    # each chunk holds a slice of the session, not one topic's whole history
    assert max(c.message_end_time - c.message_start_time for c in chunks) < span / 2
    assert all(chunks[i].message_end_time <= chunks[i + 1].message_start_time
               for i in range(len(chunks) - 1))


def test_mcap_holds_the_provenance_as_metadata(milling: SynthSession, tmp_path: Path) -> None:
    from mcap.reader import make_reader

    prov = Provenance(command_line="lmaps synth milling --seed 7", parameters={"seed": 7, "kind": "milling"},
                      inputs=(("c.toml", "ab" * 32),))
    for name in ("a", "b"):
        write_session(tmp_path / name, milling, prov, Topics())
    a, b = (tmp_path / n / "recording.mcap" for n in ("a", "b"))
    assert a.read_bytes() == b.read_bytes()
    with a.open("rb") as fh:
        records = list(make_reader(fh).iter_metadata())
    assert [r.name for r in records] == ["lmaps.provenance"]
    meta = records[0].metadata
    assert meta["command_line"] == "lmaps synth milling --seed 7"
    assert json.loads(meta["parameters"]) == {"kind": "milling", "seed": 7}
    assert json.loads(meta["inputs"]) == [{"path": "c.toml", "sha256": "ab" * 32}]
    from lmaps import __version__
    assert meta["lmaps_version"] == __version__


def test_audio_sidecar_is_written_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lmaps.formats.synth_writer import write_audio_file

    x = np.zeros(4410, np.float32)
    path = tmp_path / "audio.flac"
    files = write_audio_file(path, x, 44100, 5)
    assert json.loads(files[1].read_text()) == {"t0_ns": 5, "sample_rate": 44100}
    real = Path.write_text

    def half_then_fail(self: Path, data: str, *args: object, **kwargs: object) -> int:
        real(self, data[:5])
        raise OSError("no space left on device")

    monkeypatch.setattr(Path, "write_text", half_then_fail)
    with pytest.raises(OSError, match="no space"):
        write_audio_file(path, x, 44100, 99)
    assert json.loads(files[1].read_text()) == {"t0_ns": 5, "sample_rate": 44100}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["audio.flac", "audio.flac.json"]


@pytest.mark.parametrize("layout", ["bytes", "typed"])
def test_mcap_writer_int16_audio_matches_the_readers_scale(tmp_path: Path, layout: str) -> None:
    from lmaps.formats.ingest import IngestOptions, ingest
    from lmaps.formats.mcap_writer import Ros2McapWriter

    rng = np.random.default_rng(3)
    k = np.r_[-32768, -1, 0, 1, 32767, rng.integers(-32768, 32768, 3000)]
    x = k / 32768.0  # what readers give back for int16 k
    src = tmp_path / "a.mcap"
    with Ros2McapWriter(src) as w:
        w.write_audio("/mic", np.r_[x, 1.0, -1.0, 1.5], 48_000, 0, layout=layout, block=256)
    audio = ingest([src], IngestOptions()).session.audio
    assert audio is not None
    got = np.asarray(audio.samples, np.float64)
    np.testing.assert_array_equal(got[:k.size], x)  # exact: the writer scales by 32768
    np.testing.assert_array_equal(got[k.size:] * 32768, [32767, -32768, 32767])  # clipped
