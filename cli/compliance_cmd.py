"""`lmaps compliance ...`: estimate the tool's compliance and correct tip positions."""

from __future__ import annotations

from lmaps.cli._common import sub_app

app = sub_app("Estimate tool compliance (deflection under load) and correct poses.")
