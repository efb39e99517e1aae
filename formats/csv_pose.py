"""Orientation conventions of robot CSV logs -> unit quaternions (x, y, z, w), vectorised.

Conventions (docs/ingest.md has a worked row for each):

- quaternion ``qx, qy, qz, qw`` (any column order by name; a block ``q=FIRST`` is xyzw or,
  with ``quat_order="wxyz"``, scalar first); refused when ``| |q| - 1 |`` exceeds
  :data:`QUAT_TOL` (CSV files hold printed decimals: 4 decimals give |q| within ~1e-4);
- KUKA ``A, B, C``: intrinsic Z-Y'-X'' Euler angles, R = Rz(A) Ry(B) Rx(C), degrees by default;
- a rotation vector ``rx, ry, rz`` (UR style: axis * angle, radians by default);
- a 4x4 homogeneous matrix, row-major or column-major (Franka's ``O_T_EE``); refused when
  its rotation is not orthonormal or its determinant is not 1 within :data:`MATRIX_TOL`,
  or its last row is not 0 0 0 1 within the same tolerance.

Refusals are one line naming the file, the line (1-based file line, the header on line 1:
the row number a spreadsheet shows) and the value. Rows with NaN/inf are passed through as
NaN for the reader's NaN policy.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lmaps.errors import InputError

__all__ = ["MATRIX_TOL", "QUAT_TOL", "from_euler_kuka", "from_matrices", "from_quaternions",
           "from_rotvecs"]

Array = NDArray[np.float64]
QUAT_TOL = 1e-3
MATRIX_TOL = 1e-6
_TWO_PI = 2 * np.pi


def _finite_rows(v: Array) -> NDArray[np.bool_]:
    return np.asarray(np.all(np.isfinite(v), axis=1))


Lines = NDArray[np.int64] | None  # 1-based file line of each row; None: row i on line i + 2


def _line(i: int, line_no: Lines) -> int:
    return int(line_no[i]) if line_no is not None else i + 2  # the header is line 1


def _cells(v: Array) -> str:
    return ", ".join(f"{x:.9g}" for x in v)


def _quats(make: Callable[[], Rotation], ok: NDArray[np.bool_], n: int) -> Array:
    q = np.full((n, 4), np.nan)
    if ok.any():  # scipy refuses empty inputs
        q[ok] = np.asarray(make().as_quat(), dtype=np.float64).reshape(-1, 4)
    return q


def from_quaternions(v: Array, where: str, names: str = "qx, qy, qz, qw",
                     line_no: Lines = None) -> Array:
    """(N, 4) quaternions in x, y, z, w order -> normalised; refuses |q| off 1 by > QUAT_TOL."""
    ok = _finite_rows(v)
    norm = np.linalg.norm(v, axis=1)
    bad = np.flatnonzero(ok & ~(np.abs(norm - 1.0) <= QUAT_TOL))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{where}: line {_line(i, line_no)}: quaternion ({names}) = ({_cells(v[i])}) has "
                         f"norm {norm[i]:.6g}, not a unit quaternion (tolerance {QUAT_TOL:g}); "
                         "check the columns and their order (--quat-order, --columns)")
    out = np.full_like(v, np.nan)
    out[ok] = v[ok] / norm[ok, None]
    return out


def _check_radians(v: Array, ok: NDArray[np.bool_], where: str, names: str, line_no: Lines
                   ) -> None:
    big = np.flatnonzero(ok & (np.abs(v).max(axis=1) > _TWO_PI + 1e-9))
    if big.size:
        i = int(big[0])
        raise InputError(f"{where}: line {_line(i, line_no)}: angles ({names}) = ({_cells(v[i])}) exceed "
                         "2 pi read as radians; if they are degrees pass --angle-unit deg")


def from_euler_kuka(v: Array, degrees: bool, where: str, line_no: Lines = None) -> Array:
    """(N, 3) KUKA A, B, C -> quaternions: R = Rz(A) Ry(B) Rx(C) (intrinsic Z-Y'-X'')."""
    ok = _finite_rows(v)
    if not degrees:
        _check_radians(v, ok, where, "A, B, C", line_no)
    return _quats(lambda: Rotation.from_euler("ZYX", v[ok], degrees=degrees), ok, v.shape[0])


def from_rotvecs(v: Array, degrees: bool, where: str, line_no: Lines = None) -> Array:
    """(N, 3) rotation vectors (axis * angle) -> quaternions."""
    ok = _finite_rows(v)
    if not degrees:
        _check_radians(v, ok, where, "rx, ry, rz", line_no)
    return _quats(lambda: Rotation.from_rotvec(v[ok], degrees=degrees), ok, v.shape[0])


def from_matrices(v: Array, order: str, where: str, line_no: Lines = None
                  ) -> tuple[Array, Array]:
    """(N, 16) matrix values, ``order`` row or column -> (translation, quaternions).

    Refuses a rotation that is not orthonormal or whose determinant is not 1 within
    MATRIX_TOL, and a last row other than 0 0 0 1.
    """
    n = v.shape[0]
    m = v.reshape(n, 4, 4)
    if order == "column":
        m = m.transpose(0, 2, 1)
    ok = _finite_rows(v)
    rot = m[:, :3, :3]
    det = np.where(ok, np.linalg.det(np.where(ok[:, None, None], rot, np.eye(3))), 1.0)
    ortho = np.abs(np.einsum("nij,nkj->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
    last = np.abs(m[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    checks = (
        (np.abs(det - 1.0), "its rotation has determinant {:.9g}", det),
        (ortho, "its rotation is not orthonormal (max |R R^T - I| = {:.3g})", ortho),
        (last, "its last row is ({}), not 0 0 0 1", None),
    )
    for err, text, shown in checks:
        bad = np.flatnonzero(ok & ~(err <= MATRIX_TOL))
        if bad.size:
            i = int(bad[0])
            what = text.format(_cells(m[i, 3]) if shown is None else shown[i])
            raise InputError(f"{where}: line {_line(i, line_no)}: the 4x4 pose matrix ({order}-major) is not "
                             f"a rigid transform: {what} (tolerance {MATRIX_TOL:g}); check the "
                             "columns and --matrix-order")
    q = _quats(lambda: Rotation.from_matrix(rot[ok]), ok, n)
    p = np.where(ok[:, None], m[:, :3, 3], np.nan)
    return p, q
