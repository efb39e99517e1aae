"""One exception tree for lmaps.

The command line prints ``str(err)`` as a single line and exits with ``err.exit_code``;
messages therefore name the file or parameter, the offending value and, where there is one,
the remedy.
"""


class LmapsError(Exception):
    """Root of every error lmaps raises on purpose."""

    exit_code = 1


class InputError(LmapsError):
    """Values that cannot be used: NaN, times going backwards, wrong shapes or units."""

    exit_code = 2


class GridError(InputError):
    """A grid that cannot exist (non-positive sizes) or a position it cannot hold."""


class LabelError(InputError):
    """A label code or name that is not in the label table."""


class FormatError(LmapsError):
    """A file that is missing, corrupt, truncated, of another kind or of a newer version."""

    exit_code = 3


class CalibrationError(LmapsError):
    """Calibration or compliance data that cannot determine the answer (degenerate poses)."""

    exit_code = 4


class ClassifierError(LmapsError):
    """Training or applying a local-sensor classifier failed (too few samples, no labels)."""

    exit_code = 5
