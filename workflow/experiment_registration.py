"""``lmaps experiment registration``: maps registered to a misaligned CT in the simulator (issue 19).

The setup, the milling and the metrics are :mod:`lmaps.simulation.registration_experiment`;
this step runs every case and seed, checks issue 19's targets and writes ``results.json``,
``report.md`` / ``report.html`` and the figure into ``out``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lmaps.errors import InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, step_scope

__all__ = ["ExperimentRegistrationOptions", "ExperimentRegistrationResult", "experiment_registration"]


@dataclass(frozen=True)
class ExperimentRegistrationOptions(StepOptions):
    """Options of :func:`experiment_registration`: the output folder, the seeds (misalignment
    directions), the misalignment (mm, degrees), the shares of the path registered after, the
    sensor's misclassification probability, and which environments, paths and explorations."""

    command: ClassVar[tuple[str, ...]] = ("experiment", "registration")

    out: Path = arg(Path("out/registration"))
    seeds: int = arg(10)
    translation_mm: float = arg(2.0)
    rotation_deg: float = arg(3.0)
    fractions: tuple[float, ...] = arg((0.1, 0.25, 0.5, 1.0))
    confusion: float = arg(0.0)
    environments: tuple[str, ...] = arg(("ridged", "flat"))
    paths: tuple[str, ...] = arg(("raster", "brownian"))
    explorations: tuple[str, ...] = arg(("complete", "partial"))

    def check(self) -> None:
        from lmaps.simulation import registration_experiment as rx

        if self.seeds < 1:
            raise InputError(f"--seeds must be at least 1, got {self.seeds}")
        for flag, given, known in (("--environments", self.environments, rx.ENVIRONMENTS),
                                   ("--paths", self.paths, rx.PATHS),
                                   ("--explorations", self.explorations, rx.EXPLORATIONS)):
            bad = [x for x in given if x not in known]
            if not given or bad:
                raise InputError(f"{flag}: {bad[0] if bad else 'none given'}; choose from {', '.join(known)}")
        if len(set(self.fractions)) != len(self.fractions):
            raise InputError(f"--fractions: a value is repeated in {list(self.fractions)}")
        if self.out.exists() and not self.out.is_dir():
            raise InputError(f"{self.out}: exists and is not a folder")
        self.setup()

    def setup(self) -> Any:
        """The :class:`lmaps.simulation.registration_experiment.RegistrationSetup` of these options."""
        from lmaps.simulation.registration_experiment import RegistrationSetup

        for name, v in (("--translation-mm", self.translation_mm), ("--rotation-deg", self.rotation_deg)):
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a number >= 0, got {v}")
        if not 0 <= self.confusion < 1:
            raise InputError(f"--confusion must be a probability in [0, 1), got {self.confusion}")
        if not self.fractions or any(not (0 < f <= 1) for f in self.fractions):
            raise InputError(f"--fractions must lie in (0, 1], got {list(self.fractions)}")
        return RegistrationSetup(translation_mm=self.translation_mm, rotation_deg=self.rotation_deg,
                                 fractions=tuple(sorted(self.fractions)), confusion=self.confusion)


@dataclass(frozen=True)
class ExperimentRegistrationResult(StepResult):
    """The files written, issue 19's targets met (of those checked), the checks as
    ``{claim, holds, detail}``, and the seconds taken."""

    files: tuple[Path, ...]
    targets_met: int
    targets: int
    checks: tuple[dict[str, object], ...]
    seconds: float
    rows: tuple[dict[str, object], ...] = internal()
    summary: tuple[dict[str, object], ...] = internal()


def experiment_registration(
    options: ExperimentRegistrationOptions, reporter: Reporter = NO_REPORT
) -> ExperimentRegistrationResult:
    """Run the registration experiment and write its results and report (see the module notes)."""
    from dataclasses import asdict

    from lmaps.formats.provenance import Provenance
    from lmaps.formats.registration_report import write_report
    from lmaps.simulation import registration_experiment as rx

    o = options
    o.check()
    t0 = time.perf_counter()
    with step_scope():
        setup = o.setup()
        picked = {"seeds": o.seeds, "environments": list(o.environments), "paths": list(o.paths),
                  "explorations": list(o.explorations)}
        prov = Provenance.capture({**setup.as_dict(), **picked}, [], o.command_line())
        o.out.mkdir(parents=True, exist_ok=True)
        total = len(o.environments) * len(o.paths) * len(o.explorations) * o.seeds * len(setup.fractions)
        with reporter.task("registrations", total) as advance:
            rows = rx.run_experiment(setup, o.seeds, environments=o.environments, paths=o.paths,
                                     explorations=o.explorations, on_row=lambda _row: advance(1))
        summary = rx.summarise(rows)
        checks = rx.check_targets(summary, setup)
        files = write_report(o.out, rows=rows, summary=summary, checks=[asdict(c) for c in checks],
                             setup=setup.as_dict(), options=picked, seconds=time.perf_counter() - t0,
                             provenance=f"lmaps {prov.lmaps_version}\n{prov.command_line}")
    return ExperimentRegistrationResult(
        files=tuple(files),
        targets_met=sum(c.holds for c in checks),
        targets=len(checks),
        checks=tuple(asdict(c) for c in checks),
        seconds=time.perf_counter() - t0,
        rows=tuple(rows),
        summary=tuple(summary),
    )
