"""What every command shares: error mapping, output helpers, argument parsers.

Results go to stdout (plain text or ``--json``); progress and messages go to stderr, so
that commands compose in shell pipelines.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from lmaps.errors import LmapsError


class LmapsGroup(TyperGroup):
    """Turns every LmapsError (and OS error) into one line on stderr and an exit code."""

    def main(self, *args: Any, **kwargs: Any) -> Any:
        """Exit quietly with 141 (128 + SIGPIPE, as ``head`` leaves other tools) when the
        reader of stdout went away: typer then exits 1, rich (help pages) too."""
        before = _stdout_id()
        try:
            return super().main(*args, **kwargs)
        except SystemExit as err:
            if err.code == 1 and _stdout_gone(before):
                raise SystemExit(PIPE_CLOSED) from None
            raise

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except BrokenPipeError:
            raise  # not an error of the command: main exits quietly
        except LmapsError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(err.exit_code) from None
        except OSError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(3) from None


#: ``--allow-unpinned`` of the commands that apply a registration (map export, navigate)
AllowUnpinnedOpt = Annotated[
    bool,
    typer.Option(
        "--allow-unpinned",
        help="Apply a registration (REG.h5) whose map could not pin every direction (lmaps register lists "
        "them as unconstrained; they stay where it started). Refused without it.",
    ),
]
PIPE_CLOSED = 141


def _stdout_id() -> tuple[int, int] | None:
    try:
        st = os.fstat(sys.stdout.fileno())
    except (OSError, ValueError):  # no real file descriptor (a test runner's buffer)
        return None
    return st.st_dev, st.st_ino


def _stdout_gone(before: tuple[int, int] | None) -> bool:
    """True after a write to a closed pipe: typer wraps stdout in PacifyFlushWrapper, rich
    points file descriptor 1 at os.devnull."""
    if type(sys.stdout).__name__ == "PacifyFlushWrapper":
        return True
    null = Path(os.devnull).stat()
    now = _stdout_id()
    return before is not None and now != before and now == (null.st_dev, null.st_ino)


def sub_app(help_text: str) -> typer.Typer:
    return typer.Typer(help=help_text, no_args_is_help=True, add_completion=False)


def peak_rss_mb() -> float:
    """The peak resident memory (MB = 2**20 bytes) of this process or of the largest of the
    children it waited for, whichever is larger (``getrusage`` ``ru_maxrss``: KiB on Linux,
    bytes on macOS)."""
    import resource

    scale = 2**20 if sys.platform == "darwin" else 2**10
    peak = max(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    return round(peak * scale / 2**20, 1)


#: the commands that can take a long recording: their ``--json`` ends with ``peak_rss_mb``
MEMORY_COMMANDS = frozenset({
    ("ingest",), ("inspect",), ("classify", "force", "apply"), ("classify", "audio", "apply"), ("classify", "fuse"),
    ("classify", "force", "train"), ("classify", "force", "eval"), ("classify", "audio", "train"), ("build",),
    ("synth", "milling"), ("session", "plot"), ("navigate", "replay"), ("pipeline",), ("removal", "view"),
})


def _command() -> tuple[str, ...]:
    """The running command's words after the program name (``("classify", "fuse")``)."""
    # typer carries its own click since 0.26 (the lower bound in pyproject.toml); the package
    # `click` itself may not be installed, so no fallback to it
    from typer._click.globals import get_current_context

    ctx = get_current_context(silent=True)
    return tuple(ctx.command_path.split()[1:]) if ctx is not None else ()


def emit_json(obj: Any) -> None:
    """One JSON document on stdout (strict JSON: NaN and infinities become null). The result
    of a command of :data:`MEMORY_COMMANDS` ends with ``peak_rss_mb`` (:func:`peak_rss_mb`,
    taken as it is printed)."""
    if isinstance(obj, dict) and "peak_rss_mb" not in obj and _command() in MEMORY_COMMANDS:
        obj = {**obj, "peak_rss_mb": peak_rss_mb()}
    sys.stdout.write(json.dumps(_finite(obj), indent=2, default=_json_default, allow_nan=False) + "\n")


def _finite(obj: Any) -> Any:
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if type(obj).__module__ == "numpy":
        return _finite(_json_default(obj))
    return obj


def _json_default(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def table(header: Sequence[str], rows: Sequence[Sequence[str]], indent: str = "") -> list[str]:
    """Lines of a text table: the first column left-aligned, the others right-aligned, each
    column as wide as its widest cell, two spaces between columns."""
    cells = [list(header), *(list(r) for r in rows)]
    widths = [max(len(r[i]) for r in cells) for i in range(len(cells[0]))]
    return [(indent + "  ".join([r[0].ljust(widths[0])]
                                + [c.rjust(w) for c, w in zip(r[1:], widths[1:], strict=True)])
             ).rstrip() for r in cells]


def parse_vector(text: str, n: int, name: str) -> tuple[float, ...]:
    """Parse 'X,Y,Z' (n numbers) for option ``name``."""
    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise typer.BadParameter(
            f"expected {n} comma-separated numbers, got {text!r}", param_hint=name
        ) from None
    if len(values) != n:
        raise typer.BadParameter(f"expected {n} comma-separated numbers, got {text!r}", param_hint=name)
    return values


class _BarReporter:
    """The workflow's Reporter for the terminal: a rich bar on stderr (when it is a tty)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def task(self, description: str, total: float | None) -> Any:
        return progress(description, total, self.enabled)


def cli_reporter(quiet: bool = False) -> Any:
    """A :class:`lmaps.workflow.Reporter` drawing progress bars on stderr unless ``quiet``."""
    return _BarReporter(not quiet)


@contextmanager
def progress(description: str, total: float | None, enabled: bool = True) -> Iterator[Any]:
    """A rich progress bar on stderr; yields a callable ``advance(n)``."""
    if not enabled or not sys.stderr.isatty():
        yield lambda n=1: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as bar:
        task = bar.add_task(description, total=total)
        yield _BarAdvance(bar, task)


class _BarAdvance:
    """``advance(n)`` for a rich bar; ``relabel(text)`` changes its description
    (:func:`lmaps.workflow._step.relabel`, e.g. the failures counted so far)."""

    def __init__(self, bar: Any, task: Any) -> None:
        self.bar, self.task = bar, task

    def __call__(self, n: float = 1) -> None:
        self.bar.advance(self.task, n)

    def relabel(self, description: str) -> None:
        self.bar.update(self.task, description=description)
