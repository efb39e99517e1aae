"""The pipeline's removal task (issue 17): per milling recording, the force's removal law
fitted on the *other* milling recordings whose initial environment is known (never on its
own truth, as the classifiers are trained on the others), and the map's removal view with it
(``map-removal.h5``), scored where the recording has a truth. A recording without a truth
gets the view from the law of those that have one (e.g. phantoms in the same folder)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import LmapsError
from lmaps.workflow.pipeline_milling import Run
from lmaps.workflow.pipeline_result import MillingRun, RecordingRun, RemovalRun, RemovalSkipped
from lmaps.workflow.truth_eval import Counts

__all__ = ["removal_run"]

READING = "bone"  # whose readings the view empties (the pipeline's maps use the default label table)


def removal_run(run: Run, out: Path, m: MillingRun, session: Path,
                others: tuple[tuple[MillingRun, RecordingRun], ...], given: Path | None = None
                ) -> RemovalRun | RemovalSkipped:
    """Fit the law on ``others`` (milled recordings with their ingest) that have a truth, or
    take the ``given`` one, and view ``m``'s map with it."""
    from lmaps.formats.removal_file import read_removal_law
    from lmaps.formats.session_blocks import stream_info
    from lmaps.workflow.removal import RemovalFitOptions, RemovalViewOptions, removal_fit, removal_view

    where = run.manifest.where(next(r.key for r in run.manifest.recordings if r.name == m.name))
    if stream_info(session, "force") is None:
        return RemovalSkipped("the session has no force stream")
    d = out / m.name
    if given is not None:
        law_file = read_removal_law(given)
        view = run.step(removal_view, RemovalViewOptions(map=m.map, session=session, law=given,
                                                         output=d / "map-removal.h5"), where)
        given_law = law_file.fit.law
        return RemovalRun(given, (), given_law.c_n, given_law.p, law_file.fit.points, view.output, view.emptied,
                          None if m.truth is None else _score(view.volume, m.truth, m.map))
    fit_on = tuple((o, r) for o, r in others if o.truth is not None and o.name != m.name)
    if not fit_on:
        return RemovalSkipped("no other milling recording has a truth to fit the removal law on")
    fit = RemovalFitOptions(maps=tuple(o.map for o, _ in fit_on), sessions=tuple(r.session for _, r in fit_on),
                            truths=tuple(o.truth for o, _ in fit_on if o.truth is not None), reading=READING,
                            output=d / "removal-law.h5")
    try:
        law = run.step(removal_fit, fit, where)
    except LmapsError as err:  # too few cuts on the others: no law, not a failed recording
        return RemovalSkipped(f"the removal law could not be fitted: {' '.join(str(err).split())}")
    view = run.step(removal_view, RemovalViewOptions(map=m.map, session=session, law=fit.output,
                                                     output=d / "map-removal.h5"), where)
    ptm = None
    if m.truth is not None:
        ptm = _score(view.volume, m.truth, m.map)
    return RemovalRun(fit.output, tuple(o.name for o, _ in fit_on), law.c_n, law.p, law.points, view.output,
                      view.emptied, ptm)


def _score(view: NDArray[np.uint8], truth: Path, map_path: Path) -> Counts:
    """The view (on the map's grid, as the step returned it) against the truth's initial
    environment."""
    from lmaps.formats.map_file import read_grid, read_volumes
    from lmaps.scoring import check_same_grid, check_same_labels, score

    grid, labels = read_grid(map_path)
    tgrid, tlabels, tvols = read_volumes(truth)
    check_same_grid(tgrid, grid, str(truth), str(map_path))
    check_same_labels(tlabels, labels, str(truth), str(map_path))
    s = score(view, np.asarray(tvols["initial"]), labels)
    return Counts(s.correct, s.incorrect)
