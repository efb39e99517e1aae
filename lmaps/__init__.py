"""lmaps: maps from tool-based local sensors.

The computational core: pure functions and frozen records on numpy arrays, no file I/O.
File formats live in :mod:`lmaps.formats`, the command line in :mod:`lmaps.cli`.
"""

from lmaps._version import __version__
from lmaps.errors import LmapsError

__all__ = ["LmapsError", "__version__"]
