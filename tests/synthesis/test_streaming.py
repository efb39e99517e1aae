"""Sessions made and written block by block: the same files as the one-shot path, for any
block size, with every stream longer than one block."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lmaps.formats import truth_file
from lmaps.formats.provenance import Provenance
from lmaps.formats.synth_writer import write_session, write_stream
from lmaps.mapping.shapes import ShapeSpec
from lmaps.simulation.miller import true_readings_and_removal
from lmaps.synthesis import signals
from lmaps.synthesis.config import MillingConfig, Topics, with_overrides
from lmaps.synthesis.milling import block_environment, milling_path
from lmaps.synthesis.milling_stream import milling_stream
from lmaps.synthesis.records import SynthSession
from lmaps.synthesis.streaming import (
    Lowpass,
    NormalisedNoise,
    PairwiseSum,
    SmoothNoise,
    SynthBlock,
    session_stream,
)
from tests.synthesis.conftest import small_milling_config

# exhaustive block-wise == one-shot sweeps; the default suite runs the block-wise paths
# through every step and the sample-data regression (tests/workflow)
pytestmark = pytest.mark.slow

PROV = Provenance(command_line="test", parameters={})
FILES = ("recording.mcap", "audio.flac", "audio.flac.json", "truth.h5")


def same_files(a: Path, b: Path) -> list[str]:
    """Names of the files that differ (or are missing in one of the folders)."""
    names = sorted({p.name for p in a.iterdir()} | {p.name for p in b.iterdir()})
    return [n for n in names if not ((a / n).is_file() and (b / n).is_file()
                                     and (a / n).read_bytes() == (b / n).read_bytes())]


@pytest.fixture
def small_blocks(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every internal block small: force-stamp grid chunks, truth copy slabs."""
    monkeypatch.setattr(signals, "RATE_CHUNK", 20_000)  # 2 s of the 10 kHz rate grid
    monkeypatch.setattr(truth_file, "STAGE_SLAB_BYTES", 16_384)


def counting(stream_blocks: list[SynthBlock]) -> dict[str, int]:
    """How many blocks carry some of each stream."""
    def has(b: SynthBlock, what: str) -> bool:
        x = getattr(b, what)
        return x is not None and (x.t_ns.size if hasattr(x, "t_ns") else x.size) > 0
    return {w: sum(has(b, w) for b in stream_blocks) for w in ("pose", "force", "audio", "labels")}


def test_blockwise_milling_gives_the_one_shot_files(milling: SynthSession, tmp_path: Path,
                                                    small_blocks: None) -> None:
    cfg = small_milling_config()
    write_session(tmp_path / "whole", milling, PROV, Topics())
    blocks: list[SynthBlock] = []
    files = write_stream(tmp_path / "blocks", milling_stream(cfg, 7, block_s=0.37), PROV, Topics(),
                         progress=blocks.append)
    assert [f.name for f in files] == list(FILES)
    assert same_files(tmp_path / "whole", tmp_path / "blocks") == []
    # every stream spread over many blocks (the session lasts about 14 s)
    n = counting(blocks)
    assert len(blocks) > 30 and min(n.values()) >= 5, n
    assert sum(b.audio.size for b in blocks if b.audio is not None) == milling.audio.samples.size
    rows = sum(b.truth["trajectory"]["t_ns"].size for b in blocks)
    assert rows == milling.pose.t_ns.size > 4 * truth_file.STAGE_SLAB_BYTES // 24
    # no staging left behind
    assert sorted(p.name for p in (tmp_path / "blocks").iterdir()) == sorted(FILES)


def test_blockwise_files_do_not_depend_on_the_block_size(tmp_path: Path, small_blocks: None) -> None:
    cfg = with_overrides(small_milling_config(), {"path": {"max_steps": 40},
                                                  "audio": {"file_format": "wav"}})
    for b in (0.05, 1000.0):
        write_stream(tmp_path / str(b), milling_stream(cfg, 3, block_s=b), PROV, Topics(),
                     audio_format="wav")
    assert (tmp_path / "0.05" / "audio.wav").is_file()
    assert same_files(tmp_path / "0.05", tmp_path / "1000.0") == []


@pytest.mark.slow
@pytest.mark.parametrize("block_s", [0.011, 0.5, 2.7])
def test_sample_data_in_blocks_of_any_size(block_s: float, tmp_path: Path) -> None:
    """The sample_data milling recordings, made in blocks of several sizes."""
    from lmaps.workflow.synth import SynthMillingOptions, synth

    here = Path(__file__).resolve().parents[2] / "sample_data"
    for name, seed, kind in (("milling-raster", 1, "raster"), ("milling-brownian", 5, "brownian")):
        synth(SynthMillingOptions(output=tmp_path / name, seed=seed, path=kind,
                                  config=here / "configs" / f"{name}.toml"), block_s=block_s)
        assert same_files(here / name, tmp_path / name) == []


@pytest.mark.parametrize("kind", ["milling", "pivot", "compliance"])
def test_a_whole_session_written_in_blocks_gives_the_same_files(
        kind: str, request: pytest.FixtureRequest, tmp_path: Path, small_blocks: None) -> None:
    s: SynthSession = request.getfixturevalue(kind)
    write_session(tmp_path / "one", s, PROV, Topics())
    write_session(tmp_path / "many", s, PROV, Topics(), block_s=0.21)
    assert len(list(session_stream(s, 0.21).blocks)) > 20
    assert same_files(tmp_path / "one", tmp_path / "many") == []


def test_the_miller_gives_the_same_readings_in_blocks_of_steps() -> None:
    cfg = small_milling_config()
    env = block_environment(cfg)
    path = milling_path(cfg, 7)
    shapes = ShapeSpec(cfg.tool.diameter_mm, cfg.tool.active_diameter_mm)
    for region in ("tool", "active"):
        whole = true_readings_and_removal(env, path, shapes, region, block_steps=path.shape[0])
        parts = true_readings_and_removal(env, path, shapes, region, block_steps=7)
        assert np.array_equal(whole[0], parts[0]) and np.array_equal(whole[1], parts[1])
    assert len(np.unique(whole[0])) > 1  # the path meets material


@pytest.mark.parametrize("n", [0, 5, 8, 127, 128, 129, 1000, 54321, 300_007])
def test_pairwise_sum_is_numpys_sum_to_the_last_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    x = rng.normal(size=n) * 1e3 + 7.0
    acc = PairwiseSum(n)
    i = 0
    while i < n:
        k = int(rng.integers(1, 5000))
        acc.feed(x[i:i + k])
        i += k
    assert acc.value == np.add.reduce(x)


def test_filters_and_noises_in_blocks_are_the_one_shot_ones() -> None:
    from scipy.signal import butter, sosfilt

    def pieces(n: int) -> list[int]:
        return [n // 3, 1, n - n // 3 - 1]

    x = np.random.default_rng(0).normal(size=(5000, 3))
    lp = Lowpass(1e-3, 0.02)
    assert np.array_equal(np.concatenate([lp(x[:1234]), lp(x[1234:])]), signals.lowpass(x, 1e-3, 0.02))

    n = 20_000
    sm = SmoothNoise(n, 1e-3, 0.015, r1 := np.random.default_rng(1))
    got = np.concatenate([sm(k) for k in pieces(n)])
    ref = signals.smooth_noise(n, 1e-3, 0.015, r2 := np.random.default_rng(1))
    assert np.array_equal(got, ref) and r1.random() == r2.random()

    sos = butter(4, [80.0, 1500.0], btype="bandpass", fs=44100, output="sos")

    def make():  # type: ignore[no-untyped-def]
        zi = np.zeros((sos.shape[0], 2))

        def filt(v):  # type: ignore[no-untyped-def]
            nonlocal zi
            y, zi = sosfilt(sos, v, zi=zi)
            return y
        return filt

    nn = NormalisedNoise(n, make, r1 := np.random.default_rng(2), block=3000)
    got = np.concatenate([nn(k) for k in pieces(n)])
    w = (r2 := np.random.default_rng(2)).normal(0.0, 1.0, n)
    y = sosfilt(sos, w)
    assert np.array_equal(got, y / max(float(np.std(y)), 1e-12)) and r1.random() == r2.random()


def test_force_stamps_chunk_by_chunk_are_the_one_shot_stamps(monkeypatch: pytest.MonkeyPatch) -> None:
    ref = signals.varying_rate_stamps(0, 30 * signals.NS, 25.0, 200.0, 0.4, 0.3,
                                      np.random.default_rng(4))
    monkeypatch.setattr(signals, "RATE_CHUNK", 999)
    gen = signals.VaryingRateStamps(0, 30 * signals.NS, 25.0, 200.0, 0.4, 0.3,
                                    np.random.default_rng(4))
    parts = list(gen.chunks(batch=17))
    assert len(parts) > 100 and gen.count == ref.size
    assert np.array_equal(np.concatenate(parts), ref)


def test_default_config_milling_stream_matches_its_session_truth() -> None:
    """The truth that is not written block by block (intervals, path, attrs) is the same."""
    from lmaps.synthesis.milling import milling_session

    cfg = with_overrides(MillingConfig(), {"path": {"max_steps": 30}})
    s = milling_session(cfg, 2)
    st = milling_stream(cfg, 2, block_s=0.5)
    blocks = list(st.blocks)
    t = st.finish()
    assert t.attrs == s.truth.attrs
    for k, iv in s.truth.intervals.items():
        got = t.intervals[k]
        assert np.array_equal(got.t_start_ns, iv.t_start_ns) and np.array_equal(got.codes, iv.codes)
        assert np.array_equal(got.t_end_ns, iv.t_end_ns)
    force = np.concatenate([b.force.force for b in blocks if b.force is not None])
    assert s.force is not None and np.array_equal(force, s.force.force)
    lt = np.concatenate([b.force_log_time_ns for b in blocks if b.force_log_time_ns is not None])
    assert s.force_log_time_ns is not None and np.array_equal(lt, s.force_log_time_ns)


def test_the_synth_step_reports_progress_block_by_block(tmp_path: Path) -> None:
    import contextlib
    from collections.abc import Callable, Iterator

    from lmaps.workflow.synth import SynthMillingOptions, synth

    seen: list[tuple[str, float | None]] = []
    steps: list[float] = []

    class Recorder:
        @contextlib.contextmanager
        def task(self, description: str, total: float | None) -> Iterator[Callable[[float], None]]:
            seen.append((description, total))
            yield steps.append

    r = synth(SynthMillingOptions(output=tmp_path / "m", seed=2, sets=("path.max_steps=20",)),
              Recorder(), block_s=2.0)
    assert [f.name for f in r.files] == list(FILES)
    assert seen[0][0] == "synth milling" and seen[0][1] == len(steps) > 3
