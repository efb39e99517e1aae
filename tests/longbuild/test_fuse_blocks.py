"""Fusion over timelines read in blocks equals the fusion of the whole timelines: tiny
blocks, duplicate time stamps, an audio offset, holds, median smoothing, an empty source."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest

from lmaps.formats.provenance import Provenance
from lmaps.formats.timeline_file import read_timeline, write_timeline
from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, fuse, fuse_blocks
from lmaps.sensing.timeline import Timeline
from lmaps.workflow.classify_fuse import FuseOptions, fuse_timelines
from lmaps.workflow.classify_inputs import counts_of

# exhaustive block-wise == one-shot sweeps; the default suite runs the block-wise paths
# through every step and the sample-data regression (tests/workflow)
pytestmark = pytest.mark.slow

FORCE = ("unknown", "off", "air", "bone", "dura")
AUDIO = ("unknown", "motion", "milling", "bone", "resonance")


def timeline(rng: np.random.Generator, n: int, names: tuple[str, ...], gap_at: int | None = None) -> Timeline:
    t = np.sort(rng.integers(0, 3 * 10**9, n)).astype(np.int64)
    if n > 20:
        t[5:9] = t[5]
    if gap_at is not None:
        t[gap_at:] += 2 * 10**9
    return Timeline(t, rng.integers(0, len(names), n).astype(np.int16), rng.random(n).astype(np.float32), names)


def blocks(tl: Timeline, n: int) -> Iterator[Timeline]:
    for lo in range(0, tl.t_ns.size, n):
        yield Timeline(tl.t_ns[lo:lo + n], tl.codes[lo:lo + n], tl.score[lo:lo + n], tl.names)


def joined(parts: list[Timeline], names: tuple[str, ...]) -> Timeline:
    if not parts:
        return Timeline(np.zeros(0, np.int64), np.zeros(0, np.int16), np.zeros(0, np.float32), names)
    return Timeline(np.concatenate([p.t_ns for p in parts]), np.concatenate([p.codes for p in parts]),
                    np.concatenate([p.score for p in parts]), names)


@pytest.mark.parametrize("smooth", [1, 3, 7])
@pytest.mark.parametrize(("nf", "na"), [(1, 1), (2, 5), (3, 64), (1000, 1000)])
@pytest.mark.parametrize("offset", [0.0, 0.35])
def test_fused_blocks_equal_the_fused_whole(smooth: int, nf: int, na: int, offset: float) -> None:
    rng = np.random.default_rng(nf * 7 + na)
    ft, at = timeline(rng, 300, FORCE), timeline(rng, 200, AUDIO, gap_at=120)
    kw = {"hold_s": 0.05, "offsets_s": [0.0, offset], "smooth": smooth}
    whole = fuse([ft, at], [FORCE_TO_MAP, AUDIO_TO_MAP], **kw)  # type: ignore[arg-type]
    parts = list(fuse_blocks([blocks(ft, nf), blocks(at, na)], [FORCE, AUDIO], [FORCE_TO_MAP, AUDIO_TO_MAP],
                             **kw))  # type: ignore[arg-type]
    got = joined(parts, whole.names)
    np.testing.assert_array_equal(got.t_ns, whole.t_ns)
    np.testing.assert_array_equal(got.codes, whole.codes)
    np.testing.assert_array_equal(got.score, whole.score)
    assert got.names == whole.names


def test_fusion_with_an_empty_or_short_source() -> None:
    rng = np.random.default_rng(1)
    ft = timeline(rng, 50, FORCE)
    for at in (Timeline(np.zeros(0, np.int64), np.zeros(0, np.int16), np.zeros(0, np.float32), AUDIO),
               timeline(rng, 3, AUDIO)):
        for smooth in (1, 5, 101):
            whole = fuse([ft, at], [FORCE_TO_MAP, AUDIO_TO_MAP], smooth=smooth)
            got = joined(list(fuse_blocks([blocks(ft, 4), blocks(at, 2)], [FORCE, AUDIO],
                                          [FORCE_TO_MAP, AUDIO_TO_MAP], smooth=smooth)), whole.names)
            np.testing.assert_array_equal(got.t_ns, whole.t_ns)
            np.testing.assert_array_equal(got.codes, whole.codes)
            np.testing.assert_array_equal(got.score, whole.score)


@pytest.mark.parametrize(("n", "block"), [(300, 7), (300, None), (20, 3)])
def test_the_fuse_step_writes_the_file_of_the_whole_timelines(tmp_path: Path, n: int, block: int | None) -> None:
    rng = np.random.default_rng(n)
    ft, at = timeline(rng, n, FORCE), timeline(rng, n // 2, AUDIO)
    prov = Provenance.capture({}, [], "test")
    write_timeline(tmp_path / "f.h5", ft, "force", prov)
    write_timeline(tmp_path / "a.h5", at, "audio", prov)
    o = FuseOptions(tmp_path / "f.h5", tmp_path / "a.h5", tmp_path / "fused.h5", smooth=5, audio_offset=0.01)
    r = fuse_timelines(o, block=block)
    whole = fuse([ft, at], [FORCE_TO_MAP, AUDIO_TO_MAP], smooth=5, offsets_s=[0.0, 0.01])
    write_timeline(tmp_path / "ref.h5", whole, "fused", prov)
    got, want = read_timeline(tmp_path / "fused.h5"), read_timeline(tmp_path / "ref.h5")
    assert got.sensor == want.sensor == "fused" and got.timeline.names == want.timeline.names
    for k in ("t_ns", "codes", "score"):
        np.testing.assert_array_equal(getattr(got.timeline, k), getattr(want.timeline, k))
    assert r.results == len(whole) and r.counts == counts_of(whole)
    with h5py.File(tmp_path / "fused.h5") as a, h5py.File(tmp_path / "ref.h5") as b:
        for k in ("t_ns", "label", "score"):
            assert dict(a["timeline"][k].attrs) == dict(b["timeline"][k].attrs)
            assert a["timeline"][k].dtype == b["timeline"][k].dtype
            assert (a["timeline"][k].compression is None) == (b["timeline"][k].compression is None)
