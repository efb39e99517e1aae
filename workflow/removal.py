"""The removal steps (issue 17): ``lmaps removal fit`` (the law ``|F| = c rate^p`` from
recordings whose initial environment is known) and ``lmaps removal view`` (a map's PTM with
the material the force did not account for emptied; :mod:`lmaps.mapping.removal`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, step_scope

__all__ = ["MapEntries", "RemovalFitOptions", "RemovalFitResult", "RemovalViewOptions", "RemovalViewResult",
           "map_entries", "removal_fit", "removal_view"]

VIEW = "removal"


@dataclass(frozen=True, eq=False)
class MapEntries:
    """A map's entries as the removal needs them: times (s from the map's origin), tool
    centres (mm), the force on the tool in the map's frame (N), and each voxel's cut (the
    entry whose tool body first covered it, -1 where none did)."""

    times_s: NDArray[np.float64]
    centres_mm: NDArray[np.float64]
    force_n: NDArray[np.float64]
    cut_at: NDArray[np.int64]


def _check_session(map_path: Path, session: Path, recorded: tuple[tuple[str, str], ...], given: str) -> None:
    """Refuse a session the map was not built from (by hash), where the map names its inputs."""
    if recorded and given not in {h for _, h in recorded}:
        from lmaps.errors import FormatError

        raise FormatError(f"{session}: not the session {map_path} was built from (its inputs' hashes differ); "
                          "give the session the map was built from")


def map_entries(map_path: Path, m: Any, session: Path, tare_s: float) -> MapEntries:
    """The /timeline entries of the map in ``map_path`` (``m``, read from it), their forces
    from ``session`` (tared over its first ``tare_s`` s, turned into the map's frame by the
    poses: the sensor's axes are the flange's) and the voxels' cuts: those the map keeps
    (``lmaps build --votes``), else counted again from the timeline. The timeline and the
    session's streams are read in blocks (only the entries' own arrays are kept whole)."""
    from scipy.spatial.transform import Rotation

    from lmaps.building.stream import Window
    from lmaps.errors import FormatError
    from lmaps.formats.map_file import read_cut_entries, timeline_blocks
    from lmaps.formats.session_blocks import stream_blocks
    from lmaps.mapping.votes import VoteCounter
    from lmaps.sensing.features import tare_offsets
    from lmaps.transforms import interpolate

    if not m.settings.directional:
        raise FormatError(f"{map_path}: the map was built without the motion's direction (level "
                          f"{m.settings.level}), so no entry cuts; build it with --opt 1+2 or above")
    offset = tare_offsets(stream_blocks(session, "force"), tare_s)[0] if tare_s > 0 else np.zeros(3)
    forces = Window((b.t_ns, (b.force,)) for b in stream_blocks(session, "force"))
    poses = Window((b.t_ns, (b.orientation,)) for b in stream_blocks(session, "pose"))
    forces.start()
    poses.start()
    if forces.first_t is None or poses.t.size == 0:
        raise FormatError(f"{session}: the removal view needs the session's forces and poses, and one is empty")
    origin = forces.first_t
    stored = read_cut_entries(map_path)
    counter = VoteCounter(m.stencils, len(m.labels.names)) if stored is None else None
    cols: dict[str, list[NDArray[np.float64]]] = {"times_s": [], "positions_mm": [], "force": []}
    names = ("t_ns", "times_s", "positions_mm") + (("labels", "directions") if counter is not None else ())
    for b in timeline_blocks(map_path, names):
        t = np.asarray(b["t_ns"], np.int64)
        if t.size == 0:
            continue
        if counter is not None:
            counter.add(b["labels"], b["positions_mm"], b["directions"])
        last = int(t[-1])
        forces.fill_past(last)
        poses.fill_past(last)
        ft = (forces.t - origin).astype(np.float64)  # exact integers: the same from any window
        tq = (t - origin).astype(np.float64)
        sensor = np.column_stack([np.interp(tq, ft, forces.cols[0][:, k]) for k in range(3)]) - offset
        pt, first = np.unique(poses.t, return_index=True)
        # the orientations as the tips get them (held at the log's ends); positions unused
        _, q = interpolate(pt, np.zeros((pt.size, 3)), poses.cols[0][first], np.clip(t, pt[0], pt[-1]))
        cols["force"].append(Rotation.from_quat(q).apply(sensor))
        cols["times_s"].append(np.asarray(b["times_s"], np.float64))
        cols["positions_mm"].append(np.asarray(b["positions_mm"], np.float64))
        # keep the samples at and after the last at or before this block's end (the brackets)
        forces.keep_from(max(0, int(np.searchsorted(forces.t, last, side="right")) - 1))
        i = max(0, int(np.searchsorted(poses.t, last, side="right")) - 1)
        poses.keep_from(int(np.searchsorted(poses.t, poses.t[i], side="left")))
    if not cols["times_s"]:
        raise FormatError(f"{map_path}: the removal view needs the entries that built the map (its /timeline), "
                          "and this map has none; build it with lmaps build")
    times = np.concatenate(cols["times_s"])
    if counter is not None:
        cut_at = counter.cut_entries()
    else:
        assert stored is not None
        cut_at, counted = stored
        if counted != times.size:
            raise FormatError(f"{map_path}: its /votes counted {counted} entries, its /timeline holds {times.size}; "
                              "the file is damaged: build the map again")
    return MapEntries(times, np.concatenate(cols["positions_mm"]), np.concatenate(cols["force"]), cut_at)


# ---------------------------------------------------------------------------- fit


@dataclass(frozen=True)
class RemovalFitOptions(StepOptions):
    """Options of :func:`removal_fit` (``lmaps removal fit``): one map, its session and its
    truth (a file with the initial environment on the map's grid, e.g. a synthetic
    recording's truth.h5 or a phantom's volume file) per recording; window (s, half width),
    floor (N), tare (s) and reading as :class:`lmaps.mapping.removal.RemovalLaw` (the law
    counts every material of the initial environment: :func:`~lmaps.mapping.removal.material_mask`)."""

    command: ClassVar[tuple[str, ...]] = ("removal", "fit")

    maps: tuple[Path, ...] = arg((), flag="--map", many=True)
    sessions: tuple[Path, ...] = arg((), flag="--session", many=True)
    truths: tuple[Path, ...] = arg((), flag="--truth", many=True)
    window: float = arg(0.1)
    floor: float = arg(1.0)
    tare: float = arg(0.5)
    reading: str = arg("bone")
    output: Path = arg(Path("removal-law.h5"), flag="-o")
    plot: Path | None = arg(None)  # a PNG of the windows and the law

    def check(self) -> None:
        from lmaps.mapping.removal import RemovalLaw
        from lmaps.workflow.calibrate import check_output_folders

        n = len(self.maps)
        if n == 0 or len(self.sessions) != n or len(self.truths) != n:
            raise InputError(f"removal fit takes one --map, --session and --truth per recording; got "
                             f"{n} maps, {len(self.sessions)} sessions, {len(self.truths)} truths")
        RemovalLaw(1.0, 1.0, self.window, self.floor, self.reading, self.tare)  # the same refusals
        if self.output.suffix.lower() not in (".h5", ".hdf5"):
            raise InputError(f"-o {self.output}: a removal law is an HDF5 file; name it .h5")
        if self.plot is not None and self.plot.suffix.lower() != ".png":
            raise InputError(f"--plot {self.plot}: the figure is a PNG; name it .png")
        check_output_folders(output=self.output, plot=self.plot)


@dataclass(frozen=True)
class RemovalFitResult(StepResult):
    """The law written: ``|F| = c_n rate^p`` (rate in mm^3/s), fitted on ``points`` windows
    with ``log_rms`` the spread of log |F| about it."""

    output: Path
    c_n: float
    p: float
    points: int
    log_rms: float


def removal_fit(options: RemovalFitOptions, reporter: Reporter = NO_REPORT) -> RemovalFitResult:
    """Fit the removal law on recordings whose initial environment is known."""
    from lmaps.formats.map_file import read_map, read_volumes
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.removal_file import write_removal_law
    from lmaps.mapping.removal import fit_law, fit_windows, material_mask, material_per_entry
    from lmaps.scoring import check_same_grid, check_same_labels

    o = options
    o.check()
    with step_scope():
        prov = Provenance.capture({"window_s": o.window, "floor_n": o.floor, "tare_s": o.tare,
                                   "reading": o.reading, "material": "every label of the initial environment but empty",
                                   "rate_units": "mm^3/s", "force_units": "N"},
                                  [*o.maps, *o.sessions, *o.truths], o.command_line())
        hashes = dict(prov.inputs)
        rates, forces = [], []
        with reporter.task("fitting the removal law", len(o.maps)) as advance:
            for map_path, session, truth in zip(o.maps, o.sessions, o.truths, strict=True):
                mf = read_map(map_path)
                m = mf.map
                _check_session(map_path, session, mf.provenance.inputs, hashes[str(session)])
                grid, labels, vols = read_volumes(truth)
                check_same_grid(grid, m.grid, str(truth), str(map_path))
                check_same_labels(labels, m.labels, str(truth), str(map_path))
                if "initial" not in vols:
                    raise InputError(f"{truth}: no 'initial' volume (the environment before the cut)")
                if o.reading not in m.labels.names:
                    names = ", ".join(m.labels.names)
                    raise InputError(f"--reading {o.reading}: not a label of {map_path} ({names})")
                e = map_entries(map_path, m, session, o.tare)
                material = material_mask(np.asarray(vols["initial"]).reshape(-1))
                per_entry = material_per_entry(e.cut_at, material, e.times_s.size)
                r, f = fit_windows(e.times_s, np.linalg.norm(e.force_n, axis=1), per_entry,
                                   float(m.grid.voxel_mm) ** 3, o.window, o.floor)
                rates.append(r)
                forces.append(f)
                advance(1)
        fit = fit_law(np.concatenate(rates), np.concatenate(forces), o.window, o.floor, o.reading, o.tare)
        write_removal_law(o.output, fit, prov)
        if o.plot is not None:
            from lmaps.formats.removal_figure import removal_law_png

            removal_law_png(o.plot, fit, f"removal law {o.output.name}", o.command_line())
    return RemovalFitResult(o.output, fit.law.c_n, fit.law.p, fit.points, fit.log_rms)


# ---------------------------------------------------------------------------- view


@dataclass(frozen=True)
class RemovalViewOptions(StepOptions):
    """Options of :func:`removal_view` (``lmaps removal view``): the map, the session it was
    built from (its forces and poses), the law (``lmaps removal fit``), the volume to write."""

    command: ClassVar[tuple[str, ...]] = ("removal", "view")

    map: Path = arg(positional=True)
    session: Path = arg(positional=True)
    law: Path = arg(flag="--law")
    output: Path = arg(Path("removal.h5"), flag="-o")

    def check(self) -> None:
        if self.output.suffix.lower() not in (".h5", ".hdf5"):
            raise InputError(f"-o {self.output}: the removal view writes an HDF5 volume; name it .h5")


@dataclass(frozen=True)
class RemovalViewResult(StepResult):
    """The volume written (one volume named ``removal``); emptied: the voxels read as the
    law's reading (bone) that the force did not account for."""

    output: Path
    emptied: int
    counts: dict[str, int] = internal()
    volume: NDArray[np.uint8] = internal()


def removal_view(options: RemovalViewOptions, reporter: Reporter = NO_REPORT) -> RemovalViewResult:
    """Write the map's PTM with the cut material the force did not account for emptied."""
    from lmaps.formats.map_file import read_map, write_volume
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.removal_file import read_removal_law
    from lmaps.mapping.labels import EMPTY
    from lmaps.mapping.removal import material_counts, removal_projection
    from lmaps.mapping.views import project

    o = options
    o.check()
    with step_scope():
        law = read_removal_law(o.law).fit.law
        mf = read_map(o.map)
        m = mf.map
        if law.reading not in m.labels.names:
            raise InputError(f"{o.law}: the law empties '{law.reading}' readings, not a label of {o.map}")
        prov = Provenance.capture({"view": VIEW, "c_n": law.c_n, "p": law.p, "window_s": law.window_s,
                                   "floor_n": law.floor_n, "tare_s": law.tare_s, "reading": law.reading},
                                  [o.map, o.session, o.law], o.command_line())
        _check_session(o.map, o.session, mf.provenance.inputs, dict(prov.inputs)[str(o.session)])
        with reporter.task("removal view", None):
            e = map_entries(o.map, m, o.session, law.tare_s)
            sizes = np.bincount(e.cut_at[e.cut_at >= 0], minlength=e.times_s.size)
            keep = material_counts(law, e.times_s, np.linalg.norm(e.force_n, axis=1), sizes,
                                   float(m.grid.voxel_mm) ** 3)
            ptm = project(m.histories(), "ptm")
            code = m.labels.code(law.reading)
            flat = removal_projection(ptm, m.grid, e.cut_at, e.centres_mm, e.force_n, keep, code, EMPTY)
        vol = flat.reshape(m.grid.shape)
        write_volume(o.output, m.grid, m.labels, {VIEW: vol}, prov)
    counts = np.bincount(vol.ravel(), minlength=len(m.labels))
    return RemovalViewResult(
        output=o.output,
        emptied=int(((ptm == code) & (flat != code)).sum()),
        counts={n: int(c) for n, c in zip(m.labels.names, counts, strict=True)},
        volume=vol,
    )
