"""Issue 17 study (not a benchmark): does the removal view's gain hold when the sensor is
wrong 10-20 % of the time?

On a pipeline output of sample_data, each milling recording's fused timeline gets a share p
of its known readings (empty, bone, dura) replaced by one of the other two, drawn uniformly
(on top of the classifiers' own errors); its map is built again with the pipeline's own
``lmaps build`` command line; the removal law is fitted on the *other* recording's rebuilt
map, as the pipeline does; the PTM and the removal view are scored against the truth:

    lmaps pipeline sample_data -o OUT --quiet
    python benchmarks/study_removal_sensitivity.py OUT [--p 0,0.1,0.2] [--seed 7]
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from lmaps.formats.map_file import read_map, read_volumes
from lmaps.formats.timeline_file import read_timeline, write_timeline
from lmaps.mapping.views import project
from lmaps.scoring import score
from lmaps.workflow.removal import RemovalFitOptions, RemovalViewOptions, removal_fit, removal_view

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("milling-raster", "milling-brownian")


def corrupted(classes: Path, p: float, seed: int, out: Path) -> Path:
    """The timeline with a share ``p`` of its known readings (codes 1-3) replaced by another."""
    tf = read_timeline(classes)
    codes = tf.timeline.codes.copy()
    rng = np.random.default_rng(seed)
    known = np.flatnonzero(codes >= 1)
    flip = known[rng.random(known.size) < p]
    codes[flip] = (codes[flip] - 1 + rng.integers(1, 3, flip.size)) % 3 + 1
    write_timeline(out, dataclasses.replace(tf.timeline, codes=codes), tf.sensor, tf.provenance)
    return out


def build_line(pipeline_out: Path, name: str) -> list[str]:
    """The pipeline's own ``lmaps build`` arguments for a recording's map."""
    steps = (pipeline_out / "report.md").read_text().split("```")[-2].strip().splitlines()
    return shlex.split(next(x for x in steps if x.startswith("lmaps build") and f"{name}/map.h5" in x))[2:]


def rebuilt(pipeline_out: Path, name: str, classes: Path, output: Path) -> Path:
    """The map built again by the pipeline's command line, from ``classes`` (run from the
    project's root, where the README runs the pipeline: its paths may be relative to it)."""
    args = build_line(pipeline_out, name)
    args[args.index("--classes") + 1] = str(classes)
    args[args.index("-o") + 1] = str(output)
    exe = Path(sys.executable).with_name("lmaps")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "lmaps.cli.main"]
    subprocess.run([*cmd, "build", *args, "--quiet"], cwd=ROOT, check=True, capture_output=True)
    return output


def study(pipeline_out: Path, shares: list[float], seed: int, work: Path) -> list[tuple[float, str, tuple[int, int],
                                                                                    tuple[int, int]]]:
    rows = []
    for p in shares:
        maps = {n: rebuilt(pipeline_out, n, corrupted(pipeline_out / n / "classes.h5", p, seed, work / f"{n}.h5"),
                           work / f"map-{n}.h5") for n in NAMES}
        for n in NAMES:
            other = NAMES[1 - NAMES.index(n)]
            law = work / f"law-{n}.h5"
            removal_fit(RemovalFitOptions(maps=(maps[other],), sessions=(pipeline_out / other / "session.h5",),
                                          truths=(ROOT / "sample_data" / other / "truth.h5",), output=law))
            view = removal_view(RemovalViewOptions(map=maps[n], session=pipeline_out / n / "session.h5", law=law,
                                                   output=work / f"view-{n}.h5"))
            _, labels, vols = read_volumes(ROOT / "sample_data" / n / "truth.h5")
            m = read_map(maps[n]).map
            a = score(project(m.histories(), "ptm").reshape(m.grid.shape), vols["initial"], labels)
            b = score(view.volume, vols["initial"], labels)
            rows.append((p, n, (a.correct, a.incorrect), (b.correct, b.incorrect)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="an lmaps pipeline output folder of sample_data")
    ap.add_argument("--p", default="0,0.1,0.2", help="the shares of readings made wrong")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for p, n, a, b in study(args.out.resolve(), [float(x) for x in args.p.split(",")], args.seed, Path(tmp)):
            print(f"p = {p:.2f}  {n:17}  PTM {a[0]} / {a[1]} ({a[0] / sum(a):.1%})   "
                  f"removal view {b[0]} / {b[1]} ({b[0] / sum(b):.1%})")


if __name__ == "__main__":
    main()
