"""Audio read in blocks gives the numbers of the whole track: features, classification,
the session plot's level, the stream command's blocks."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from lmaps.formats.plot_session import audio_level_db
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, audio_track, write_session
from lmaps.sensing.classifiers import AudioClassifier
from lmaps.sensing.features import AudioFeatureConfig, Features, audio_features, iter_audio_features
from lmaps.sensing.timeline import Intervals
from lmaps.types import AudioLog, ForceLog

# exhaustive block-wise == one-shot sweeps; the default suite runs the block-wise paths
# through every step and the sample-data regression (tests/workflow)
pytestmark = pytest.mark.slow

T0 = 1_700_000_000_000_000_000


@dataclass(frozen=True)
class Blocks:
    """A track handed out in blocks of the given sizes (cycled)."""

    log: AudioLog
    sizes: tuple[int, ...]

    @property
    def sample_rate(self) -> int:
        return self.log.sample_rate

    @property
    def t0_ns(self) -> int:
        return self.log.t0_ns

    @property
    def n_samples(self) -> int:
        return int(self.log.samples.size)

    def blocks(self) -> Iterator[np.ndarray]:
        i, k = 0, 0
        x = self.log.samples
        while i < x.size:
            n = self.sizes[k % len(self.sizes)]
            yield x[i:i + n]
            i, k = i + n, k + 1


def track(n: int = 60_000, rate: int = 44100, nan: bool = True, seed: int = 0) -> AudioLog:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    x = (0.3 * np.sin(2 * np.pi * (300 + 2000 * (t > t[-1] / 2)) * t)
         + 0.05 * rng.standard_normal(n)).astype(np.float32)
    x[n // 3: n // 3 + 40] = 1.0  # clipped frames
    if nan:
        x[n // 5] = np.nan  # invalid frames
    return AudioLog(x, rate, T0)


def assert_same_features(a: Features, b: Features) -> None:
    for name in ("t_ns", "t_from_ns", "t_to_ns", "values", "valid", "clipped"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    assert a.columns == b.columns


CONFIGS = [AudioFeatureConfig(), AudioFeatureConfig(frame=512, hop=160, bands=0, log=False, window="hann"),
           AudioFeatureConfig(frame=64, hop=100, bands=8)]


@pytest.mark.parametrize("cfg", CONFIGS)
@pytest.mark.parametrize("sizes", [(1,), (511, 513, 7), (4096,), (100_000,)])
def test_features_over_blocks_equal_the_whole_track(cfg: AudioFeatureConfig, sizes: tuple[int, ...]) -> None:
    log = track(6000 if sizes == (1,) else 60_000)
    whole = audio_features(log, cfg)
    assert len(whole) > 10
    assert_same_features(audio_features(Blocks(log, sizes), cfg), whole)
    # several groups of frames (block=7): the groups of the one-shot path, one by one
    parts = list(iter_audio_features(Blocks(log, sizes), cfg, block=7))
    once = list(iter_audio_features(log, cfg, block=7))
    assert len(parts) == len(once) > 1
    for p, q in zip(parts, once, strict=True):
        assert_same_features(p, q)


def test_short_and_empty_tracks() -> None:
    for n in (0, 100, 511, 512, 513):
        log = track(n, nan=False) if n else AudioLog(np.zeros(0, np.float32), 44100, T0)
        assert_same_features(audio_features(Blocks(log, (50,))), audio_features(log))


def test_another_rate_is_resampled_as_the_whole_track() -> None:
    log = track(48_000 // 2, rate=48_000)
    cfg = AudioFeatureConfig()
    assert_same_features(audio_features(Blocks(log, (1000, 333)), cfg), audio_features(log, cfg))
    with pytest.raises(Exception, match="48000 Hz but the features need 44100 Hz"):
        audio_features(Blocks(log, (1000,)), AudioFeatureConfig(resample=False))


def _classifier() -> AudioClassifier:
    log = track(80_000, nan=False, seed=1)
    half = T0 + (40_000 * 10**9) // 44100
    truth = Intervals(np.array([T0, half]), np.array([half, T0 + 10**10]), np.array([0, 1], np.int16),
                      ("low", "high"))
    clf, _ = AudioClassifier.train([log], [truth], k=3)
    return clf


def test_classifying_blocks_of_a_session_equals_classifying_the_whole_track(tmp_path: Path) -> None:
    clf = _classifier()
    log = track(90_000, seed=2)
    path = tmp_path / "s.h5"
    write_session(path, Session(audio=log), Provenance(command_line="test"), chunk_bytes=4096)
    tr = audio_track(path)
    assert tr is not None
    whole = clf.classify(log)
    for got in (clf.classify(tr), clf.classify(Blocks(log, (777, 12_345)))):
        for name in ("t_ns", "codes", "score"):
            assert getattr(got, name).tobytes() == getattr(whole, name).tobytes(), name
        assert got.names == whole.names
    assert len(set(whole.codes.tolist())) > 1


@pytest.mark.parametrize("block", [1, 4409, 4410, 4411, 1 << 18])
def test_the_session_plot_level_over_blocks(block: int) -> None:
    log = track(400_000 if block > 1 else 30_000)
    t_ref, db_ref = audio_level_db(log, block=10**9)  # one reshape of the whole track
    t, db = audio_level_db(log, block=block)
    np.testing.assert_array_equal(t, t_ref)
    assert db.tobytes() == db_ref.tobytes()
    t2, db2 = audio_level_db(Blocks(log, (block, 3 * block + 1)))
    np.testing.assert_array_equal(t2, t_ref)
    assert db2.tobytes() == db_ref.tobytes()


def test_the_stream_command_sends_a_session_in_blocks_of_its_chunk(tmp_path: Path) -> None:
    from lmaps.workflow.classify_stream import _file_blocks

    log = track(10_000, nan=False)
    path = tmp_path / "s.h5"
    write_session(path, Session(audio=log), Provenance(command_line="test"), chunk_bytes=1000)
    blocks, rate, t0 = _file_blocks(path, 512)
    got = list(blocks)
    assert (rate, t0) == (44100, T0)
    assert [b.size for b in got] == [512] * (10_000 // 512) + [10_000 % 512]
    np.testing.assert_array_equal(np.concatenate(got), log.samples)


@pytest.mark.parametrize("rate", [48_000, 22_050, 16_000, 96_000])
@pytest.mark.parametrize("sizes", [(100_000,), (4096, 999), (700,)])
def test_resampling_over_blocks_gives_the_samples_of_the_whole_track(rate: int, sizes: tuple[int, ...]) -> None:
    from lmaps.sensing.features import _Resampled, prepare_audio

    log = track(30_011, rate=rate)  # with a NaN: kept where the whole-track path puts it
    cfg = AudioFeatureConfig()
    whole = prepare_audio(log, cfg)
    got = np.concatenate(list(_Resampled(Blocks(log, sizes), 44100).blocks()))
    assert got.dtype == whole.dtype and got.shape == whole.shape
    assert got.tobytes() == whole.tobytes()
    assert np.isnan(got).sum() == 1


def test_resampling_short_tracks() -> None:
    from lmaps.sensing.features import _Resampled, prepare_audio

    for n in (0, 1, 5, 100, 2000):
        log = track(n, rate=48_000, nan=False) if n else AudioLog(np.zeros(0, np.float32), 48_000, T0)
        whole = prepare_audio(log, AudioFeatureConfig())
        parts = list(_Resampled(Blocks(log, (3,)), 44100).blocks())
        got = np.concatenate(parts) if parts else np.zeros(0, np.float32)
        assert got.tobytes() == whole.tobytes(), n


@pytest.mark.parametrize("cfg", CONFIGS)
def test_frames_computed_a_few_at_a_time_come_out_in_the_one_shot_groups(cfg: AudioFeatureConfig) -> None:
    from lmaps.sensing.features import _stream_features

    log = track(60_000)
    once = list(iter_audio_features(log, cfg, block=10))
    for sub in (1, 3, 10, 64):
        got = list(_stream_features(Blocks(log, (997, 5000)), cfg, 10, sub))
        assert [len(f) for f in got] == [len(f) for f in once]
        for p, q in zip(got, once, strict=True):
            assert_same_features(p, q)


@dataclass(frozen=True)
class ForceParts:
    log: ForceLog
    size: int

    @property
    def length(self) -> int:
        return int(self.log.t_ns.size)

    def blocks(self) -> Iterator[ForceLog]:
        lg = self.log
        for i in range(0, lg.t_ns.size, self.size):
            yield ForceLog(lg.t_ns[i:i + self.size], lg.force[i:i + self.size], lg.torque[i:i + self.size])


@pytest.mark.parametrize(("n", "size"), [(n, size) for n in (5, 20_000, 20_001, 123_457)
                                          for size in (1, 999, 1 << 16, 10**6) if size > 1 or n < 50_000])
def test_the_session_plot_force_curves_over_blocks(n: int, size: int) -> None:
    from lmaps.formats.plot_session import force_curves

    rng = np.random.default_rng(n)
    log = ForceLog(T0 + np.cumsum(rng.integers(1, 10**7, n)).astype(np.int64), rng.normal(size=(n, 3)),
                   rng.normal(size=(n, 3)))
    whole = force_curves(log, T0 - 5)
    got = force_curves(ForceParts(log, size), T0 - 5)
    for (a, b), (c, d) in zip(whole, got, strict=True):
        assert a.tobytes() == c.tobytes() and b.tobytes() == d.tobytes()
    assert whole[0][0].size == (n if n <= 20_000 else 2 * (n // -(-n // 10_000)))


def test_session_plot_of_a_session_read_in_blocks(tmp_path: Path) -> None:
    """The figure's curves from the file's blocks are those of the whole logs."""
    import matplotlib

    matplotlib.use("Agg")
    from lmaps.formats.plot_session import session_figure
    from lmaps.workflow.plots import SessionPlotOptions, session_plot

    rng = np.random.default_rng(4)
    n = 70_001
    force = ForceLog(T0 + np.arange(n, dtype=np.int64) * 10**6, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    audio = track(300_000)
    path = tmp_path / "s.h5"
    write_session(path, Session(force=force, audio=audio), Provenance(command_line="test"), chunk_bytes=4096)
    res = session_plot(SessionPlotOptions(session=path, output=tmp_path / "p.png"))
    assert res.t0_ns == T0 and (tmp_path / "p.png").stat().st_size > 0
    fig = session_figure(t0_ns=T0, force=force, audio=audio)
    from lmaps.workflow.plots import _SessionForce

    fig2 = session_figure(t0_ns=T0, force=_SessionForce(path, n), audio=audio_track(path))
    for ax, ax2 in zip(fig.axes, fig2.axes, strict=True):
        for line, line2 in zip(ax.get_lines(), ax2.get_lines(), strict=True):
            assert np.asarray(line.get_xdata()).tobytes() == np.asarray(line2.get_xdata()).tobytes()
            assert np.asarray(line.get_ydata()).tobytes() == np.asarray(line2.get_ydata()).tobytes()
