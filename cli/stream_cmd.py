"""`lmaps classify audio stream`: the CLI side of :func:`lmaps.workflow.classify.stream_audio`.

Prints ``listening on HOST:PORT`` on stderr once the server listens (useful with
``--port 0``) and ``sent N results`` when the client has had them all.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer


def run_stream(model: Path, *, file: Path | None, stdin: bool, stdin_format: str, rate: int,
               realtime: bool, host: str, port: int, chunk: int, t0_ns: int | None, smooth: str = "none") -> None:
    """Build the options, run the stream step, print where it listens and what it sent."""
    from lmaps.workflow.classify import StreamOptions, stream_audio

    options = StreamOptions(model, file=file, stdin=stdin, stdin_format=stdin_format,  # type: ignore[arg-type]
                            rate=rate, realtime=realtime, host=host, port=port, chunk=chunk, t0_ns=t0_ns,
                            smooth=smooth)

    def announce(h: str, p: int) -> None:
        typer.echo(f"listening on {h}:{p}", err=True)
        sys.stderr.flush()

    r = stream_audio(options, on_listen=announce)
    typer.echo(f"sent {r.sent} results", err=True)
