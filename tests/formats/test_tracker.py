"""Tracker files: NDI CSV exports and PLUS sequence metafiles written here, several tools,
missing frames, a status flip mid-file; the reference chain against 4x4 matrix products."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lmaps.errors import FormatError, InputError
from lmaps.formats.tracker import ToolTrack, chain
from lmaps.formats.tracker_ndi import is_ndi_csv, read_ndi_csv
from lmaps.formats.tracker_plus import is_plus_header, read_plus

N = 40
RNG = np.random.default_rng(7)


def _motion(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n poses: positions (mm) and rotations (xyzw), smooth and distinct per seed."""
    t = np.linspace(0, 1, n)
    rng = np.random.default_rng(seed)
    p = rng.normal(0, 50, 3) + np.column_stack([np.sin(3 * t), np.cos(2 * t), t]) * rng.uniform(5, 20, 3)
    rv = np.column_stack([0.3 * t, 0.2 * np.sin(t), np.full(n, 0.1)]) + rng.normal(0, 0.3, 3)
    return p, Rotation.from_rotvec(rv).as_quat()


def _matrix(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    m = np.tile(np.eye(4), (len(p), 1, 1))
    m[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    m[:, :3, 3] = p
    return m


def _ndi_block(title: str, frame: int, state: str, p: np.ndarray, q: np.ndarray, markers: int = 2) -> list[str]:
    if state == "OK":
        pose = [f"{q[3]:.6f}", f"{q[0]:.6f}", f"{q[1]:.6f}", f"{q[2]:.6f}", *(f"{x:.4f}" for x in p), "0.1200"]
    else:
        pose = [""] * 8
    marks = [c for _ in range(markers) for c in ("OK", "1.0", "2.0", "3.0")]
    return ["", str(frame), "1", state, *pose, str(markers), *marks]


def write_ndi(path: Path, tools: dict[str, tuple[np.ndarray, np.ndarray, list[str]]], frame0: int = 1200) -> None:
    head = ["Tools"]
    for title in tools:
        head += [title, "Frame", "Face", "State", "Q0", "Qx", "Qy", "Qz", "Tx", "Ty", "Tz", "Error", "Markers",
                 *("State", "Tx", "Ty", "Tz") * 2]
    lines = [",".join(head)]
    for i in range(N):
        row = [str(len(tools))]
        for p, q, states in tools.values():
            row += _ndi_block("", frame0 + i, states[i], p[i], q[i])
        lines.append(",".join(row))
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture()
def ndi(tmp_path: Path) -> tuple[Path, dict[str, tuple[np.ndarray, np.ndarray, list[str]]]]:
    stylus, ref = _motion(N, 1), _motion(N, 2)
    s_states = ["OK"] * N
    s_states[5:8] = ["Missing"] * 3
    r_states = ["OK"] * 20 + ["Disabled"] * 4 + ["OK"] * 16  # a status flip mid-file
    tools = {
        "Port 1: NDI 8700339 s/n:3A2B4C00": (*stylus, s_states),
        "Port 2: NDI 8700449 s/n:3A2B4C11": (*ref, r_states),
    }
    path = tmp_path / "track.csv"
    write_ndi(path, tools)
    return path, tools


def test_ndi_tools_frames_and_states(ndi: tuple[Path, dict]) -> None:  # type: ignore[type-arg]
    path, tools = ndi
    assert is_ndi_csv(path.read_text())
    f = read_ndi_csv(path)
    assert f.format == "ndi-csv" and [t.name for t in f.tools] == list(tools)
    s, r = f.tools
    assert s.n_valid == N - 3 and s.dropped == (("Missing", 3),)
    assert r.n_valid == N - 4 and r.dropped == (("Disabled", 4),)
    np.testing.assert_array_equal(s.t_ns, np.round(np.arange(N) * 1e9 / 60).astype(np.int64))
    p, q, _ = tools["Port 1: NDI 8700339 s/n:3A2B4C00"]
    np.testing.assert_allclose(s.position[s.valid], p[s.valid], atol=1e-4)
    # a quaternion and its negative are one rotation: compare rotations
    angle = (Rotation.from_quat(s.orientation[s.valid]).inv() * Rotation.from_quat(q[s.valid])).magnitude()
    assert angle.max() < 1e-5
    assert np.isnan(s.position[5:8]).all()
    assert f.tool("2") is r and f.tool("Port 1") is s and f.tool("8700449") is r
    assert read_ndi_csv(path, rate_hz=40.0).tools[0].t_ns[1] == 25_000_000


def test_ndi_unknown_tool_lists_the_tools(ndi: tuple[Path, dict]) -> None:  # type: ignore[type-arg]
    f = read_ndi_csv(ndi[0])
    with pytest.raises(InputError, match=r"'Port 3' is not a tool of this file; its tools are "
                                         r"Port 1: NDI 8700339 s/n:3A2B4C00 \(37 valid frames\), Port 2"):
        f.tool("Port 3")
    with pytest.raises(InputError, match="matches several tools"):
        f.tool("NDI")


def test_ndi_bad_input_one_line_each(tmp_path: Path, ndi: tuple[Path, dict]) -> None:  # type: ignore[type-arg]
    text = ndi[0].read_text()
    head, *rows = text.splitlines()
    cases = {
        # the second tool's block stops after Qz
        "cut-block": (",".join(head.split(",")[:30]) + "\n", FormatError,
                      r"line 1: the block of Port 2: NDI 8700449 s/n:3A2B4C11 is cut short: no Tx, Ty, Tz"),
        "cut-row": (text[: len(text) - len(rows[-1]) // 2 - 1], FormatError,
                    rf"line {N + 1}: the row is cut short .* truncated"),
        "not-number": (text.replace("0.1200", "0.12", 1).replace(rows[0].split(",")[9], "abc", 1), InputError,
                       r"line 2: Port 1: NDI 8700339 s/n:3A2B4C00 Tx = 'abc' is not a number"),
        "backwards": ("\n".join([head, rows[1], rows[0], *rows[2:]]) + "\n", InputError,
                      r"line 3: Port 1.*frame number goes backwards \(1201 -> 1200\)"),
        "no-block": ("a,b,c\n1,2,3\n", FormatError, r"line 1: no tool block"),
    }
    for name, (content, kind, message) in cases.items():
        p = tmp_path / f"{name}.csv"
        p.write_text(content)
        with pytest.raises(kind, match=message):
            read_ndi_csv(p)
    bad_q = tmp_path / "q.csv"
    cells = rows[0].split(",")
    cells[5] = "0.9"  # Q0 of the first tool: |q| off 1
    bad_q.write_text("\n".join([head, ",".join(cells), *rows[1:]]) + "\n")
    with pytest.raises(InputError, match=r"line 2: .* not a unit quaternion"):
        read_ndi_csv(bad_q)


def test_ndi_capi_style_blocks_name_the_tool_from_the_rows(tmp_path: Path) -> None:
    p, q = _motion(N, 3)
    head = "#Tools,ToolInfo,Frame#,PortHandle,Face#,TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,#Markers"
    rows = [f"1,8700339 s/n:3A2B,{100 + i},Port:1,1,OK,{q[i, 3]:.6f},{q[i, 0]:.6f},{q[i, 1]:.6f},{q[i, 2]:.6f},"
            f"{p[i, 0]:.4f},{p[i, 1]:.4f},{p[i, 2]:.4f},0.1,4" for i in range(N)]
    path = tmp_path / "capi.csv"
    path.write_text("\n".join([head, *rows]) + "\n")
    f = read_ndi_csv(path)
    (t,) = f.tools
    assert t.name == "8700339 s/n:3A2B" and f.tool("Port:1") is t and f.tool("8700339") is t
    np.testing.assert_allclose(t.position, p, atol=1e-4)


def write_plus(path: Path, tools: dict[str, tuple[np.ndarray, np.ndarray, list[str]]], stamps: np.ndarray,
               frames: int | None = None, image: bytes = b"") -> None:
    n = len(stamps)
    lines = ["ObjectType = Image", "NDims = 3", "AnatomicalOrientation = RAI", "BinaryData = True",
             "CompressedData = False", f"DimSize = 2 2 {frames if frames is not None else n}",
             "ElementSpacing = 1 1 1", "Offset = 0 0 0", "TransformMatrix = 1 0 0 0 1 0 0 0 1",
             "ElementType = MET_UCHAR", "UltrasoundImageOrientation = MF"]
    for i in range(n):
        lines.append(f"Seq_Frame{i:04d}_FrameNumber = {i}")
        for name, (p, q, states) in tools.items():
            m = _matrix(p[i:i + 1], q[i:i + 1])[0]
            values = m if states[i] == "OK" else np.eye(4)
            lines.append(f"Seq_Frame{i:04d}_{name}Transform = " + " ".join(f"{x:.7g}" for x in values.ravel()))
            lines.append(f"Seq_Frame{i:04d}_{name}TransformStatus = {states[i]}")
        lines.append(f"Seq_Frame{i:04d}_Timestamp = {stamps[i]:.6f}")
        lines.append(f"Seq_Frame{i:04d}_ImageStatus = OK")
    lines.append("ElementDataFile = LOCAL")
    path.write_bytes(("\n".join(lines) + "\n").encode() + image)


def test_plus_transforms_statuses_and_the_images_left_unread(tmp_path: Path) -> None:
    stylus, ref = _motion(N, 4), _motion(N, 5)
    s_states = ["OK"] * 10 + ["INVALID"] * 5 + ["OK"] * (N - 15)
    r_states = ["OK"] * N
    r_states[30] = "MISSING"
    stamps = 1234.5 + np.arange(N) / 30
    path = tmp_path / "rec.igs.mha"
    image = bytes(RNG.integers(0, 256, 4 * N, dtype=np.uint8)) + b"ElementDataFile = nonsense\n"
    write_plus(path, {"StylusToTracker": (*stylus, s_states), "ReferenceToTracker": (*ref, r_states)}, stamps,
               image=image)
    assert is_plus_header(path.read_bytes()[:64])
    f = read_plus(path)
    by = {t.name: t for t in f.tools}
    assert set(by) == {"Stylus", "Reference"} and by["Stylus"].frame_id == "Tracker"
    s = f.tool("StylusToTracker")
    assert s is by["Stylus"] and s.n_valid == N - 5 and s.dropped == (("INVALID", 5),)
    assert by["Reference"].dropped == (("MISSING", 1),)
    np.testing.assert_array_equal(s.t_ns, np.round(np.round(stamps, 6) * 1e9).astype(np.int64))  # as written
    np.testing.assert_allclose(s.position[s.valid], stylus[0][np.array(s_states) == "OK"], atol=1e-3)


def test_plus_bad_input(tmp_path: Path) -> None:
    p, q = _motion(N, 6)
    stamps = np.arange(N) / 30
    short = tmp_path / "short.mha"
    write_plus(short, {"StylusToTracker": (p, q, ["OK"] * N)}, stamps, frames=N + 5)
    with pytest.raises(FormatError, match=rf"the header ends before its frame count: DimSize says {N + 5} "
                                          rf"frames, the header has fields up to frame {N - 1}"):
        read_plus(short)
    cut = tmp_path / "cut.mha"
    cut.write_bytes(short.read_bytes()[:2000])
    with pytest.raises(FormatError, match="without ElementDataFile"):
        read_plus(cut)
    bad = tmp_path / "shear.mha"
    write_plus(bad, {"StylusToTracker": (p, q, ["OK"] * N)}, stamps)
    text = bad.read_bytes()
    start = text.index(b"Seq_Frame0003_StylusToTrackerTransform = ")
    end = text.index(b"\n", start)
    for value, message in ((b"2 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1", r"frame 3: the transform is not rigid"),
                           (b"1 0 0 0 0 1 0 0 0 0 1 0", r"frame 3: 12 numbers, not 16"),
                           (b"1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 x", r"frame 3: .* is not 16 numbers")):
        bad.write_bytes(text[:start] + b"Seq_Frame0003_StylusToTrackerTransform = " + value + text[end:])
        with pytest.raises(InputError, match=message):
            read_plus(bad)


def _track(name: str, t: np.ndarray, p: np.ndarray, q: np.ndarray, valid: np.ndarray) -> ToolTrack:
    return ToolTrack(name, "tracker", t.astype(np.int64), np.where(valid[:, None], p, np.nan),
                     np.where(valid[:, None], q, np.nan), valid)


def test_chain_equals_the_matrix_product_at_shared_valid_frames() -> None:
    t = np.arange(N) * 16_666_667
    (ps, qs), (pr, qr) = _motion(N, 8), _motion(N, 9)
    vs, vr = np.ones(N, bool), np.ones(N, bool)
    vs[3:6] = False
    vr[10:12] = False
    vr[4] = False  # overlaps the stylus's gap: counted once, as the stylus's
    res = chain(_track("Reference", t, pr, qr, vr), _track("Stylus", t, ps, qs, vs), "x")
    both = vs & vr
    expected = np.linalg.inv(_matrix(pr, qr)) @ _matrix(ps, qs)
    got = _matrix(res.poses.position, res.poses.orientation)
    np.testing.assert_allclose(got, expected[both], atol=1e-9)
    assert (res.dropped_tool, res.dropped_reference, res.interpolated) == (3, 2, False)
    assert res.poses.frame_id == "Reference" and res.poses.child_frame_id == "Stylus"


def test_chain_interpolates_the_reference_onto_the_tool_times() -> None:
    t_ref = np.arange(N) * 20_000_000
    t_tool = 5_000_000 + np.arange(N) * 20_000_000  # between the reference's frames
    q_fixed = np.tile(Rotation.from_rotvec([0.0, 0.0, 0.4]).as_quat(), (N, 1))
    pr = np.column_stack([np.arange(N) * 2.0, np.zeros(N), np.zeros(N)])  # a steady drift: linear is exact
    (ps, qs) = _motion(N, 10)
    vr = np.ones(N, bool)
    vr[20:25] = False  # a gap longer than twice the frame interval: no interpolation across it
    res = chain(_track("Ref", t_ref, pr, q_fixed, vr), _track("Tool", t_tool, ps, qs, np.ones(N, bool)), "x")
    assert res.interpolated
    keep = np.isin(res.poses.t_ns, t_tool)
    assert keep.all() and res.dropped_reference == 7  # frames 19-24 fall in the gap, the last after the end
    i = np.searchsorted(t_tool, res.poses.t_ns)
    ref_at = pr[i] + np.array([0.5, 0.0, 0.0])  # 5 ms of 20 ms at 2 mm a frame
    expected = np.linalg.inv(_matrix(ref_at, q_fixed[i])) @ _matrix(ps[i], qs[i])
    np.testing.assert_allclose(_matrix(res.poses.position, res.poses.orientation), expected, atol=1e-9)


def test_a_chain_without_a_shared_valid_frame_is_refused() -> None:
    t = np.arange(N) * 1000
    a = np.arange(N) < 20
    (p, q) = _motion(N, 11)
    with pytest.raises(InputError, match=r"x: Stylus and Reference never share a valid frame \(20 and 20 valid"):
        chain(_track("Reference", t, p, q, ~a), _track("Stylus", t, p, q, a), "x")
