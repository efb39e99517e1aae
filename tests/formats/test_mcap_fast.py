"""The numba MCAP chunk reader: same arrays as the existing path, and the fallbacks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lmaps.errors import FormatError, InputError
from lmaps.formats import mcap_fast
from lmaps.formats.ingest import IngestOptions, IngestResult, ingest
from lmaps.formats.mcap_writer import Ros2McapWriter
from lmaps.formats.recording import RosRecording
from lmaps.formats.ros_reader import McapSource
from lmaps.formats.ros_streams import RosSelection, RosStreams, read_streams
from tests.formats.ros_fixtures import random_stream

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

FIELDS = {"force": ("t_ns", "force", "torque"), "pose": ("t_ns", "position", "orientation")}


def both(monkeypatch: pytest.MonkeyPatch, src: Path, **opts: object
         ) -> tuple[IngestResult, IngestResult]:
    """Ingest with the fast path, then with the existing path alone."""
    fast = ingest([src], IngestOptions(**opts))  # type: ignore[arg-type]
    monkeypatch.setattr(mcap_fast, "ENABLED", False)
    slow = ingest([src], IngestOptions(**opts))  # type: ignore[arg-type]
    monkeypatch.setattr(mcap_fast, "ENABLED", True)
    return fast, slow


def assert_same(a: IngestResult | RosStreams, b: IngestResult | RosStreams) -> None:
    sa = a.session if isinstance(a, IngestResult) else a
    sb = b.session if isinstance(b, IngestResult) else b
    for kind, names in FIELDS.items():
        x, y = getattr(sa, kind), getattr(sb, kind)
        assert (x is None) == (y is None), kind
        if x is None:
            continue
        for n in names:
            ax, ay = getattr(x, n), getattr(y, n)
            assert ax.dtype == ay.dtype and ax.shape == ay.shape, (kind, n)
            np.testing.assert_array_equal(ax, ay, err_msg=f"{kind}.{n}")
        assert x.frame_id == y.frame_id
    if isinstance(a, IngestResult) and isinstance(b, IngestResult):
        assert a.warnings == b.warnings
        assert dict(a.session.sources) == dict(b.session.sources)


def interleaved(path: Path, n: int = 900, *, compression: str = "zstd", chunk: int = 8192,
                log_jitter: bool = False, frames: tuple[str, str] = ("ft", "ft")) -> None:
    """WrenchStamped and PoseStamped interleaved in small chunks, plus a label topic."""
    t, f, tq, pos, quat = random_stream(n, seed=4)
    rng = np.random.default_rng(5)
    lt = t + 3_000 + (rng.integers(0, 5_000_000, n) if log_jitter else 0)
    with Ros2McapWriter(path, compression=compression, chunk_size=chunk) as w:  # type: ignore[arg-type]
        for i in range(0, n, 50):
            s = slice(i, i + 50)
            w.write_wrench("/ft", t[s], f[s], tq[s], frame_id=frames[i >= n // 2],
                           log_time_ns=lt[s])
            w.write_pose("/pose", t[s] + 17, pos[s], quat[s], frame_id="base",
                         log_time_ns=lt[s] + 11)
        w.write_labels("/label", t[[0, n // 2]], ["air", "bone"])


def n_chunks(path: Path) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        return len(make_reader(fh).get_summary().chunk_indexes)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_fast_path_equals_existing_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        compression: str) -> None:
    src = tmp_path / f"{compression}.mcap"
    interleaved(src, compression=compression)
    assert n_chunks(src) > 5
    fast, slow = both(monkeypatch, src)
    assert fast.stats["/ft"]["mcap_fast_messages"] == 900  # the fast path was used
    assert fast.stats["/pose"]["mcap_fast_messages"] == 900
    assert slow.stats["/ft"]["mcap_fast_messages"] == 0
    assert_same(fast, slow)
    assert fast.session.labels is not None  # the label topic went through rosbags
    np.testing.assert_array_equal(fast.session.labels.codes, slow.session.labels.codes)


def test_log_times_and_out_of_order_log_times(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """rosbags yields messages by log time (stable); the fast path orders them the same."""
    src = tmp_path / "jitter.mcap"
    interleaved(src, log_jitter=True)
    fast, slow = both(monkeypatch, src, time="log", strict_time=False)
    assert fast.stats["/ft"]["mcap_fast_messages"] == 900
    assert_same(fast, slow)
    fast, slow = both(monkeypatch, src, strict_time=False)  # header stamps, sorted with a warning
    assert fast.stats["/ft"]["mcap_fast_messages"] == 900
    assert any("sorted" in w for w in fast.warnings)
    assert_same(fast, slow)
    with pytest.raises(InputError, match="backwards"):  # refused as before
        ingest([src], IngestOptions())


def test_varying_frame_id_falls_back_for_that_topic(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    src = tmp_path / "frames.mcap"
    interleaved(src, frames=("a", "longer_frame"))
    fast, slow = both(monkeypatch, src)
    assert fast.stats["/ft"]["mcap_fast_messages"] == 0  # existing reader for /ft
    assert fast.stats["/ft"]["fast_blocks"] + fast.stats["/ft"]["slow_messages"] > 0
    assert fast.stats["/pose"]["mcap_fast_messages"] == 900  # still fast
    assert_same(fast, slow)
    assert fast.session.force is not None and fast.session.force.frame_id == "a"


def test_same_length_other_frame_id_falls_back(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    src = tmp_path / "frames2.mcap"
    interleaved(src, frames=("ab", "cd"))  # equal lengths: only the byte check catches it
    fast, slow = both(monkeypatch, src)
    assert fast.stats["/ft"]["mcap_fast_messages"] == 0
    assert_same(fast, slow)


def test_truncated_file_behaves_as_before(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = tmp_path / "cut.mcap"
    interleaved(src, compression="lz4")
    data = src.read_bytes()
    src.write_bytes(data[: int(len(data) * 0.6)])
    for enabled in (True, False):
        monkeypatch.setattr(mcap_fast, "ENABLED", enabled)
        with pytest.raises(FormatError, match=r"cut\.mcap: truncated.*--allow-partial"):
            ingest([src], IngestOptions())
    fast, slow = both(monkeypatch, src, allow_partial=True)
    assert fast.stats["/ft"]["mcap_fast_messages"] == 0
    assert 0 < fast.session.force.t_ns.size < 900
    assert_same(fast, slow)


def test_corrupt_chunk_behaves_as_before(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mcap.reader import make_reader

    src = tmp_path / "bad.mcap"
    interleaved(src)
    with src.open("rb") as fh:
        ci = make_reader(fh).get_summary().chunk_indexes[2]
    data = bytearray(src.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length - ci.compressed_size // 2
    data[mid:mid + 16] = bytes(16)
    src.write_bytes(bytes(data))
    for enabled in (True, False):
        monkeypatch.setattr(mcap_fast, "ENABLED", enabled)
        with pytest.raises(FormatError, match=r"chunk 3 is corrupt.*--allow-partial"):
            ingest([src], IngestOptions())
    fast, slow = both(monkeypatch, src, allow_partial=True)
    assert fast.stats["/ft"]["mcap_fast_messages"] == 0
    assert_same(fast, slow)


def test_unchunked_file_is_left_to_the_existing_reader(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic

    from lmaps.formats.mcap_writer import ros2_msgdef

    src = tmp_path / "flat.mcap"
    name = "geometry_msgs/msg/WrenchStamped"
    msgdef = ros2_msgdef(name)
    enc = serialize_dynamic(name, msgdef)[name]
    t, f, tq, _, _ = random_stream(40)
    with src.open("wb") as fh:
        w = Writer(fh, use_chunking=False)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(name, "ros2msg", msgdef.encode())
        cid = w.register_channel("/ft", "cdr", sid)
        for i in range(40):
            vec = [dict(zip("xyz", map(float, v), strict=True)) for v in (f[i], tq[i])]
            msg = {"header": {"stamp": {"sec": int(t[i]) // 10**9, "nanosec": int(t[i]) % 10**9},
                              "frame_id": "ft"},
                   "wrench": {"force": vec[0], "torque": vec[1]}}
            w.add_message(cid, log_time=int(t[i]), publish_time=int(t[i]), sequence=0,
                          data=bytes(enc(msg)))
        w.finish()
    with pytest.raises(mcap_fast.FastPathError):
        mcap_fast.FastMcap(src)
    fast, slow = both(monkeypatch, src)
    assert fast.stats["/ft"]["mcap_fast_messages"] == 0
    np.testing.assert_array_equal(fast.session.force.force, f)
    assert_same(fast, slow)


def test_stream_reader_source_keeps_record_order(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """With the mcap stream reader as source, messages come in record order (not sorted)."""
    src = tmp_path / "jitter.mcap"
    interleaved(src, log_jitter=True)
    sel = RosSelection(force="/ft", pose="/pose", time="log", strict_time=False)
    got = []
    for enabled in (True, False):
        monkeypatch.setattr(mcap_fast, "ENABLED", enabled)
        rec = RosRecording(src)
        rec.close()
        rec.source = McapSource([src])
        got.append(read_streams(rec.source, rec.decoders, sel))
        assert rec.source.problems == []
    assert got[0].stats["/ft"]["mcap_fast_messages"] == 900
    assert got[1].stats["/ft"]["mcap_fast_messages"] == 0
    assert_same(got[0], got[1])
    assert got[0].warnings == got[1].warnings


def test_fast_topics_api_and_skips(tmp_path: Path) -> None:
    src = tmp_path / "a.mcap"
    interleaved(src)
    fm = mcap_fast.FastMcap(src)
    res = fm.read_fixed({"/ft": lambda sample: None, "/nope": lambda sample: None})
    assert res.topics == {}
    assert res.skipped == {"/ft": "no fixed layout", "/nope": "0 channels carry the topic"}
