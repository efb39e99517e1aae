"""`lmaps map ...`: inspect, query and view map files."""

from __future__ import annotations

from lmaps.cli._common import sub_app

app = sub_app("Inspect, query and view map files.")
