"""Robot CSV conventions: random known poses written in each convention, ingested, compared
with scipy's Rotation as the oracle; bad input refused in one line, with nothing written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import InputError
from lmaps.formats.csv_conventions import CsvConventions, CsvFile
from lmaps.formats.csv_log import read_csv
from lmaps.formats.session import read_session
from lmaps.types import PoseLog

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()
N = 60
T0_MS = 1_700_000_000_000


def poses(seed: int = 0) -> tuple[np.ndarray, Rotation]:
    """Positions in m (about a metre from the base) and rotations."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.8, 0.8, (N, 3)), Rotation.random(N, random_state=seed)


def write(path: Path, header: list[str], cols: list[np.ndarray], delim: str = ",") -> Path:
    table = np.column_stack(cols)
    lines = [delim.join(header)] + [delim.join(repr(float(v)) for v in row) for row in table]
    path.write_text("\n".join(lines) + "\n")
    return path


def ms_times() -> np.ndarray:
    return (T0_MS + np.arange(N) * 4).astype(np.float64)  # 250 Hz epoch milliseconds


def assert_pose(pose: PoseLog | None, p_m: np.ndarray, rot: Rotation) -> None:
    assert pose is not None
    np.testing.assert_allclose(pose.position, p_m * 1000.0, rtol=0, atol=1e-9)
    angle = (Rotation.from_quat(pose.orientation) * rot.inv()).magnitude()
    assert angle.max() < 1e-6


def ingest_cli(tmp_path: Path, *args: str) -> tuple[int, str, PoseLog | None]:
    out = tmp_path / "s.h5"
    r = runner.invoke(app, ["ingest", *args, "-o", str(out)])
    pose = read_session(out).pose if r.exit_code == 0 else None
    return r.exit_code, r.stderr, pose


def test_quaternion_by_name_in_any_column_order_metres(tmp_path: Path) -> None:
    p, rot = poses(1)
    q = rot.as_quat()
    src = write(tmp_path / "q.csv", ["qw", "z", "qy", "t", "x", "qx", "y", "qz"],
                [q[:, 3], p[:, 2], q[:, 1], np.arange(N) * 0.01, p[:, 0], q[:, 0], p[:, 1], q[:, 2]])
    code, err, pose = ingest_cli(tmp_path, str(src), "--length-unit", "m")
    assert code == 0, err
    assert_pose(pose, p, rot)


def test_quaternion_block_scalar_first(tmp_path: Path) -> None:
    p, rot = poses(2)
    wxyz = rot.as_quat(scalar_first=True)
    src = write(tmp_path / "w.csv", ["time", "px", "py", "pz", "q0", "q1", "q2", "q3"],
                [np.arange(N) * 0.01, *p.T, *wxyz.T])
    code, err, pose = ingest_cli(tmp_path, str(src), "--columns", "t=time,p=#1,q=q0",
                                 "--quat-order", "wxyz", "--length-unit", "m")
    assert code == 0, err
    assert_pose(pose, p, rot)


def test_kuka_log_epoch_ms_metres_degrees(tmp_path: Path) -> None:
    """timestamp in epoch ms, X, Y, Z in m, A, B, C in degrees; R = Rz(A) Ry(B) Rx(C)."""
    p, _ = poses(3)
    rng = np.random.default_rng(3)
    abc = np.column_stack([rng.uniform(-180, 180, N), rng.uniform(-89, 89, N), rng.uniform(-180, 180, N)])
    rot = (Rotation.from_euler("z", abc[:, :1], degrees=True) * Rotation.from_euler("y", abc[:, 1:2], degrees=True)
           * Rotation.from_euler("x", abc[:, 2:], degrees=True))  # the convention, composed
    src = write(tmp_path / "kuka.csv", ["timestamp", "X", "Y", "Z", "A", "B", "C"], [ms_times(), *p.T, *abc.T],
                delim=";")
    cols = "t=timestamp,x=X,y=Y,z=Z,a=A,b=B,c=C"
    code, err, pose = ingest_cli(tmp_path, str(src), "--columns", cols, "--time-unit", "ms",
                                 "--length-unit", "m")
    assert code == 0, err
    assert_pose(pose, p, rot)
    assert pose is not None
    np.testing.assert_array_equal(pose.t_ns, (T0_MS + np.arange(N) * 4) * 1_000_000)
    # the same angles in radians
    src = write(tmp_path / "kuka_rad.csv", ["timestamp", "X", "Y", "Z", "A", "B", "C"],
                [ms_times(), *p.T, *np.radians(abc).T])
    code, err, pose = ingest_cli(tmp_path, str(src), "--columns", cols, "--time-unit", "ms",
                                 "--length-unit", "m", "--angle-unit", "rad")
    assert code == 0, err
    assert_pose(pose, p, rot)


def test_rotation_vector_ur_style_mm(tmp_path: Path) -> None:
    p, rot = poses(4)
    src = write(tmp_path / "ur.csv", ["t", "x", "y", "z", "rx", "ry", "rz"],
                [np.arange(N) * 0.008, *(p * 1000).T, *rot.as_rotvec().T])
    code, err, pose = ingest_cli(tmp_path, str(src))
    assert code == 0, err
    assert_pose(pose, p, rot)


@pytest.mark.parametrize("order", ["row", "column"])
def test_matrix_row_major_and_franka_column_major(tmp_path: Path, order: str) -> None:
    p, rot = poses(5)
    m = np.zeros((N, 4, 4))
    m[:, :3, :3], m[:, :3, 3], m[:, 3, 3] = rot.as_matrix(), p, 1.0
    flat = (m if order == "row" else m.transpose(0, 2, 1)).reshape(N, 16)
    names = [f"O_T_EE[{k}]" for k in range(16)]
    src = write(tmp_path / "franka.csv", ["time", "q1", *names], [np.arange(N) * 0.001, np.zeros(N), *flat.T])
    code, err, pose = ingest_cli(tmp_path, str(src), "--columns", "t=time,m=O_T_EE[0]",
                                 "--matrix-order", order, "--length-unit", "m")
    assert code == 0, err
    assert_pose(pose, p, rot)


def test_rosbag_export_repeated_names_by_index_and_field_names(tmp_path: Path) -> None:
    p, rot = poses(6)
    q = rot.as_quat()
    stamps = (T0_MS * 1_000_000 + np.arange(N) * 10_000_000).astype(np.float64)
    src = write(tmp_path / "repeated.csv", ["time", "x", "y", "z", "x", "y", "z", "w"],
                [np.arange(N) * 0.01, *p.T, *q.T])
    r = runner.invoke(app, ["ingest", str(src), "-o", str(tmp_path / "s.h5"), "--length-unit", "m"])
    assert r.exit_code == 3 and "'x' appears 2 times" in r.stderr and "x=#1" in r.stderr
    code, err, pose = ingest_cli(tmp_path, str(src), "--columns", "t=time,p=#1,q=#4", "--length-unit", "m")
    assert code == 0, err
    assert_pose(pose, p, rot)
    names = ["%time", *[f"field.pose.position.{a}" for a in "xyz"],
             *[f"field.pose.orientation.{a}" for a in "xyzw"]]
    src = write(tmp_path / "echo.csv", names, [stamps, *p.T, *q.T])
    cols = "t=%time," + ",".join(f"{c}=field.pose.position.{c}" for c in "xyz") + "," + ",".join(
        f"q{c}=field.pose.orientation.{c}" for c in "xyzw")
    code, err, pose = ingest_cli(tmp_path, str(src), "--columns", cols, "--time-unit", "ns",
                                 "--length-unit", "m")
    assert code == 0, err
    assert_pose(pose, p, rot)
    assert pose is not None
    assert pose.t_ns[0] == T0_MS * 1_000_000


@pytest.mark.parametrize(("unit", "scale"), [("us", 1_000), ("ns", 1)])
def test_time_units(tmp_path: Path, unit: str, scale: int) -> None:
    t_ns = 1_700_000_000_123_456_789 + np.arange(N) * 1_000_000
    path = tmp_path / "f.csv"
    path.write_text("t,fx,fy,fz\n" + "".join(f"{t // scale}.{t % scale:0{len(str(scale)) - 1}d},1,2,3\n"
                                             if scale > 1 else f"{t},1,2,3\n" for t in t_ns.tolist()))
    force, _, src, _ = read_csv(path, conventions=CsvConventions(time_unit=unit))
    assert force is not None
    np.testing.assert_array_equal(force.t_ns, t_ns)
    assert f"t ({unit})" in src["force"]


def test_fixed_rate_file_without_time_column(tmp_path: Path) -> None:
    p, rot = poses(7)
    src = write(tmp_path / "rate.csv", ["x", "y", "z", "qx", "qy", "qz", "qw"], [*(p * 1000).T, *rot.as_quat().T])
    code, err, pose = ingest_cli(tmp_path, str(src), "--rate", "250", "--start", "1700000000.5s")
    assert code == 0, err
    assert_pose(pose, p, rot)
    assert pose is not None
    np.testing.assert_array_equal(pose.t_ns, 1_700_000_000_500_000_000 + np.arange(N) * 4_000_000)
    _, pose0, _, _ = read_csv(src, conventions=CsvConventions(rate_hz=3.0))
    assert pose0 is not None
    np.testing.assert_array_equal(pose0.t_ns[:4], [0, 333_333_333, 666_666_667, 1_000_000_000])


def test_position_only_with_orientation_none_is_identity(tmp_path: Path) -> None:
    p, _ = poses(8)
    src = write(tmp_path / "xyz.csv", ["t", "x", "y", "z"], [np.arange(N) * 0.01, *(p * 1000).T])
    code, err, pose = ingest_cli(tmp_path, str(src), "--orientation", "none")
    assert code == 0, err
    assert_pose(pose, p, Rotation.identity(N))


def test_per_file_conventions_in_one_call(tmp_path: Path) -> None:
    """A force log in epoch ms beside a KUKA pose log in m and degrees, each with its own options."""
    p, rot = poses(9)
    abc = rot.as_euler("ZYX", degrees=True)
    kuka = write(tmp_path / "kuka.csv", ["timestamp", "X", "Y", "Z", "A", "B", "C"], [ms_times(), *p.T, *abc.T])
    ft = write(tmp_path / "ft.csv", ["stamp", "Fx", "Fy", "Fz"], [ms_times(), *np.ones((3, N))])
    pose_file = CsvFile(kuka, CsvConventions(columns=(("t", "timestamp"), ("x", "X"), ("y", "Y"), ("z", "Z"),
                                                      ("a", "A"), ("b", "B"), ("c", "C")),
                                             time_unit="ms", length_unit="m"))
    assert CsvFile.parse(pose_file.to_spec()) == pose_file
    r = runner.invoke(app, ["ingest", str(ft), str(kuka), "-o", str(tmp_path / "s.h5"),
                            "--columns", "t=stamp,fx=Fx,fy=Fy,fz=Fz", "--time-unit", "ms",
                            "--csv-file", pose_file.to_spec()])
    assert r.exit_code == 0, r.output
    s = read_session(tmp_path / "s.h5")
    assert_pose(s.pose, p, rot)
    assert s.force is not None and s.force.t_ns[0] == T0_MS * 1_000_000


def _fails(tmp_path: Path, code: int, match: str, *args: str) -> None:
    before = sorted(x.name for x in tmp_path.iterdir())
    r = runner.invoke(app, ["ingest", *args, "-o", str(tmp_path / "s.h5")])
    assert r.exit_code == code, r.output
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
    assert match in r.stderr, r.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == before  # nothing written


def test_implausible_time_unit_is_refused_naming_file_column_value(tmp_path: Path) -> None:
    p, rot = poses(10)
    src = write(tmp_path / "k.csv", ["timestamp", "x", "y", "z", "qx", "qy", "qz", "qw"],
                [ms_times(), *p.T, *rot.as_quat().T])
    _fails(tmp_path, 2, "k.csv: time column 'timestamp': line 2 has time '1700000000000.0'", str(src),
           "--columns", "t=timestamp")
    _fails(tmp_path, 2, "pass --time-unit ms", str(src), "--columns", "t=timestamp")
    r = runner.invoke(app, ["inspect", str(src), "--columns", "t=timestamp"])
    assert r.exit_code == 2 and "--time-unit ms" in r.stderr


def test_non_unit_quaternion_is_refused_naming_the_line(tmp_path: Path) -> None:
    p, rot = poses(11)
    q = rot.as_quat()
    q[6] *= 1.01
    src = write(tmp_path / "q.csv", ["t", "x", "y", "z", "qx", "qy", "qz", "qw"], [np.arange(N) * 0.01, *p.T, *q.T])
    _fails(tmp_path, 2, "q.csv: line 8: quaternion (qx, qy, qz, qw) = (", str(src))
    _fails(tmp_path, 2, "has norm 1.01", str(src))
    q[6] /= 1.01
    q[6] *= 1 + 5e-4  # within the tolerance of printed decimals
    write(tmp_path / "q.csv", ["t", "x", "y", "z", "qx", "qy", "qz", "qw"], [np.arange(N) * 0.01, *p.T, *q.T])
    assert ingest_cli(tmp_path, str(src))[0] == 0


def test_matrix_with_det_not_one_is_refused(tmp_path: Path) -> None:
    p, rot = poses(12)
    m = np.zeros((N, 4, 4))
    m[:, :3, :3], m[:, :3, 3], m[:, 3, 3] = rot.as_matrix(), p, 1.0
    m[3, :3, :3] *= 1 + 1e-5  # det 1.00003: not a rotation
    names = [f"m{i}{j}" for i in range(4) for j in range(4)]
    src = write(tmp_path / "m.csv", ["t", *names], [np.arange(N) * 0.01, *m.reshape(N, 16).T])
    _fails(tmp_path, 2, "m.csv: line 5: the 4x4 pose matrix (row-major) is not a rigid transform: its "
           "rotation has determinant 1.00003", str(src))
    m[3, :3, :3] = np.diag([1.0, 1.0, -1.0])  # a reflection
    write(tmp_path / "m.csv", ["t", *names], [np.arange(N) * 0.01, *m.reshape(N, 16).T])
    _fails(tmp_path, 2, "determinant -1", str(src))


def test_missing_orientation_and_index_out_of_range(tmp_path: Path) -> None:
    p, _ = poses(13)
    src = write(tmp_path / "xyz.csv", ["t", "X", "Y", "Z", "A", "B"], [np.arange(N) * 0.01, *p.T, *p[:, :2].T])
    _fails(tmp_path, 2, "xyz.csv: pose columns x, y, z have no orientation", str(src),
           "--columns", "x=X,y=Y,z=Z")
    _fails(tmp_path, 2, "--orientation none", str(src), "--columns", "x=X,y=Y,z=Z")
    _fails(tmp_path, 2, "orientation columns a, b, c (KUKA Euler) are incomplete: c missing", str(src),
           "--columns", "x=X,y=Y,z=Z,a=A,b=B")
    _fails(tmp_path, 3, "xyz.csv: --columns x=#9: column index out of range; the file has 6 columns", str(src),
           "--columns", "x=#9,y=Y,z=Z")
    _fails(tmp_path, 3, "the block needs 4 columns from #4", str(src), "--columns", "x=X,y=Y,z=Z,q=#4")


def test_degrees_read_as_radians_and_rate_with_time_column_are_refused(tmp_path: Path) -> None:
    p, rot = poses(14)
    src = write(tmp_path / "k.csv", ["t", "x", "y", "z", "a", "b", "c"],
                [np.arange(N) * 0.01, *p.T, *rot.as_euler("ZYX", degrees=True).T])
    _fails(tmp_path, 2, "exceed 2 pi read as radians; if they are degrees pass --angle-unit deg", str(src),
           "--angle-unit", "rad")
    _fails(tmp_path, 2, "--rate is for files without a time column", str(src), "--rate", "100")
    _fails(tmp_path, 2, "--time-unit: expected one of s, ms, us, ns, got 'min'", str(src), "--time-unit", "min")


def test_existing_force_csv_still_reads(tmp_path: Path) -> None:
    path = tmp_path / "ft.csv"
    path.write_text("t,fx,fy,fz,tx,ty,tz,a\n" + "".join(f"{i / 100:.2f},{i},0,0,0,0,0,7\n" for i in range(20)))
    force, pose, _, warnings = read_csv(path)
    assert pose is None and force is not None and force.force[:, 0].tolist() == list(range(20))
    assert warnings == []


DOCS = Path(__file__).resolve().parents[2] / "docs" / "ingest.md"


def doc_blocks() -> list[str]:
    text = DOCS.read_text()
    return [b.split("```", 1)[0] for b in text.split("```csv-convention\n")[1:]]


@pytest.mark.parametrize("block", doc_blocks(), ids=lambda b: b.splitlines()[1][:24])
def test_docs_worked_rows_give_the_pose_they_state(tmp_path: Path, block: str) -> None:
    import re
    import shlex

    options, header, row, expect = block.strip().splitlines()
    src = tmp_path / "log.csv"
    src.write_text(f"{header}\n{row}\n")
    code, err, pose = ingest_cli(tmp_path, str(src), *shlex.split(options.removeprefix("options:")))
    assert code == 0, err
    assert pose is not None
    m = re.fullmatch(r"-> t_ns (\d+), position (.+), quaternion (.+)", expect)
    assert m is not None, expect
    assert pose.t_ns.tolist() == [int(m[1])]
    np.testing.assert_allclose(pose.position[0], [float(v) for v in m[2].split(",")], atol=1e-9)
    q = Rotation.from_quat([float(v) for v in m[3].split(",")])
    assert (Rotation.from_quat(pose.orientation[0]) * q.inv()).magnitude() < 1e-6
    assert len(doc_blocks()) >= 10


def test_relative_milliseconds_read_as_seconds_warn_and_t_ns_keeps_its_unit(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    path.write_text("t,fx,fy,fz\n" + "".join(f"{12 * i},1,2,3\n" for i in range(10)))
    _, _, _, warnings = read_csv(path)
    assert any("median sample interval 12 s" in w and "--time-unit ms" in w for w in warnings)
    _, _, _, warnings = read_csv(path, conventions=CsvConventions(time_unit="ms"))
    assert warnings == [f"{path}: no torque columns (tx, ty, tz); torque set to zero"]
    path.write_text("t_ns,fx,fy,fz\n1,1,2,3\n")
    with pytest.raises(InputError, match=r"--time-unit ms is for the 't' column.*--columns t=t_ns"):
        read_csv(path, conventions=CsvConventions(time_unit="ms"))
