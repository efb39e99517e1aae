"""What every workflow step shares: options that know their command line, results that
know their JSON, a progress reporter, and the scope that protects a step's inputs.

A step is a plain function ``step(options, reporter=...) -> Result``. Its options record is
frozen and each field says how it appears on the ``lmaps`` command line (``arg``), so that
``options.to_argv()`` is the command a user would type to run the same step alone: the CLI
parses into the record, the pipeline and notebooks build it directly, and both record the
same command line in the artefact's provenance.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import shlex
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

__all__ = ["NO_REPORT", "Reporter", "StepOptions", "StepResult", "arg", "jsonable", "relabel", "step_scope"]


def arg(
    default: Any = dataclasses.MISSING,
    *,
    flag: str | None = None,
    positional: bool = False,
    many: bool = False,
    argv: bool = True,
) -> Any:
    """A field of a step's options, with how it is spelled on the command line.

    ``flag`` defaults to ``--field-name``; ``positional`` fields come first, in order;
    ``many`` repeats the flag (or the positional) once per item of a sequence, where a plain
    tuple is one comma-separated value (a vector ``X,Y,Z``); ``argv=False`` keeps a field off
    the command line (e.g. a value the CLI takes from a file).
    """
    meta = {"flag": flag, "positional": positional, "many": many, "argv": argv}
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable defaults are not allowed in step options; use a tuple")
    return dataclasses.field(default=default, metadata=meta)


def _word(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, (tuple, list)):
        return ",".join(_word(v) for v in value)
    return str(value)


@dataclasses.dataclass(frozen=True)
class StepOptions:
    """Base of every step's options; subclasses set ``command`` and their fields."""

    command: ClassVar[tuple[str, ...]] = ()

    def to_argv(self) -> tuple[str, ...]:
        """The equivalent ``lmaps ...`` command line, defaults left out."""
        head: list[str] = ["lmaps", *self.command]
        positional: list[str] = []
        flags: list[str] = []
        for f in dataclasses.fields(self):
            if not f.metadata.get("argv", True):
                continue
            value = getattr(self, f.name)
            if value is None or (f.default is not dataclasses.MISSING and _same(value, f.default)):
                continue
            name = f.metadata.get("flag") or "--" + f.name.replace("_", "-")
            items = list(value) if f.metadata.get("many") else [value]
            if f.metadata.get("positional"):
                positional += [_word(v) for v in items]
            elif isinstance(value, bool):
                flags.append(name if value else "--no-" + name.removeprefix("--"))
            else:
                for v in items:
                    flags += [name, _word(v)]
        return (*head, *positional, *flags)

    def command_line(self) -> str:
        """``to_argv()`` as one shell-quoted line (what provenance and reports record)."""
        return shlex.join(self.to_argv())


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(a == b)
    except ValueError:  # numpy arrays
        return False


def jsonable(obj: Any) -> Any:
    """Plain JSON values for a result: dataclasses as dicts, paths as strings, numpy as
    lists and numbers, non-finite floats as None (strict JSON)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if isinstance(obj, StepResult):
            return obj.to_json()
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


@dataclasses.dataclass(frozen=True)
class StepResult:
    """Base of every step's result; ``to_json()`` is what ``--json`` prints.

    Fields whose metadata has ``json=False`` (e.g. arrays kept for the caller) are left out.
    """

    def to_json(self) -> dict[str, Any]:
        return {
            f.name: jsonable(getattr(self, f.name))
            for f in dataclasses.fields(self)
            if f.metadata.get("json", True)
            and not (f.metadata.get("omit_none") and getattr(self, f.name) is None)
        }


def internal(default: Any = dataclasses.MISSING, **kw: Any) -> Any:
    """A result field kept for Python callers and left out of ``to_json()``."""
    return dataclasses.field(default=default, metadata={"json": False}, **kw)


def omit_none() -> Any:
    """An optional result field that ``to_json()`` leaves out while it is None (a key that
    appears only where it applies)."""
    return dataclasses.field(default=None, metadata={"omit_none": True})


Advance = Callable[[float], None]


class Reporter(Protocol):
    """Where a long step reports progress. The CLI draws a bar on stderr; a notebook or a
    batch worker may pass its own; the default reports nothing."""

    def task(self, description: str, total: float | None) -> contextlib.AbstractContextManager[Advance]: ...


def relabel(advance: Advance, description: str) -> None:
    """Change the description of the bar that ``advance`` moves (e.g. "pipeline (1 failed)").
    Optional for a Reporter: its advance callable may carry a ``relabel(description)``
    method; one without it (a plain function, as before) ignores the call."""
    method = getattr(advance, "relabel", None)
    if callable(method):
        method(description)


class _Silent:
    @contextlib.contextmanager
    def task(self, description: str, total: float | None) -> Iterator[Advance]:
        def advance(n: float = 1) -> None:
            return None

        yield advance


NO_REPORT: Reporter = _Silent()


@contextlib.contextmanager
def step_scope() -> Iterator[None]:
    """Run one step: the inputs it registers (``Provenance.capture``) are protected from
    being overwritten by its own outputs, and forgotten when it ends, so the next step of
    a pipeline or notebook may write where this one read."""
    from lmaps.formats._atomic import unprotect_all

    unprotect_all()
    try:
        yield
    finally:
        unprotect_all()


def check_distinct(outputs: Sequence[Path], inputs: Sequence[Path]) -> None:
    """Refuse an output that is one of the step's inputs, before any work."""
    from lmaps.errors import FormatError

    ins = {p.resolve() for p in inputs if p.exists()}
    for out in outputs:
        if out.resolve() in ins:
            raise FormatError(f"{out}: the output would overwrite an input of this step; choose another name")
