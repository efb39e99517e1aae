"""Optical / electromagnetic tracker recordings: tools tracked in the tracker's frame, and the
chain that gives one tool in another's frame (a stylus in the patient reference's frame).

Readers (:mod:`lmaps.formats.tracker_ndi`, :mod:`lmaps.formats.tracker_plus`) return a
:class:`TrackerFile`: every tool's frames on the file's one time base, with a validity flag
per frame (a tracker reports "Missing" or "INVALID" frames in place, it does not skip them).
Lengths are millimetres, quaternions x, y, z, w, times int64 ns from the first frame unless
the file carries a clock.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from lmaps.errors import InputError
from lmaps.types import PoseLog

__all__ = ["MATRIX_TOL", "ChainResult", "ToolTrack", "TrackerFile", "chain", "from_matrices"]

# Tracker files print matrices with 6-7 significant digits; their rotations are orthonormal
# to ~1e-6 only, so the check is looser than for robot logs and the rotation re-orthonormalised.
MATRIX_TOL = 1e-4


@dataclass(frozen=True)
class ToolTrack:
    """One tool's frames: pose of ``name`` in ``frame_id`` at ``t_ns``; ``valid`` false where the
    tracker did not see it (its position and orientation are NaN there). ``dropped`` counts
    the invalid frames by the state the file gave (``(("Missing", 12),)``)."""

    name: str
    frame_id: str
    t_ns: NDArray[np.int64]
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    valid: NDArray[np.bool_]
    dropped: tuple[tuple[str, int], ...] = ()
    aliases: tuple[str, ...] = ()  # other names that pick it (a port number, a ROM file)

    @property
    def n_valid(self) -> int:
        return int(self.valid.sum())

    def poses(self) -> PoseLog:
        """The valid frames as a pose log (``name`` in ``frame_id``)."""
        v = self.valid
        return PoseLog(self.t_ns[v], self.position[v], self.orientation[v], self.frame_id, self.name)


@dataclass(frozen=True)
class TrackerFile:
    """A tracker file's tools; ``format`` ("ndi-csv", "plus-mha") and ``rate_hz`` (the frame
    rate the times were counted at, None where the file gives times)."""

    path: Path
    format: str
    tools: tuple[ToolTrack, ...]
    rate_hz: float | None = None

    def names(self) -> str:
        return ", ".join(f"{t.name} ({t.n_valid} valid frames)" for t in self.tools) or "none"

    def tool(self, wanted: str) -> ToolTrack:
        """The tool named ``wanted``: its name, a port ("2", "Port 2") or a ROM file; refuses a
        name that matches none or several, listing the tools."""
        key = _norm(wanted)
        exact = [t for t in self.tools if key in (_norm(t.name), *map(_norm, t.aliases))]
        words = set(_words(key))  # else whole words of its name: "8700339", not "9"
        found = exact or [t for t in self.tools if words and words <= set(_words(_norm(t.name)))]
        if len(found) == 1:
            return found[0]
        how = "matches several tools" if found else "is not a tool of this file"
        raise InputError(f"{self.path}: {wanted!r} {how}; its tools are {self.names()}")


def _norm(name: str) -> str:
    return re.sub(r"\s+", " ", name.strip().lower())


def _words(name: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", name)


def from_matrices(m: NDArray[np.float64], where: str, frames: NDArray[np.int64]
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(N, 4, 4) row-major rigid transforms (NaN where invalid) -> (positions, quaternions
    x, y, z, w); refuses one that is not rigid within :data:`MATRIX_TOL`, naming its frame."""
    n = m.shape[0]
    ok = np.all(np.isfinite(m.reshape(n, 16)), axis=1)
    rot = np.where(ok[:, None, None], m[:, :3, :3], np.eye(3))
    ortho = np.abs(np.einsum("nij,nkj->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rot)
    last = np.abs(np.where(ok[:, None], m[:, 3, :], [0.0, 0.0, 0.0, 1.0]) - [0.0, 0.0, 0.0, 1.0]).max(axis=1)
    bad = np.flatnonzero((ortho > MATRIX_TOL) | (np.abs(det - 1.0) > MATRIX_TOL) | (last > MATRIX_TOL))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{where}: frame {int(frames[i])}: the transform is not rigid (max |R R^T - I| = "
                         f"{ortho[i]:.3g}, det {det[i]:.6g}, last row {m[i, 3].tolist()}; tolerance {MATRIX_TOL:g})")
    q = np.full((n, 4), np.nan)
    if ok.any():  # scipy refuses an empty input
        q[ok] = Rotation.from_matrix(rot[ok]).as_quat()
    return np.where(ok[:, None], m[:, :3, 3], np.nan), q


@dataclass(frozen=True)
class ChainResult:
    """``tool`` in ``reference``'s frame at the tool's valid frames where the reference was
    valid too; ``dropped_tool`` / ``dropped_reference``: frames lost to each side's invalid
    frames; ``interpolated``: whether the reference was interpolated onto the tool's times."""

    poses: PoseLog
    dropped_tool: int
    dropped_reference: int
    interpolated: bool


def chain(reference: ToolTrack, tool: ToolTrack, where: str) -> ChainResult:
    """The tool in the reference's frame: T_ref_tool = inv(T_tracker_ref) T_tracker_tool.

    Both tracked in one file (the same time base): taken at the same frame, frames where either
    is invalid dropped. On different time bases the reference is interpolated (linear in
    position, slerp in rotation) onto the tool's times, but only between two valid reference
    frames at most twice its median frame interval apart. Refuses a chain whose two sides
    never share a valid frame."""
    same = reference.t_ns.shape == tool.t_ns.shape and bool(np.array_equal(reference.t_ns, tool.t_ns))
    if same:
        both = reference.valid & tool.valid
        t = tool.t_ns[both]
        rp, rq = reference.position[both], reference.orientation[both]
        tp, tq = tool.position[both], tool.orientation[both]
        lost_ref = int((tool.valid & ~reference.valid).sum())
    else:
        t_all, tp_all, tq_all = tool.t_ns[tool.valid], tool.position[tool.valid], tool.orientation[tool.valid]
        inside, rp, rq = _interpolate(reference, t_all)
        t, tp, tq = t_all[inside], tp_all[inside], tq_all[inside]
        lost_ref = int((~inside).sum())
    if t.size == 0:
        raise InputError(f"{where}: {tool.name} and {reference.name} never share a valid frame "
                         f"({tool.n_valid} and {reference.n_valid} valid frames); nothing to chain")
    r_ref = Rotation.from_quat(rq)
    pos = r_ref.inv().apply(tp - rp)
    rot = (r_ref.inv() * Rotation.from_quat(tq)).as_quat()
    poses = PoseLog(t.astype(np.int64), pos, rot, reference.name, tool.name)
    return ChainResult(poses, int((~tool.valid).sum()), lost_ref, not same)


def _interpolate(ref: ToolTrack, t: NDArray[np.int64]
                 ) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
    """The reference's pose at times ``t`` where two valid frames close enough bracket them."""
    rt = ref.t_ns[ref.valid]
    if rt.size < 2:
        return np.zeros(t.size, dtype=bool), np.zeros((0, 3)), np.zeros((0, 4))
    gap = 2 * float(np.median(np.diff(rt)))
    j = np.searchsorted(rt, t, side="right")  # rt[j - 1] <= t < rt[j]
    exact = (j > 0) & (rt[np.clip(j - 1, 0, rt.size - 1)] == t)
    between = (j > 0) & (j < rt.size)
    lo, hi = np.clip(j - 1, 0, rt.size - 1), np.clip(j, 0, rt.size - 1)
    close = between & ((rt[hi] - rt[lo]).astype(np.float64) <= gap)
    inside = exact | close
    x = (rt - rt[0]).astype(np.float64)  # from the first frame: epoch ns do not fit a float's mantissa
    xs = (t[inside] - rt[0]).astype(np.float64)
    pos = np.column_stack([np.interp(xs, x, ref.position[ref.valid][:, k]) for k in range(3)])
    slerp = Slerp(x, Rotation.from_quat(ref.orientation[ref.valid]))
    return inside, pos, slerp(xs).as_quat()
