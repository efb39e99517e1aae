"""Sessions written block by block as the inputs are read are the sessions written at once.

A short recording (an MCAP with force, pose, labels and an audio topic, and a FLAC track)
is ingested with tiny blocks and chunks, so that every stream spans several read blocks and
several HDF5 chunks, and compared dataset by dataset (names, dtypes, shapes, bytes,
attributes) with the one-shot path: :func:`lmaps.formats.ingest.ingest` (everything in
memory) then :func:`lmaps.formats.session.write_session`.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import soundfile as sf

from lmaps.errors import FormatError, InputError
from lmaps.formats import ros_streams
from lmaps.formats.ingest import IngestOptions, ingest, ingest_to
from lmaps.formats.mcap_writer import Ros2McapWriter
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import (
    AudioTrack,
    Session,
    SessionWriter,
    audio_track,
    chunk_rows,
    read_session,
    write_session,
)
from lmaps.types import AudioLog, ForceLog
from tests.formats.ros_fixtures import random_stream
from tests.longrec.common import assert_same_datasets, chunk_count

# exhaustive block-wise == one-shot sweeps; the default suite runs the block-wise paths
# through every step and the sample-data regression (tests/workflow)
pytestmark = pytest.mark.slow

T0 = 1_700_000_000_000_000_000
RATE = 8000
PROV = Provenance(command_line="lmaps ingest (test)", parameters={"a": 1}, inputs=())


def recording(folder: Path, *, layout: str = "bytes", channels: int = 1, seconds: float = 1.3) -> list[Path]:
    """recording.mcap (force, pose, labels, audio topic) and mic.flac (+ its t0), small chunks."""
    n = 400
    t, f, tq, pos, quat = random_stream(n, seed=3, dt_ns=3_000_000)
    rng = np.random.default_rng(7)
    audio = (0.3 * rng.standard_normal((round(seconds * RATE), channels))).clip(-1, 1)
    mcap = folder / "recording.mcap"
    with Ros2McapWriter(mcap, chunk_size=2048) as w:  # type: ignore[arg-type]
        for i in range(0, n, 40):
            s = slice(i, i + 40)
            w.write_wrench("/ft", t[s], f[s], tq[s], frame_id="ft")
            w.write_pose("/pose", t[s], pos[s], quat[s], frame_id="base", child_frame_id="tool")
        w.write_labels("/state", t[::4], [("air", "bone", "dura")[i // 7 % 3] for i in range(t[::4].size)])
        w.write_audio("/mic", audio if channels > 1 else audio[:, 0], RATE, int(t[0]), block=97,
                      layout=layout, dtype="int16", channels=channels)  # type: ignore[arg-type]
    flac = folder / "mic.flac"
    sf.write(flac, np.round(audio[:, 0] * 32767) / 32768, RATE, subtype="PCM_16")
    (folder / "mic.flac.json").write_text(json.dumps({"t0_ns": int(t[0]) + 5}))
    return [mcap, flac]


def both(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, inputs: list[Path], opts: IngestOptions,
         **tiny: int) -> tuple[Path, Path]:
    """(one-shot session, chunk-wise session) of the same inputs."""
    once, blocks = tmp_path / "once.h5", tmp_path / "blocks.h5"
    write_session(once, ingest(list(inputs), opts).session, PROV)  # type: ignore[arg-type]
    monkeypatch.setattr(ros_streams, "BLOCK", 16)  # rosbags-path topics: 16-message blocks
    got = ingest_to(blocks, list(inputs), opts, lambda chosen: PROV,  # type: ignore[arg-type]
                    audio_block=tiny.get("audio_block", 300), chunk_bytes=tiny.get("chunk_bytes", 128))
    assert got.session.audio is None and "audio" in got.written
    return once, blocks


@pytest.mark.parametrize("audio", ["mic.flac", "/mic"])
def test_chunk_wise_session_equals_the_one_shot_session(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        audio: str) -> None:
    inputs = recording(tmp_path)
    once, blocks = both(tmp_path, monkeypatch, inputs, IngestOptions(audio=audio, labels="/state"))
    assert_same_datasets(once, blocks, provenance=True)
    # every stream spans several chunks (and several read blocks: 300-frame audio blocks,
    # 97-frame audio messages, 40-message MCAP chunks)
    for name in ("force/t_ns", "force/force", "force/torque", "pose/t_ns", "pose/position",
                 "pose/orientation", "labels/t_ns", "labels/label", "audio/samples"):
        assert chunk_count(blocks, name) > 1, name
    s = read_session(blocks)
    assert s.audio is not None and s.audio.samples.size > 3 * 300
    assert s.force is not None and s.force.t_ns.size == 400


def test_stereo_audio_topic_typed_layout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Channels interleaved in messages of 97 frames: the channel chosen is the same."""
    inputs = recording(tmp_path, layout="typed", channels=2)
    opts = IngestOptions(audio="/mic", labels="/state", audio_channel=1)
    once, blocks = both(tmp_path, monkeypatch, inputs[:1], opts)
    assert_same_datasets(once, blocks, provenance=True)
    with pytest.raises(InputError, match="2 audio channels; choose one"):
        ingest_to(tmp_path / "x.h5", inputs[:1], IngestOptions(audio="/mic"), lambda c: PROV)
    assert not (tmp_path / "x.h5").exists()  # a refusal leaves nothing


def test_default_chunks_and_blocks_match_too(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    inputs = recording(tmp_path, seconds=0.4)
    once = tmp_path / "once.h5"
    write_session(once, ingest(list(inputs), IngestOptions(audio="mic.flac")).session, PROV)  # type: ignore[arg-type]
    got = ingest_to(tmp_path / "b.h5", list(inputs), IngestOptions(audio="mic.flac"), lambda c: PROV)  # type: ignore[arg-type]
    assert got.counts()["audio"] == sf.info(str(inputs[1])).frames
    assert_same_datasets(once, tmp_path / "b.h5", provenance=True)


def test_the_workflow_step_writes_what_the_one_shot_path_wrote(tmp_path: Path) -> None:
    """lmaps ingest on sample_data: the datasets of the session written at once."""
    from lmaps.workflow.ingest import IngestOptions as StepOptions
    from lmaps.workflow.ingest import ingest as ingest_step

    folder = Path(__file__).parents[2] / "sample_data" / "milling-brownian"
    inputs = [folder / "recording.mcap", folder / "audio.flac"]
    opts = StepOptions(inputs=tuple(inputs), output=tmp_path / "s.h5", labels="/contact_state")
    result = ingest_step(opts)
    once = tmp_path / "once.h5"
    write_session(once, ingest(list(inputs), opts.read_options()).session, PROV)  # type: ignore[arg-type]
    assert_same_datasets(once, tmp_path / "s.h5")
    assert result.streams["audio"].count == result.session.audio.samples.size  # read back on use
    assert result.logs.audio is None  # the track itself was never held


def test_a_failed_read_leaves_no_file(tmp_path: Path) -> None:
    inputs = recording(tmp_path, seconds=0.2)
    x, rate = sf.read(str(inputs[1]), dtype="float32")
    x[-3] = np.nan
    sf.write(tmp_path / "nan.wav", x, rate, subtype="FLOAT")
    (tmp_path / "nan.wav.json").write_text(json.dumps({"t0_ns": T0}))
    with pytest.raises(InputError, match="NaN or inf in the samples"):
        ingest_to(tmp_path / "out.h5", [inputs[0], tmp_path / "nan.wav"],  # type: ignore[list-item]
                  IngestOptions(audio="nan.wav"), lambda c: PROV, audio_block=64)
    assert not (tmp_path / "out.h5").exists()
    assert not list(tmp_path.glob(".out.h5.*"))


def _old_layout(path: Path, session: Session) -> None:
    """A session as write_session wrote it before chunk-wise writing: h5py's own chunk
    shapes (chunks=True), contiguous empty datasets."""
    def dataset(g: h5py.Group, name: str, data: np.ndarray, units: str) -> None:
        kw = {"compression": "gzip", "shuffle": True, "chunks": True} if data.size else {}
        g.create_dataset(name, data=data, **kw).attrs["units"] = units

    with h5py.File(path, "w") as f:
        f.attrs.update(lmaps_format="session", lmaps_format_version=1, **PROV.to_attrs())
        assert session.force is not None and session.audio is not None
        g = f.create_group("force")
        g.attrs.update(frame_id=session.force.frame_id, source="old")
        dataset(g, "t_ns", session.force.t_ns, "ns")
        dataset(g, "force", session.force.force, "N")
        dataset(g, "torque", session.force.torque, "N*m")
        g = f.create_group("audio")
        g.attrs.update(sample_rate=session.audio.sample_rate, t0_ns=session.audio.t0_ns, source="old")
        dataset(g, "samples", session.audio.samples, "full scale")


def test_sessions_written_before_still_read(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    force = ForceLog(np.arange(50, dtype=np.int64) * 1000, rng.normal(size=(50, 3)), rng.normal(size=(50, 3)))
    audio = AudioLog(rng.uniform(-1, 1, 70_001).astype(np.float32), 44100, T0)
    old, new = tmp_path / "old.h5", tmp_path / "new.h5"
    _old_layout(old, Session(force=force, audio=audio))
    write_session(new, Session(force=force, audio=audio, sources=(("force", "old"), ("audio", "old"))), PROV)
    for path in (old, new):
        s = read_session(path)
        assert s.force is not None and s.audio is not None
        np.testing.assert_array_equal(s.force.force, force.force)
        np.testing.assert_array_equal(s.audio.samples, audio.samples)
        track = audio_track(path)
        assert track == AudioTrack(path, 44100, T0, 70_001)
        for block in (1, 999, 65_536, 100_000):
            got = list(track.blocks(block))
            assert all(b.dtype == np.float32 for b in got)
            np.testing.assert_array_equal(np.concatenate(got), audio.samples)
        np.testing.assert_array_equal(track.read().samples, audio.samples)
    with h5py.File(old, "r") as f:
        assert f["audio/samples"].maxshape == (70_001,)  # really the old layout
    assert_same_datasets(old, new, provenance=True)


def test_audio_track_checks_like_read_session(tmp_path: Path) -> None:
    p = tmp_path / "s.h5"
    write_session(p, Session(force=ForceLog(np.zeros(1, np.int64), np.zeros((1, 3)), np.zeros((1, 3)))), PROV)
    assert audio_track(p) is None
    with h5py.File(p, "a") as f:
        f.create_group("audio").create_dataset("samples", data=np.zeros((4, 2), np.float32))
    with pytest.raises(FormatError, match="has shape"):
        audio_track(p)
    with h5py.File(p, "a") as f:
        del f["audio/samples"]
        f["audio"].create_dataset("samples", data=np.zeros(4, np.float32))
    with pytest.raises(FormatError, match="lacks the attribute 'sample_rate'"):
        audio_track(p)
    with pytest.raises(FormatError, match="lacks the attribute 'sample_rate'"):
        read_session(p)


def test_writer_buffers_whole_chunks_and_refuses_a_stream_twice(tmp_path: Path) -> None:
    assert chunk_rows((), np.float32) == 65_536
    assert chunk_rows((3,), np.float64, 512) == 16
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, 10_000).astype(np.float32)
    with SessionWriter(tmp_path / "s.h5", PROV, chunk_bytes=1024) as w:
        sink = w.audio()
        for i in range(0, x.size, 333):
            sink.append(x[i:i + 333])
        sink.restart()  # a reader starting over
        for i in range(0, x.size, 77):
            sink.append(x[i:i + 77])
        sink.finish(RATE, T0, "test")
        with pytest.raises(ValueError, match="written twice"):
            w.audio()
    s = read_session(tmp_path / "s.h5")
    assert s.audio is not None and s.audio.t0_ns == T0 and s.audio.sample_rate == RATE
    np.testing.assert_array_equal(s.audio.samples, x)
    assert chunk_count(tmp_path / "s.h5", "audio/samples") == -(-10_000 // 256)
