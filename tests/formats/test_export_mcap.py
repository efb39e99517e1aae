"""The Foxglove replay (.mcap) read back with the mcap reader and the protobuf decoder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError
from lmaps.formats.export_mcap import EMPTY_ALPHA, TOPICS, write_mcap
from lmaps.formats.export_request import ExportRequest
from lmaps.mapping.grid import Grid
from lmaps.mapping.views import project
from lmaps.mapping.voxel_map import VoxelMap

T0_NS = 1_700_000_000_250_000_000
VOXEL = 1.0
ORIGIN = (-2.0, 1.0, 0.5)


def timeline(n: int = 240) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A raster descending through layers: empty above z=9, bone 6-9, dura below (mm)."""
    s = np.arange(n) * 0.4
    line, along = np.divmod(s, 10.0)
    x = ORIGIN[0] + 3 + np.where(line % 2 == 0, along, 10.0 - along)
    y = ORIGIN[1] + 3 + (line % 4) * 2.0
    z = ORIGIN[2] + 12 - line * 0.8
    p = np.column_stack([x, y, z])
    lab = np.where(z > ORIGIN[2] + 9, 1, np.where(z > ORIGIN[2] + 6, 2, 3))
    return lab.astype(np.int64), np.arange(n) / 20.0, p


@pytest.fixture(scope="module")
def built() -> tuple[VoxelMap, np.ndarray, np.ndarray, np.ndarray]:
    lab, t, p = timeline()
    m = VoxelMap(Grid(ORIGIN, VOXEL, (18, 16, 16)))
    m.insert_batch(lab, t, p, np.gradient(p, axis=0))
    return m, lab, t, p


def request_of(path: Path, built: Any, **kw: Any) -> ExportRequest:
    m, lab, t, p = built
    args: dict[str, Any] = {
        "path": path, "map": m, "frame_times_s": np.array([-1.0, 0.0, 2.5, 6.01, 12.0]),
        "frame_id": "base", "t0_ns": T0_NS, "clock": "ros", "tool_t_s": t, "tool_mm": p,
        "tool_labels": lab.astype(np.uint8), "tool_diameter_mm": 3.0,
    }
    args.update(kw)
    return ExportRequest(**args)


def read_all(path: Path) -> tuple[dict[str, list[tuple[Any, Any, Any]]], dict[str, dict[str, str]]]:
    """topic -> [(schema, message record, decoded)] and the metadata records."""
    out: dict[str, list[tuple[Any, Any, Any]]] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        proto = [TOPICS["map"], TOPICS["tf"], TOPICS["tool"]]
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=proto, log_time_order=True):
            out.setdefault(channel.topic, []).append((schema, message, decoded))
        for schema, channel, message in reader.iter_messages(topics=[TOPICS["label"]], log_time_order=True):
            assert channel.message_encoding == "json" and schema is not None
            out.setdefault(channel.topic, []).append((schema, message, json.loads(message.data)))
        meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
    return out, meta


def grid_cells(msg: Any) -> np.ndarray:
    """(nx, ny, nz, 5) uint8 cells of a decoded VoxelGrid (data in Z-Y-X order)."""
    nx, ny, stride = msg.column_count, msg.row_count, msg.cell_stride
    assert msg.row_stride == nx * stride and msg.slice_stride == nx * ny * stride
    nz = len(msg.data) // msg.slice_stride
    cells = np.frombuffer(msg.data, np.uint8).reshape(nz, ny, nx, stride)
    return cells.transpose(2, 1, 0, 3)


def full_labels(msg: Any, grid: Grid, rot: np.ndarray | None = None, trans: np.ndarray | None = None) -> np.ndarray:
    """The decoded grid's label field placed back into the map's (nx, ny, nz) grid."""
    fields = {f.name: f.offset for f in msg.fields}
    cells = grid_cells(msg)
    corner = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z]) * 1000.0
    if rot is not None and trans is not None:
        corner = rot.T @ (corner - trans)
    lo = np.rint((corner - grid.origin) / grid.voxel_mm).astype(int)
    assert np.allclose(lo * grid.voxel_mm + grid.origin, corner, atol=1e-6)
    out = np.zeros(grid.shape, np.uint8)
    n = cells.shape[:3]
    out[lo[0] : lo[0] + n[0], lo[1] : lo[1] + n[1], lo[2] : lo[2] + n[2]] = cells[..., fields["label"]]
    return out


def test_mcap_replays_the_map_as_of_each_frame(tmp_path: Path, built: Any) -> None:
    m, lab, t, p = built
    req = request_of(tmp_path / "replay.mcap", built)
    summary = write_mcap(req)
    assert summary.frames == 5 and summary.files == (str(req.path),)
    assert summary.bytes == req.path.stat().st_size
    topics, meta = read_all(req.path)
    assert set(topics) == set(TOPICS.values())
    schemas = {k: {s.name for s, _, _ in v} for k, v in topics.items()}
    assert schemas == {
        "/lmaps/map": {"foxglove.VoxelGrid"}, "/tf": {"foxglove.FrameTransform"},
        "/lmaps/tool": {"foxglove.SceneUpdate"}, "/lmaps/label": {"lmaps.Label"},
    }
    h = m.histories()
    frames = topics["/lmaps/map"]
    assert len(frames) == 5
    for (_, rec, msg), ft in zip(frames, req.frame_times_s, strict=True):
        ns = T0_NS + round(ft * 1e9)
        assert rec.log_time == rec.publish_time == ns
        assert msg.timestamp.seconds * 10**9 + msg.timestamp.nanos == ns
        assert msg.frame_id == "base" and msg.cell_size.x == msg.cell_size.y == msg.cell_size.z == VOXEL / 1000
        expected = project(h, "as_of", float(ft)).reshape(m.grid.shape)
        np.testing.assert_array_equal(full_labels(msg, m.grid), expected)
    # the grids grow with the tool: nothing known before the first entry, the whole map at the end
    assert len(frames[0][2].data) == 5 and (frames[-1][2].column_count, frames[-1][2].row_count) > (1, 1)
    assert len(frames[1][2].data) < len(frames[-1][2].data)
    np.testing.assert_array_equal(full_labels(frames[-1][2], m.grid), project(h, "last").reshape(m.grid.shape))
    # the tool: one transform per entry at the map's positions (m), labels one per entry
    tf = topics["/tf"]
    assert len(tf) == t.size
    assert [r.log_time for _, r, _ in tf] == [T0_NS + round(x * 1e9) for x in t]
    got = np.array([[d.translation.x, d.translation.y, d.translation.z] for _, _, d in tf])
    np.testing.assert_allclose(got * 1000.0, p, atol=1e-9)
    assert {(d.parent_frame_id, d.child_frame_id, d.rotation.w) for _, _, d in tf} == {("base", "tool", 1.0)}
    labels = topics["/lmaps/label"]
    assert len(labels) == t.size
    assert [d["code"] for _, _, d in labels] == lab.tolist()
    assert {d["label"] for _, _, d in labels} == {"empty", "bone", "dura"}
    sec, nsec = divmod(T0_NS + round(t[7] * 1e9), 10**9)
    assert labels[7][2]["timestamp"] == {"sec": sec, "nsec": nsec}
    sphere = topics["/lmaps/tool"][0][2].entities[0]
    assert sphere.frame_id == "tool" and sphere.frame_locked
    assert sphere.spheres[0].size.x == pytest.approx(0.003)
    assert meta["lmaps"]["t0_ns"] == str(T0_NS) and meta["lmaps"]["clock"] == "ros"
    assert meta["lmaps"]["frame_id"] == "base" and meta["lmaps"]["length_unit"] == "m"
    assert json.loads(meta["lmaps"]["labels"]) == ["unknown", "empty", "bone", "dura"]


def test_colours_hide_unknown_and_show_the_exported_labels(tmp_path: Path, built: Any) -> None:
    m = built[0]
    req = request_of(tmp_path / "bone.mcap", built, labels=("bone",), frame_times_s=np.array([12.0]))
    write_mcap(req)
    (_, _, msg), = read_all(req.path)[0]["/lmaps/map"]
    names = [f.name for f in msg.fields]
    assert names == ["red", "green", "blue", "alpha", "label"] and msg.cell_stride == 5
    cells = grid_cells(msg)
    label, alpha = cells[..., 4], cells[..., 3]
    tfm = full_labels(msg, m.grid)
    assert set(np.unique(label).tolist()) == {0, 2}  # only bone exported
    np.testing.assert_array_equal(tfm == 2, project(m.histories(), "last").reshape(m.grid.shape) == 2)
    assert np.all(alpha[label == 0] == 0) and np.all(alpha[label == 2] == 255)
    assert np.all(cells[label == 2][:, :3] == [0xF2, 0xC1, 0x2E])
    write_mcap(request_of(tmp_path / "all.mcap", built, frame_times_s=np.array([12.0])))
    (_, _, msg), = read_all(tmp_path / "all.mcap")[0]["/lmaps/map"]
    cells = grid_cells(msg)
    assert np.all(cells[cells[..., 4] == 1][:, 3] == EMPTY_ALPHA)


def test_transform_places_grid_and_tool_in_the_output_frame(tmp_path: Path, built: Any) -> None:
    m, _, _, p = built
    rot = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    tr = np.eye(4)
    tr[:3, :3], tr[:3, 3] = rot, [100.0, -20.0, 5.0]
    req = request_of(tmp_path / "ct.mcap", built, transform=tr, frame_id="ct", frame_times_s=np.array([6.0]))
    write_mcap(req)
    topics, _ = read_all(req.path)
    (_, _, msg), = topics["/lmaps/map"]
    q = msg.pose.orientation
    np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), rot, atol=1e-12)
    expected = project(m.histories(), "as_of", 6.0).reshape(m.grid.shape)
    np.testing.assert_array_equal(full_labels(msg, m.grid, rot, tr[:3, 3]), expected)
    got = np.array([[d.translation.x, d.translation.y, d.translation.z] for _, _, d in topics["/tf"]]) * 1000
    np.testing.assert_allclose(got, p @ rot.T + tr[:3, 3], atol=1e-9)
    assert {d.parent_frame_id for _, _, d in topics["/tf"]} == {"ct"}


def test_without_tool_timeline_only_the_map_is_written(tmp_path: Path, built: Any) -> None:
    req = request_of(tmp_path / "map.mcap", built, tool_t_s=None, tool_mm=None, tool_labels=None,
                     frame_times_s=None)
    s = write_mcap(req)
    topics, _ = read_all(req.path)
    assert set(topics) == {"/lmaps/map"}
    assert s.frames == np.unique(built[0].histories().t_first).size  # default: the label-change times
    assert any("no tool timeline" in n for n in s.notes)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"frame_times_s": np.array([2.0, 1.0])}, "increasing"),
        ({"frame_times_s": np.array([np.nan])}, "finite"),
        ({"t0_ns": 0, "frame_times_s": np.array([-1.0])}, "unsigned"),
        ({"tool_labels": np.zeros(3, np.uint8)}, "tool labels"),
        ({"tool_labels": np.full(240, 9, np.uint8)}, "not in the label table"),
    ],
)
def test_bad_requests_are_refused_and_write_nothing(tmp_path: Path, built: Any, kw: dict[str, Any], match: str) -> None:
    out = tmp_path / "bad.mcap"
    with pytest.raises(Exception, match=match) as err:
        write_mcap(request_of(out, built, **kw))
    assert isinstance(err.value, InputError) or "label" in match
    assert list(tmp_path.iterdir()) == []


def test_frames_equal_lmaps_map_view_as_of_through_the_cli(tmp_path: Path, built: Any) -> None:
    from typer.testing import CliRunner

    from lmaps.cli.main import app
    from lmaps.formats.map_file import read_volumes, write_map
    from lmaps.formats.provenance import Provenance

    m = built[0]
    map_path = tmp_path / "m.h5"
    write_map(map_path, m, Provenance.capture({}, command_line="lmaps build ..."), t0_ns=T0_NS, clock="recording")
    req = request_of(tmp_path / "replay.mcap", built)
    write_mcap(req)
    frames = read_all(req.path)[0]["/lmaps/map"]
    for (_, rec, msg), t in zip(frames, req.frame_times_s.tolist(), strict=True):
        out = tmp_path / f"view_{t}.h5"
        ns = T0_NS + round(t * 1e9)
        for when in (f"{t!r}", f"@{ns // 10**9}.{ns % 10**9:09d}"):  # seconds from t0, absolute
            argv = ["map", "view", str(map_path), "--view", "as_of", "--time", when, "-o", str(out)]
            r = CliRunner().invoke(app, argv)
            assert r.exit_code == 0, r.output
            _, _, vols = read_volumes(out)
            np.testing.assert_array_equal(full_labels(msg, m.grid), vols["as_of"])
        assert rec.log_time == ns


def test_lmaps_map_export_writes_the_replay_with_the_maps_timeline(tmp_path: Path, built: Any) -> None:
    from typer.testing import CliRunner

    from lmaps.cli.main import app
    from lmaps.formats.map_file import write_map
    from lmaps.formats.provenance import Provenance

    m, lab, t, p = built
    map_path = tmp_path / "m.h5"
    timeline = {"times_s": t, "positions_mm": p, "labels": lab.astype(np.uint8)}
    write_map(map_path, m, Provenance.capture({}, command_line="lmaps build s --grid-from g.h5"), None, timeline,
              t0_ns=T0_NS, clock="recording", frame_id="base_link")
    out = tmp_path / "replay.mcap"
    r = CliRunner().invoke(app, ["map", "export", str(map_path), "-o", str(out), "--every", "2", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["format"] == "mcap"
    topics, meta = read_all(out)
    frames = topics["/lmaps/map"]
    times = [(rec.log_time - T0_NS) / 1e9 for _, rec, _ in frames]
    # every 2 s from 0 to 10 s, and the last entry's time
    assert times[0] == 0.0 and times[-1] == pytest.approx(m.t_last) and len(times) == 7
    for (_, _, msg), ft in zip(frames, times, strict=True):
        assert msg.frame_id == "base_link"
        expected = project(m.histories(), "as_of", ft).reshape(m.grid.shape)
        np.testing.assert_array_equal(full_labels(msg, m.grid), expected)
    assert len(topics["/tf"]) == len(topics["/lmaps/label"]) == t.size
    assert meta["lmaps"]["clock"] == "recording" and meta["lmaps"]["frame_id"] == "base_link"
