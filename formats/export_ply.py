"""Label surfaces as a mesh (``.ply``, binary little-endian), for mesh viewers and printing.

For each exported label present in the volume (``request.view`` at ``request.time_s``),
marching cubes (scikit-image) at level 0.5 on that label's binary mask, padded by one
voxel of "not this label" so that every surface is closed (also at the grid's border). The
mask's values sit at voxel centres, so every vertex is the centre of a face between a
voxel of the label and one of another label (or outside the grid). Vertices are mapped to
the output frame's mm with ``voxel_to_world`` (voxel centres, then ``request.transform``).

Layout: ``element vertex`` with float x, y, z (mm), uchar red, green, blue (the label's
colour, as in the figures) and uchar label (the code); ``element face`` with ``list uchar
int vertex_indices`` and uchar label. Each label's surface has its own vertices. Triangles
are wound so that their normals point out of the label's voxels.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lmaps import __version__
from lmaps.formats._atomic import atomic_path
from lmaps.formats.export_request import ExportRequest, ExportSummary, voxel_to_world
from lmaps.formats.export_vtk import label_rgb, rigid_parts, selected_volume

__all__ = ["label_surface", "write_ply"]

_VERTEX = np.dtype([("xyz", "<f4", (3,)), ("rgb", "u1", (3,)), ("label", "u1")])
_FACE = np.dtype([("n", "u1"), ("idx", "<i4", (3,)), ("label", "u1")])


def label_surface(mask: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(V, 3) vertices in voxel index coordinates (voxel centres at integers) and (F, 3)
    triangles of the closed surface around the True voxels of ``mask`` (nx, ny, nz).
    Marching cubes runs on the mask's bounding box only (plus one voxel of padding)."""
    from skimage.measure import marching_cubes

    if not mask.any():
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    lo = [int(np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax)))[0]) for ax in range(3)]
    hi = [int(np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax)))[-1]) + 1 for ax in range(3)]
    box = mask[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    padded = np.pad(box, 1).astype(np.float32)
    verts, faces, _, _ = marching_cubes(padded, level=0.5, allow_degenerate=False)  # type: ignore[no-untyped-call]
    # padded index p is box index p - 1, i.e. grid index p - 1 + lo
    v = verts.astype(np.float64) + (np.asarray(lo, dtype=np.float64) - 1.0)
    # scikit-image winds the triangles with normals into the mask (down its "descent" of a
    # bright object seen from outside); reversed, they point out, as viewers and printers expect
    return v, np.ascontiguousarray(faces[:, ::-1], dtype=np.int64)


def write_ply(request: ExportRequest) -> ExportSummary:
    """The surfaces of every label of ``request.label_codes()`` present in the view."""
    rigid_parts(request.transform)  # refuse before writing anything
    volume = selected_volume(request)
    rgb = label_rgb(request.map.labels)
    m = voxel_to_world(request)
    verts: list[NDArray[np.void]] = []
    faces: list[NDArray[np.void]] = []
    present: list[str] = []
    offset = 0
    for code in request.label_codes():
        v, f = label_surface(volume == code)
        if f.shape[0] == 0:
            continue
        present.append(request.map.labels.names[code])
        vr = np.zeros(v.shape[0], dtype=_VERTEX)
        vr["xyz"] = v @ m[:3, :3].T + m[:3, 3]
        vr["rgb"] = rgb[code]
        vr["label"] = code
        fr = np.zeros(f.shape[0], dtype=_FACE)
        fr["n"] = 3
        fr["idx"] = f + offset
        fr["label"] = code
        verts.append(vr)
        faces.append(fr)
        offset += v.shape[0]
    vertex = np.concatenate(verts) if verts else np.zeros(0, dtype=_VERTEX)
    face = np.concatenate(faces) if faces else np.zeros(0, dtype=_FACE)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment lmaps label surfaces: view {request.view}"
        + ("" if request.time_s is None else f" at {request.time_s!r} s")
        + f"; frame {' '.join(request.frame_id.split())}; units mm\n"
        f"comment labels {' '.join(present) or '(none)'}\n"
        f"comment lmaps {__version__}: {' '.join(request.command_line.split())}\n"
        f"comment source sha256 {request.source_sha256 or '-'}\n"
        f"element vertex {vertex.size}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "property uchar label\n"
        f"element face {face.size}\n"
        "property list uchar int vertex_indices\nproperty uchar label\n"
        "end_header\n"
    )
    with atomic_path(request.path) as tmp, tmp.open("wb") as out:
        out.write(header.encode("ascii", "replace"))
        out.write(vertex.tobytes())
        out.write(face.tobytes())
    notes = () if present else ("no exported label is present in the view: the mesh is empty",)
    return ExportSummary(frames=1, bytes=request.path.stat().st_size, files=(str(request.path),), notes=notes)
