"""Force and pose topics written chunk by chunk: the same session, warnings and refusals as
checking and converting the whole stream (NaN, duplicates, time going backwards, stamps all
zero, bad quaternions, the fast MCAP path giving up part way), every defect placed over
block and chunk edges."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lmaps.errors import FormatError, InputError
from lmaps.formats import mcap_fast, ros_streams
from lmaps.formats.ingest import IngestOptions, ingest, ingest_to
from lmaps.formats.mcap_writer import Ros2McapWriter
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import write_session
from tests.longrec.common import assert_same_datasets

# exhaustive block-wise == one-shot sweeps; the default suite runs the block-wise paths
# through every step and the sample-data regression (tests/workflow)
pytestmark = pytest.mark.slow

T0 = 1_700_000_000_000_000_000
N = 300
PROV = Provenance(command_line="lmaps ingest (test)")


def streams(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(N, dtype=np.int64) * 4_000_000 + rng.integers(0, 1000, N)
    return (t, rng.normal(0, 5, (N, 3)), rng.normal(0, 0.2, (N, 3)), rng.uniform(-0.3, 0.3, (N, 3)),
            Rotation.random(N, random_state=seed).as_quat())


def write(path: Path, t: np.ndarray, f: np.ndarray, tq: np.ndarray, p: np.ndarray, q: np.ndarray, *,
          log_t: np.ndarray | None = None, frames: tuple[str, str] = ("ft", "ft")) -> None:
    with Ros2McapWriter(path, chunk_size=1024, length_unit="m") as w:  # type: ignore[arg-type]
        for i in range(0, N, 30):
            s = slice(i, i + 30)
            lt = None if log_t is None else log_t[s]
            w.write_wrench("/ft", t[s], f[s], tq[s], frame_id=frames[i >= N // 2], log_time_ns=lt)
            w.write_pose("/pose", t[s], p[s], q[s], log_time_ns=lt)


def nan_force(t, f, tq, p, q):  # type: ignore[no-untyped-def]
    f[17, 1] = np.nan
    f[200, 0] = np.inf
    return t, f, tq, p, q


def duplicates(t, f, tq, p, q):  # type: ignore[no-untyped-def]
    for i in (15, 16, 31, 32, 33, 150):  # runs over the 16-message blocks and the chunks
        t[i + 1], f[i + 1], tq[i + 1] = t[i], f[i], tq[i]
        p[i + 1], q[i + 1] = p[i], q[i]
    return t, f, tq, p, q


def backwards(t, f, tq, p, q):  # type: ignore[no-untyped-def]
    t[[160, 161]] = t[[161, 160]]
    return t, f, tq, p, q


def backwards_at_a_block_edge(t, f, tq, p, q):  # type: ignore[no-untyped-def]
    t[[31, 32]] = t[[32, 31]]
    return t, f, tq, p, q


def nan_and_backwards(t, f, tq, p, q):  # type: ignore[no-untyped-def]
    t[[20, 21]] = t[[21, 20]]
    f[250, 2] = np.nan
    return t, f, tq, p, q


def zero_stamps(t, f, tq, p, q):  # type: ignore[no-untyped-def]
    return np.zeros_like(t), f, tq, p, q


def zero_stamps_first(t, f, tq, p, q):  # type: ignore[no-untyped-def]
    t[:70] = 0
    return t, f, tq, p, q


def bad_quaternion(t, f, tq, p, q):  # type: ignore[no-untyped-def]
    q[170] *= 1.5
    return t, f, tq, p, q


CASES: dict[str, Callable[..., tuple[np.ndarray, ...]]] = {
    "clean": lambda *a: a, "nan": nan_force, "duplicates": duplicates, "backwards": backwards,
    "backwards_at_a_block_edge": backwards_at_a_block_edge, "nan_and_backwards": nan_and_backwards,
    "zero_stamps": zero_stamps, "zero_stamps_first": zero_stamps_first, "bad_quaternion": bad_quaternion,
}


def outcome(run: Callable[[], object]) -> tuple[str, object]:
    try:
        got = run()
    except (InputError, FormatError) as err:
        return type(err).__name__, str(err)
    return "ok", got


def compare(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, src: Path, **opts: object) -> str:
    """Ingest ``src`` whole and chunk-wise; the same outcome (refusal, or datasets and warnings)."""
    o = IngestOptions(**opts)  # type: ignore[arg-type]
    once, blocks = tmp_path / "once.h5", tmp_path / "blocks.h5"

    def whole() -> list[str]:
        res = ingest([src], o)
        write_session(once, res.session, PROV)
        return res.warnings

    a = outcome(whole)
    monkeypatch.setattr(ros_streams, "BLOCK", 16)
    b = outcome(lambda: ingest_to(blocks, [src], o, lambda c: PROV, chunk_bytes=256).warnings)
    monkeypatch.undo()
    assert a == b
    if a[0] == "ok":
        assert_same_datasets(once, blocks, provenance=True)
    else:
        assert not blocks.exists()
    once.unlink(missing_ok=True)
    blocks.unlink(missing_ok=True)
    return a[0]


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("case", list(CASES))
def test_streamed_force_and_pose_checks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, case: str,
                                        fast: bool) -> None:
    src = tmp_path / "r.mcap"
    data = streams()
    log_t = data[0].copy()  # log times in order: the header stamps carry the defects
    write(src, *CASES[case](*data), log_t=log_t)
    if not fast:
        monkeypatch.setattr(mcap_fast, "ENABLED", False)
    got = compare(tmp_path, monkeypatch if fast else pytest.MonkeyPatch(), src)
    assert got == ("ok" if case in ("clean", "duplicates", "zero_stamps", "zero_stamps_first") else "InputError")
    if case == "nan":
        assert compare(tmp_path, pytest.MonkeyPatch(), src, drop_nonfinite=True) == "ok"
    if case == "zero_stamps":
        assert compare(tmp_path, pytest.MonkeyPatch(), src, time="log") == "ok"


def test_the_fast_path_giving_up_part_way_starts_over(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Another frame id from half way (the fast path refuses the topic after writing half of
    it) and log times out of order across chunks (rosbags merges them by log time)."""
    t, f, tq, p, q = streams(1)
    src = tmp_path / "frames.mcap"
    write(src, t, f, tq, p, q, frames=("a", "b"))
    assert compare(tmp_path, monkeypatch, src) == "ok"
    rng = np.random.default_rng(3)
    src = tmp_path / "jitter.mcap"
    write(src, t, f, tq, p, q, log_t=t + rng.integers(0, 40_000_000, N))
    assert compare(tmp_path, monkeypatch, src) == "InputError"  # header stamps backwards in log order
    assert compare(tmp_path, monkeypatch, src, time="log") == "ok"
    res = ingest_to(tmp_path / "s.h5", [src], IngestOptions(time="log"), lambda c: PROV)
    assert res.written == {"force": N, "pose": N} and res.session.force is None
    assert res.stats["/ft"]["mcap_fast_messages"] == 0  # the fast path gave up: rosbags read it
    assert ingest([src], IngestOptions(time="log")).stats["/ft"]["mcap_fast_messages"] == N


def test_sort_time_reads_force_and_pose_whole(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = tmp_path / "r.mcap"
    data = streams()
    log_t = data[0].copy()
    write(src, *backwards(*data), log_t=log_t)
    assert compare(tmp_path, monkeypatch, src, strict_time=False) == "ok"
