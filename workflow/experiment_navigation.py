"""``lmaps experiment navigation``: closed-loop tool power control in the simulator (issue 15).

The closed loop and its metrics are :mod:`lmaps.simulation.navigation_loop`; this step runs
every controller, registration error, seed and latency, checks issue 15's targets and writes
``results.json`` (the rows), ``report.html`` / ``report.md`` and the figures into ``out``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, step_scope

__all__ = ["ExperimentNavigationOptions", "ExperimentNavigationResult", "experiment_navigation"]


@dataclass(frozen=True)
class ExperimentNavigationOptions(StepOptions):
    """Options of :func:`experiment_navigation`: the output folder, the seeds (registration
    directions), the latencies (ms) and registration errors (mm) swept, the sensor's
    misclassification probability ``confusion`` or a confusion matrix file (``.npy`` or CSV,
    rows the true label, columns the reported one, in the label table's order: unknown, empty,
    bone, dura), and the control margins (mm)."""

    command: ClassVar[tuple[str, ...]] = ("experiment", "navigation")

    out: Path = arg(Path("out/navigation"))
    seeds: int = arg(10)
    latency_ms: tuple[float, ...] = arg((0.0, 20.0, 50.0))
    registration_mm: tuple[float, ...] = arg((0.0, 1.0, 2.0))
    confusion: float = arg(0.0)
    confusion_file: Path | None = arg(None)
    safety_mm: float = arg(2.0)
    warning_mm: float = arg(3.0)

    def check(self) -> None:
        if self.seeds < 1:
            raise InputError(f"--seeds must be at least 1, got {self.seeds}")
        for name, values in (("--latency-ms", self.latency_ms), ("--registration-mm", self.registration_mm)):
            if not values:
                raise InputError(f"{name}: give at least one value")
            bad = [v for v in values if not (np.isfinite(v) and v >= 0)]
            if bad:
                raise InputError(f"{name}: {bad[0]} is not a finite number >= 0")
            if len(set(values)) != len(values):
                raise InputError(f"{name}: a value is repeated in {list(values)}")
        if not 0 <= self.confusion < 1:
            raise InputError(f"--confusion must be a probability in [0, 1), got {self.confusion}")
        if self.confusion and self.confusion_file is not None:
            raise InputError("give --confusion or --confusion-file, not both")
        if self.confusion_file is not None and not self.confusion_file.is_file():
            raise InputError(f"--confusion-file {self.confusion_file}: no such file")
        if self.out.exists() and not self.out.is_dir():
            raise InputError(f"{self.out}: exists and is not a folder")
        self.setup()  # margins

    def setup(self) -> Any:
        """The :class:`lmaps.simulation.navigation_loop.NavigationSetup` of these options."""
        from lmaps.simulation.navigation_loop import NavigationSetup

        return NavigationSetup(safety_mm=self.safety_mm, warning_mm=self.warning_mm)


@dataclass(frozen=True)
class ExperimentNavigationResult(StepResult):
    """The files written, issue 15's targets met (of those checked), the checks as
    ``{claim, holds, detail}``, and the seconds taken."""

    files: tuple[Path, ...]
    targets_met: int
    targets: int
    checks: tuple[dict[str, object], ...]
    seconds: float
    rows: tuple[dict[str, object], ...] = internal()  # results.json
    summary: tuple[dict[str, object], ...] = internal()


def _confusion(o: ExperimentNavigationOptions, n_labels: int) -> NDArray[np.float64] | None:
    from lmaps.simulation.experiment import misclassification

    if o.confusion_file is None:
        return misclassification(n_labels, o.confusion)
    path = o.confusion_file
    try:
        c = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError) as err:
        raise InputError(f"--confusion-file {path}: not a .npy or CSV matrix ({err})") from err
    c = np.asarray(c, dtype=np.float64)
    if c.shape != (n_labels, n_labels) or not np.all(np.isfinite(c)) or np.any(c < 0):
        raise InputError(
            f"--confusion-file {path}: need a {n_labels} x {n_labels} matrix of probabilities, got shape {c.shape}"
        )
    if not np.allclose(c.sum(axis=1), 1.0, atol=1e-6):
        raise InputError(f"--confusion-file {path}: each row (a true label) must sum to 1")
    return c


def experiment_navigation(
    options: ExperimentNavigationOptions, reporter: Reporter = NO_REPORT
) -> ExperimentNavigationResult:
    """Run the closed-loop experiment and write its results and report (see the module notes)."""
    from dataclasses import asdict

    from lmaps.formats.navigation_report import write_report
    from lmaps.formats.provenance import Provenance
    from lmaps.simulation import navigation_loop as nl

    o = options
    o.check()
    t0 = time.perf_counter()
    with step_scope():
        setup = o.setup()
        env = setup.environment()
        confusion = _confusion(o, len(env.labels))
        inputs = [o.confusion_file] if o.confusion_file is not None else []
        prov = Provenance.capture(
            {
                **setup.as_dict(),
                "seeds": o.seeds,
                "latency_ms": list(o.latency_ms),
                "registration_mm": list(o.registration_mm),
                "confusion": o.confusion,
            },
            inputs,
            o.command_line(),
        )
        o.out.mkdir(parents=True, exist_ok=True)
        total = len(o.registration_mm) * o.seeds * len(o.latency_ms) * len(nl.CONTROLLERS)
        with reporter.task("navigation runs", total) as advance:
            rows = nl.run_experiment(
                setup, o.seeds, o.registration_mm, o.latency_ms, confusion=confusion, on_run=lambda _row: advance(1)
            )
        summary = nl.summarise(rows)
        checks = nl.check_targets(summary)
        # the traces of one case for the slice figure: seed 0 at the largest error, middle latency
        reg = max(o.registration_mm)
        lat = sorted(o.latency_ms)[len(o.latency_ms) // 2]
        plan = nl.shifted_plan(setup, env, nl.registration_shift(0, reg))
        path = setup.path()
        finals = {
            c: nl.run_loop(setup, env, path, c, plan, lat / 1000, confusion=confusion, seed=0)[1].final
            for c in nl.CONTROLLERS
        }
        seconds = time.perf_counter() - t0
        files = write_report(
            o.out,
            rows=rows,
            summary=summary,
            checks=[asdict(c) for c in checks],
            setup=setup.as_dict(),
            options={
                "seeds": o.seeds,
                "latency_ms": list(o.latency_ms),
                "registration_mm": list(o.registration_mm),
                "confusion": o.confusion if o.confusion_file is None else str(o.confusion_file),
            },
            initial=env.volume,
            finals=finals,
            labels=env.labels,
            voxel_mm=setup.voxel_mm,
            case=f"seed 0, registration error {reg:g} mm, latency {lat:g} ms",
            seconds=seconds,
            provenance=f"lmaps {prov.lmaps_version}\n{prov.command_line}",
        )
    return ExperimentNavigationResult(
        files=tuple(files),
        targets_met=sum(c.holds for c in checks),
        targets=len(checks),
        checks=tuple(asdict(c) for c in checks),
        seconds=time.perf_counter() - t0,
        rows=tuple(rows),
        summary=tuple(summary),
    )
