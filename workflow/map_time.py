"""Times given to map commands (``--time``): seconds from the map's time origin, or an
absolute time on the recordings' clock.

A map's histories are float seconds from its origin ``t0_ns`` (int64 ns on the clock the
map file names; see :mod:`lmaps.formats.map_file`). ``--time`` takes either

- ``12.5``: seconds from the origin (may be negative: before the map's first entry);
- ``@1700000000.25``: an absolute time in epoch seconds (exact to the nanosecond);
- ``2023-11-14T22:13:20.25+00:00`` (or ``...Z``): ISO 8601 with a zone (a time without a
  zone is refused: it would depend on the computer's zone).

An absolute time needs a map that records its origin: a version-1 map file (clock
``unknown``) takes seconds only.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from decimal import Decimal, InvalidOperation

from lmaps.errors import InputError

__all__ = ["TIME_HELP", "MapTime"]

TIME_HELP = (
    "seconds from the map's time origin (e.g. 12.5), or an absolute time on the recordings' "
    "clock: @EPOCH_SECONDS (e.g. @1700000000.25) or ISO 8601 with a zone (e.g. 2023-11-14T22:13:20Z)"
)
_FRACTION = re.compile(r"(T\d{2}:\d{2}:\d{2})[.,](\d+)")
_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)


@dataclass(frozen=True)
class MapTime:
    """One ``--time``: ``relative_s`` seconds from the map's origin, or ``absolute_ns`` ns
    since the epoch on the recordings' clock (exactly one of them is set)."""

    relative_s: float | None = None
    absolute_ns: int | None = None

    @classmethod
    def parse(cls, text: str, option: str = "--time") -> MapTime:
        """``12.5`` (s from the origin), ``@1700000000.25`` (epoch s) or ISO 8601 with a zone."""
        s = text.strip()
        if s.startswith("@"):
            try:
                sec = Decimal(s[1:])
            except InvalidOperation:
                raise InputError(f"{option} {text}: not epoch seconds after '@' (e.g. @1700000000.25)") from None
            if not sec.is_finite():
                raise InputError(f"{option} {text}: must be a finite number of seconds")
            return cls(absolute_ns=int(sec * 1_000_000_000))
        try:
            value = float(s)
        except ValueError:
            return cls(absolute_ns=_iso_ns(s, text, option))
        if not math.isfinite(value):
            raise InputError(f"{option} must be a finite number of seconds, got {text}")
        return cls(relative_s=value)

    @classmethod
    def of(cls, value: MapTime | float | None) -> MapTime | None:
        """A MapTime from a MapTime, plain seconds from the origin, or None."""
        if value is None or isinstance(value, MapTime):
            return value
        return cls(relative_s=float(value))

    @property
    def is_absolute(self) -> bool:
        return self.absolute_ns is not None

    def is_finite(self) -> bool:
        return self.absolute_ns is not None or (self.relative_s is not None and math.isfinite(self.relative_s))

    def seconds(self, t0_ns: int, clock: str = "recording") -> float:
        """Seconds from the origin ``t0_ns`` (ns). An absolute time on a map whose clock is
        ``unknown`` (a version-1 file, no origin recorded) is an InputError."""
        if self.absolute_ns is None:
            assert self.relative_s is not None
            return self.relative_s
        if clock == "unknown":
            raise InputError(
                f"--time {self}: this map file records no time origin (written before format version 2); "
                "give seconds from its first entry instead"
            )
        return (self.absolute_ns - int(t0_ns)) * 1e-9  # integer difference first: exact to the ns

    def __str__(self) -> str:
        """The command-line spelling (``12.5`` or ``@1700000000.25``), parsed back to itself."""
        if self.absolute_ns is None:
            return repr(self.relative_s)
        sign = "-" if self.absolute_ns < 0 else ""
        sec, ns = divmod(abs(self.absolute_ns), 1_000_000_000)
        return f"@{sign}{sec}" + (f".{ns:09d}".rstrip("0") if ns else "")


def _iso_ns(s: str, text: str, option: str) -> int:
    """ns since the epoch of an ISO 8601 time with a zone (fractions to the ns)."""
    extra_ns = 0
    m = _FRACTION.search(s)
    if m:  # datetime keeps microseconds only: take the fraction apart
        digits = (m.group(2) + "0" * 9)[:9]
        extra_ns = int(digits)
        s = s[: m.start()] + m.group(1) + s[m.end() :]
    try:
        when = datetime.fromisoformat(s.replace("Z", "+00:00").replace("z", "+00:00"))
    except ValueError:
        raise InputError(f"{option} {text}: not a time; give {TIME_HELP}") from None
    if when.tzinfo is None:
        raise InputError(f"{option} {text}: an ISO 8601 time needs a zone (e.g. Z or +01:00)")
    delta = when - _EPOCH
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000 + extra_ns
