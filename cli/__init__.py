"""The lmaps command line (Typer): a thin layer over lmaps.formats and the core."""
