"""Exporting the history of a one-hour map at 0.25 mm, one frame a second (issue 14).

    python benchmarks/bench_export.py                # the first 10 minutes of the hour (about a minute)
    python benchmarks/bench_export.py --minutes 60   # the whole hour (about 5 minutes)

The map is bench_build.py's synthetic hour (a raster at 3 mm/s over a 40 mm cube, 300
classifier entries/s, 160^3 voxels of 0.25 mm, Optimizations 1+2), built from its first
``--minutes``. Each format writes the map ``as_of`` every ``--every`` seconds: ``.mcap``
(Foxglove: one VoxelGrid per frame plus a /tf and a label message per entry) and, when
``lmaps.formats.export_nrrd.write_seq_nrrd`` exists, ``.seq.nrrd`` (3D Slicer). A shorter
run is extrapolated to the hour linearly in frames, which under-estimates the .mcap: its
frames are cropped to the known box, which keeps growing (10 minutes extrapolated gave 65 s
and 126 MB; the hour measured 128 s and 197 MB). .seq.nrrd frames are full volumes, so its
extrapolation holds. Wall-clock seconds on a shared machine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_build import recording

from lmaps.building.build import build_map
from lmaps.calibration.compliance import Compliance
from lmaps.calibration.tool import ToolModel
from lmaps.formats.export_mcap import write_mcap
from lmaps.formats.export_request import ExportRequest, ExportSummary
from lmaps.mapping.grid import Grid


def writers() -> list[tuple[str, Callable[[ExportRequest], ExportSummary]]]:
    out: list[tuple[str, Callable[[ExportRequest], ExportSummary]]] = [(".mcap", write_mcap)]
    try:
        from lmaps.formats.export_nrrd import write_seq_nrrd
    except ImportError:
        print("(.seq.nrrd: lmaps.formats.export_nrrd.write_seq_nrrd not available; skipped)")
    else:
        out.append((".seq.nrrd", write_seq_nrrd))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="of the synthetic hour to build and export")
    ap.add_argument("--every", type=float, default=1.0, help="seconds between history frames")
    ap.add_argument("--keep", type=Path, default=None, help="folder to keep the files in (default: a temporary one)")
    args = ap.parse_args()
    seconds = args.minutes * 60
    t0 = time.perf_counter()
    poses, force, tl = recording(seconds)
    tool = ToolModel.from_blueprint([0.0, 0.0, 180.0])
    comp = Compliance.per_axis([0.065, 0.06, 0.02])
    grid = Grid((0.0, 0.0, 0.0), 0.25, (160, 160, 160))
    built = build_map(poses, tl, tool, force=force, compliance=comp, grid=grid)
    build_s = time.perf_counter() - t0
    m = built.map
    frames = np.arange(0.0, m.t_last + args.every, args.every)
    n = built.times_s.size
    print(
        f"{args.minutes:g} min map: {n} entries, {m.histories().n_runs} runs, built in {build_s:.1f} s; "
        f"{frames.size} frames every {args.every:g} s"
    )
    scale = 3600.0 / seconds
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for suffix, write in writers():
            req = ExportRequest(
                path=folder / f"hour{suffix}", map=m, view="as_of", frame_times_s=frames,
                frame_id="base", t0_ns=built.t0_ns, clock="recording", tool_t_s=built.times_s,
                tool_mm=built.tips.tips_mm, tool_labels=built.labels, tool_diameter_mm=4.5,
            )
            t1 = time.perf_counter()
            s = write(req)
            dt = time.perf_counter() - t1
            rows.append((suffix, s.frames, dt, s.bytes / 2**20, dt * scale, s.bytes / 2**20 * scale))
            for note in s.notes:
                print(f"  {suffix}: {note}")
    print(f"\n{'format':<10} {'frames':>7} {'seconds':>8} {'MB':>8} {'ms/frame':>9} {'hour s*':>8} {'hour MB*':>9}")
    for suffix, k, dt, mb, hs, hmb in rows:
        print(f"{suffix:<10} {k:>7} {dt:>8.1f} {mb:>8.1f} {dt / max(k, 1) * 1e3:>9.1f} {hs:>8.0f} {hmb:>9.0f}")
    if scale == 1.0:
        print("* measured: the whole hour")
    else:
        print(f"* extrapolated linearly from {args.minutes:g} min to the hour (x{scale:g})")


if __name__ == "__main__":
    main()
