"""How a robot CSV log is laid out: the column names, units and orientation convention.

:class:`CsvConventions` is the typed record that ``lmaps ingest`` / ``lmaps inspect`` build
from ``--columns``, ``--time-unit``, ``--rate``, ``--length-unit``, ``--angle-unit``,
``--orientation``, ``--quat-order`` and ``--matrix-order``; :class:`CsvFile` gives one CSV
input conventions of its own (``--csv-file "PATH;time-unit=ms;columns=t=stamp"``).

Column references (the right-hand side of ``NAME=COLUMN``) are header names, or ``#N``: the
0-based column index, so that repeated header names stay addressable.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path

from lmaps.errors import InputError

__all__ = [
    "BLOCKS",
    "CANONICAL",
    "CsvConventions",
    "CsvFile",
    "format_columns",
    "parse_columns",
]

POSITION = ("x", "y", "z")
QUAT = ("qx", "qy", "qz", "qw")
EULER = ("a", "b", "c")
ROTVEC = ("rx", "ry", "rz")
FORCE = ("fx", "fy", "fz")
TORQUE = ("tx", "ty", "tz")
MATRIX = tuple(f"m{i}{j}" for i in range(4) for j in range(4))
CANONICAL = ("t", "t_ns", *POSITION, *QUAT, *EULER, *ROTVEC, *FORCE, *TORQUE, *MATRIX)
# Blocks: NAME=FIRST maps the consecutive columns starting at FIRST (e.g. Franka's
# O_T_EE[0..15]); the order of their values is --quat-order / --matrix-order.
BLOCKS = {"p": 3, "q": 4, "m": 16}

TIME_UNITS = ("s", "ms", "us", "ns")
LENGTH_UNITS = ("mm", "m")
ANGLE_UNITS = ("deg", "rad")
ORIENTATIONS = ("auto", "quat", "euler", "rotvec", "matrix", "none")
QUAT_ORDERS = ("xyzw", "wxyz")
MATRIX_ORDERS = ("row", "column")


def parse_columns(text: str | None) -> dict[str, str]:
    """``"fx=Force_X,t=time,x=#9"`` -> ``{"fx": "Force_X", "t": "time", "x": "#9"}``."""
    out: dict[str, str] = {}
    for part in (text or "").split(","):
        if not part.strip():
            continue
        key, sep, value = part.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not value or (key not in CANONICAL and key not in BLOCKS):
            raise InputError(f"--columns: expected NAME=COLUMN with NAME one of "
                             f"{', '.join(CANONICAL[:21])}, m00..m33 or a block p, q, m; "
                             f"COLUMN a header name or #INDEX (0-based); got {part.strip()!r}")
        if value.startswith("#") and not value[1:].isdigit():
            raise InputError(f"--columns: {part.strip()!r}: a column index is # and a 0-based "
                             "number, e.g. x=#9")
        out[key] = value
    return out


def format_columns(columns: tuple[tuple[str, str], ...]) -> str:
    """The inverse of :func:`parse_columns`."""
    return ",".join(f"{k}={v}" for k, v in columns)


def _choice(name: str, value: str | None, allowed: tuple[str, ...]) -> None:
    if value is not None and value not in allowed:
        raise InputError(f"{name}: expected one of {', '.join(allowed)}, got {value!r}")


@dataclass(frozen=True)
class CsvConventions:
    """How to read the force and pose columns of a CSV log.

    columns : (canonical name or block, column reference) pairs; names not given keep their
        default header name (``t``, ``x``, ``qx``, ``fx``, ...).
    time_unit : unit of the ``t`` column (s, ms, us, ns); None: seconds (``t_ns`` is ns).
    rate_hz : fixed sample rate of a file without a time column (t = i / rate, Hz).
    length_unit : mm or m, for positions and a matrix's translation.
    angle_unit : deg or rad for Euler angles and rotation vectors; None: the convention's own
        (degrees for KUKA A, B, C; radians for a rotation vector).
    orientation : auto (by the columns present), quat, euler, rotvec, matrix, or none
        (position-only logs: identity orientation, stated in the session's source).
    quat_order : value order of a quaternion block ``q=FIRST``: xyzw or wxyz (scalar first).
    matrix_order : value order of a matrix block ``m=FIRST``: row (m00 m01 ...) or column
        (m00 m10 ..., as Franka's O_T_EE).
    """

    columns: tuple[tuple[str, str], ...] = ()
    time_unit: str | None = None
    rate_hz: float | None = None
    length_unit: str = "mm"
    angle_unit: str | None = None
    orientation: str = "auto"
    quat_order: str = "xyzw"
    matrix_order: str = "row"

    @property
    def mapping(self) -> dict[str, str]:
        return dict(self.columns)

    def check(self) -> None:
        """Refuse values that cannot be used (InputError naming the option)."""
        for key, value in self.columns:
            parse_columns(f"{key}={value}")
        _choice("--time-unit", self.time_unit, TIME_UNITS)
        _choice("--length-unit", self.length_unit, LENGTH_UNITS)
        _choice("--angle-unit", self.angle_unit, ANGLE_UNITS)
        _choice("--orientation", self.orientation, ORIENTATIONS)
        _choice("--quat-order", self.quat_order, QUAT_ORDERS)
        _choice("--matrix-order", self.matrix_order, MATRIX_ORDERS)
        if self.rate_hz is not None and not (self.rate_hz > 0 and self.rate_hz < float("inf")):
            raise InputError(f"--rate must be a positive number of Hz, got {self.rate_hz}")

    def to_spec(self) -> str:
        """``key=value`` items joined by ``;`` (non-default values), as ``--csv-file`` takes."""
        out = []
        for f in fields(self):
            value = getattr(self, f.name)
            if value == f.default:
                continue
            key = {"rate_hz": "rate"}.get(f.name, f.name).replace("_", "-")
            text = format_columns(value) if f.name == "columns" else (
                repr(value) if isinstance(value, float) else str(value))
            out.append(f"{key}={text}")
        return ";".join(out)

    @classmethod
    def from_spec(cls, text: str, where: str = "--csv-file") -> CsvConventions:
        keys = {"columns", "time-unit", "rate", "length-unit", "angle-unit", "orientation",
                "quat-order", "matrix-order"}
        conv = cls()
        for item in text.split(";"):
            if not item.strip():
                continue
            key, sep, value = item.strip().partition("=")
            if not sep or key not in keys:
                raise InputError(f"{where}: expected KEY=VALUE with KEY one of "
                                 f"{', '.join(sorted(keys))}; got {item.strip()!r}")
            if key == "columns":
                conv = replace(conv, columns=tuple(parse_columns(value).items()))
            elif key == "rate":
                try:
                    conv = replace(conv, rate_hz=float(value))
                except ValueError:
                    raise InputError(f"{where}: rate={value!r} is not a number of Hz") from None
            else:
                setting: dict[str, str] = {key.replace("-", "_"): value}
                conv = replace(conv, **setting)  # type: ignore[arg-type]
        conv.check()
        return conv


@dataclass(frozen=True)
class CsvFile:
    """Conventions for one CSV input, overriding the call's CSV options for that file.

    On the command line: ``--csv-file "PATH;KEY=VALUE;..."`` with the keys of
    :meth:`CsvConventions.to_spec`; keys not given take their defaults.
    """

    path: Path
    conventions: CsvConventions

    def to_spec(self) -> str:
        spec = self.conventions.to_spec()
        return f"{self.path};{spec}" if spec else str(self.path)

    def __str__(self) -> str:  # the command-line word (StepOptions.to_argv)
        return self.to_spec()

    @classmethod
    def parse(cls, text: str) -> CsvFile:
        path, _, spec = text.partition(";")
        if not path.strip():
            raise InputError(f"--csv-file: expected PATH;KEY=VALUE;..., got {text!r}")
        return cls(Path(path.strip()), CsvConventions.from_spec(spec, f"--csv-file {path.strip()}"))
