"""The steps users run, as typed functions from files to files.

Each step takes a frozen options record and returns a frozen result record:
``result = build(BuildOptions(...))``; ``result.to_json()`` is what the CLI prints with
``--json`` and ``options.to_argv()`` the equivalent ``lmaps`` command line. The CLI, the
pipeline, batch engines and notebooks all call these functions; none calls the CLI.
"""

from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult
from lmaps.workflow.build import BuildOptions, BuildResult, build

__all__ = [
    "NO_REPORT",
    "BuildOptions",
    "BuildResult",
    "Reporter",
    "StepOptions",
    "StepResult",
    "build",
]
