"""`lmaps classify audio stream`: the paper's audio-PC-to-controller link.

Listens on a TCP port, accepts one client, then classifies audio (a file paced in real time
or as fast as possible, or raw samples from stdin) and sends one JSON object per line per
result: ``{"seq": i, "t_ns": ..., "label": "bone", "code": 3, "score": 1.0}``; the
connection is closed after the last result. The listening address is printed on stderr
(``listening on HOST:PORT``), useful with ``--port 0``.

Time stamps: a file's samples are stamped from the file's start time (or ``--t0-ns``);
samples from stdin without ``--t0-ns`` are stamped from the wall clock at the moment the
first block has been read, *after* the client connected (the clock before ``accept()``
would make every stamp late by the client's connect delay).
"""

from __future__ import annotations

import json
import socket
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import typer


def result_lines(tl: Any, seq0: int) -> bytes:
    """The newline-delimited JSON of a timeline block."""
    out = []
    for i, (t, c, s) in enumerate(zip(tl.t_ns.tolist(), tl.codes.tolist(), tl.score.tolist(),
                                      strict=True)):
        out.append(json.dumps({"seq": seq0 + i, "t_ns": t, "label": tl.names[c], "code": c,
                               "score": None if s != s else round(s, 6)}))
    return ("\n".join(out) + "\n").encode() if out else b""


def _file_blocks(path: Path, chunk: int) -> tuple[Iterator[Any], int, int]:
    import numpy as np

    with path.open("rb") as fh:
        is_h5 = fh.read(8) == b"\x89HDF\r\n\x1a\n"
    if is_h5:
        from lmaps.formats.session import read_session

        sess = read_session(path)
        log = sess.require("audio", path)
    else:
        from lmaps.formats.audio_file import read_audio

        log, _ = read_audio(path, require_start=False)
    x = np.asarray(log.samples, np.float32)
    return (x[i:i + chunk] for i in range(0, x.size, chunk)), log.sample_rate, log.t0_ns


STDIN_DTYPES = {"s16le": "<i2", "f32le": "<f4"}


def _stdin_blocks(fmt: str, chunk: int) -> Iterator[Any]:
    """Blocks of raw samples from stdin; an unknown format is refused at once (not when the
    first block is read, which is after a client connected)."""
    from lmaps.errors import InputError

    dtype = STDIN_DTYPES.get(fmt)
    if dtype is None:
        raise InputError(f"--stdin-format: expected s16le or f32le, got {fmt!r}")
    return _read_stdin(fmt, dtype, chunk)


def _read_stdin(fmt: str, dtype: str, chunk: int) -> Iterator[Any]:
    import numpy as np

    size = np.dtype(dtype).itemsize
    buf = sys.stdin.buffer
    rest = b""
    while True:
        data = buf.read(chunk * size)
        if not data:
            break
        data = rest + data
        n = len(data) // size * size
        rest = data[n:]
        x = np.frombuffer(data[:n], dtype=dtype).astype(np.float32)
        yield x / 32768.0 if fmt == "s16le" else x


def serve(clf: Any, blocks: Iterator[Any], rate: int, t0_ns: int | None, *, host: str, port: int,
          realtime: bool, on_listen: Callable[[str, int], None] | None = None,
          accept_timeout: float | None = None) -> int:
    """Accept one client on (host, port), stream the results to it; returns results sent.

    ``t0_ns`` is the time stamp of the first sample; None takes the wall clock
    (``time.time_ns()``) when the first block has been read, after the client connected.
    """
    from lmaps.sensing.stream import AudioStream

    stream = AudioStream(clf, rate, t0_ns or 0)  # refuses a wrong rate before listening
    with socket.create_server((host, port)) as srv:
        srv.settimeout(accept_timeout)
        h, p = srv.getsockname()[:2]
        if on_listen is not None:
            on_listen(h, p)
        conn, _ = srv.accept()
        with conn:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sent, samples = 0, 0
            start = time.monotonic()
            for block in blocks:
                if t0_ns is None:  # the first block has just been read: its clock is t0
                    t0_ns = stream.t0_ns = time.time_ns()
                samples += len(block)
                if realtime:
                    delay = start + samples / rate - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                tl = stream.feed(block)
                if len(tl):
                    try:
                        conn.sendall(result_lines(tl, sent))
                    except (BrokenPipeError, ConnectionResetError):
                        return sent
                    sent += len(tl)
            return sent


def run_stream(model: Path, *, file: Path | None, stdin: bool, stdin_format: str, rate: int,
               realtime: bool, host: str, port: int, chunk: int, t0_ns: int | None) -> None:
    from lmaps.errors import InputError
    from lmaps.formats.model_file import read_model

    if (file is None) == (not stdin):
        raise InputError("give exactly one source: --file PATH or --stdin")
    clf = read_model(model, "audio").classifier
    start: int | None
    if file is not None:
        blocks, sr, t0 = _file_blocks(file, chunk)
        if sr != clf.config.sample_rate:  # type: ignore[union-attr]
            raise InputError(f"{file}: sampled at {sr} Hz, the model needs "
                             f"{clf.config.sample_rate} Hz; resample the file first")  # type: ignore[union-attr]
        start = t0 if t0_ns is None else t0_ns
    else:
        blocks, sr = _stdin_blocks(stdin_format, chunk), rate
        start = t0_ns  # None: serve() stamps from the clock at the first block read
        realtime = False  # stdin is paced by its writer

    def announce(h: str, p: int) -> None:
        typer.echo(f"listening on {h}:{p}", err=True)
        sys.stderr.flush()

    n = serve(clf, blocks, sr, start, host=host, port=port, realtime=realtime, on_listen=announce)
    typer.echo(f"sent {n} results", err=True)
