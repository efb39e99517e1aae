"""``lmaps build`` reads its inputs in blocks: the map file equals the one written from the
whole logs at once, whatever the block size, and a defect deep in a stream is refused with
the message (and sample number) of the whole-stream reader."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from lmaps.building.build import build_map
from lmaps.building.tips import TipOptions
from lmaps.errors import FormatError
from lmaps.formats.compliance_file import write_compliance
from lmaps.formats.map_file import read_map, read_timeline, write_map
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, read_session, write_session
from lmaps.formats.timeline_file import write_timeline
from lmaps.workflow.build import BuildOptions, build
from tests.longbuild.test_blockwise_build import COMP, TOOL, recording

# exhaustive block-wise == one-shot sweeps; the default suite runs the block-wise paths
# through every step and the sample-data regression (tests/workflow)
pytestmark = pytest.mark.slow


@pytest.fixture
def inputs(tmp_path: Path) -> dict[str, Path]:
    poses, force, tl = recording()
    prov = Provenance.capture({}, [], "test")
    paths = {"session": tmp_path / "s.h5", "classes": tmp_path / "c.h5", "compliance": tmp_path / "k.h5"}
    write_session(paths["session"], Session(force=force, pose=poses), prov)
    write_timeline(paths["classes"], tl, "force", prov)
    write_compliance(paths["compliance"], COMP, prov)
    return paths


def options(p: dict[str, Path], out: Path, **kw: object) -> BuildOptions:
    return BuildOptions(session=p["session"], classes=p["classes"], output=out, compliance=p["compliance"],
                        tip_offset=tuple(TOOL.tip_offset_mm.tolist()), tool_diameter=1.5, active_diameter=2.0,
                        trim=True, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("block", [16, None])
def test_the_map_file_equals_the_one_written_from_the_whole_logs(inputs: dict[str, Path], tmp_path: Path,
                                                                 block: int | None) -> None:
    out = tmp_path / f"m{block}.h5"
    r = build(options(inputs, out), block=block)
    sess = read_session(inputs["session"])
    tl = recording()[2]
    whole = build_map(sess.require("pose"), tl, TOOL, sensor="force", force=sess.require("force"), compliance=COMP,
                      settings=read_map(out).map.settings, voxel_mm=0.5, tip_options=TipOptions(drop_uncovered=True))
    ref = tmp_path / "ref.h5"
    write_map(ref, whole.map, Provenance.capture({}, [], "test"), None, {
        "t_ns": whole.tips.t_ns, "times_s": whole.times_s, "positions_mm": whole.tips.tips_mm,
        "directions": whole.tips.directions, "labels": whole.labels, "deflection_mm": whole.tips.deflection_mm,
    }, t0_ns=whole.t0_ns, clock="recording")
    got, want = read_map(out), read_map(ref)
    assert got.map.histories().equals(want.map.histories()) and got.map.report == want.map.report
    assert (got.t0_ns, got.clock, got.map.grid) == (want.t0_ns, want.clock, want.map.grid)
    a, b = read_timeline(out), read_timeline(ref)
    assert list(a) == list(b)
    for k in a:
        assert a[k].dtype == b[k].dtype
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert r.entries == whole.tips.t_ns.size and r.dropped_uncovered == whole.tips.uncovered
    assert r.deflection_mm_max == float(np.linalg.norm(whole.tips.deflection_mm, axis=1).max())
    assert r.runs == whole.map.histories().n_runs


@pytest.mark.parametrize("block", [16, None])
def test_votes_counted_while_building_are_those_of_the_map_timeline(inputs: dict[str, Path], tmp_path: Path,
                                                                     block: int | None) -> None:
    # ``lmaps build --votes``: the votes stored in the map equal those counted afterwards from
    # its /timeline, block by block or whole; the histories are the map without --votes'
    from lmaps.formats.map_file import read_votes
    from lmaps.mapping.votes import count_votes

    out, plain = tmp_path / "v.h5", tmp_path / "p.h5"
    build(options(inputs, out, votes=True), block=block)
    build(options(inputs, plain), block=block)
    got, m = read_votes(out), read_map(out).map
    assert got is not None and read_votes(plain) is None
    assert read_map(plain).map.histories().equals(m.histories())
    tl = read_timeline(out)
    want = count_votes(m.stencils, len(m.labels.names), tl["labels"], tl["positions_mm"], tl["directions"])
    assert got.entries == tl["labels"].size and got.counts.sum() > 0
    np.testing.assert_array_equal(got.counts, want.counts)
    np.testing.assert_array_equal(got.cut_reading, want.cut_reading)
    np.testing.assert_array_equal(got.seen, want.seen)


@pytest.mark.parametrize(("dataset", "row", "value", "message"), [
    ("pose/position", 250, np.nan, "pose position: non-finite value (NaN or inf) at sample 250"),
    ("pose/orientation", 123, 2.0, "pose orientation: quaternion 123 has norm"),
    ("pose/t_ns", 200, 0, "pose: time stamps go backwards at sample 200"),
    ("force/force", 240, np.inf, "force: non-finite value (NaN or inf) at sample 240"),
])
def test_a_defect_deep_in_a_stream_is_refused_as_by_read_session(inputs: dict[str, Path], tmp_path: Path,
                                                                  dataset: str, row: int, value: float,
                                                                  message: str) -> None:
    with h5py.File(inputs["session"], "r+") as f:
        ds = f[dataset]
        x = np.array(ds[row : row + 1])
        x[...] = value
        ds[row : row + 1] = x
    with pytest.raises(FormatError) as whole:
        read_session(inputs["session"])
    assert message in str(whole.value)
    out = tmp_path / "m.h5"
    with pytest.raises(FormatError) as blocks:
        build(options(inputs, out), block=16)
    assert str(blocks.value) == str(whole.value)
    assert not out.exists() and list(tmp_path.glob(".m.h5*")) == []
