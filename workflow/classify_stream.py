"""The audio stream step: the paper's audio-PC-to-controller link.

``lmaps classify audio stream MODEL.h5 --file A.wav|--stdin --port N`` is
``stream_audio(StreamOptions(model, file=...))``. It listens on a TCP port, accepts one
client, then classifies audio (a file paced in real time or as fast as possible, or raw
samples from stdin) and sends one JSON object per line per result:
``{"seq": i, "t_ns": ..., "label": "bone", "code": 3, "score": 1.0}``; the connection is
closed after the last result. ``on_listen(host, port)`` is called once listening (the CLI
prints ``listening on HOST:PORT``, useful with ``--port 0``).

Time stamps: a file's samples are stamped from the file's start time (or ``t0_ns``);
samples from stdin without ``t0_ns`` are stamped from the wall clock at the moment the first
block has been read, *after* the client connected (the clock before ``accept()`` would make
every stamp late by the client's connect delay).
"""

from __future__ import annotations

import json
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from lmaps.errors import InputError
from lmaps.workflow._step import StepOptions, StepResult, arg, step_scope
from lmaps.workflow.classify_inputs import swap_flags

if TYPE_CHECKING:
    from lmaps.sensing.classifiers import AudioClassifier
    from lmaps.sensing.timeline import Timeline

__all__ = ["STDIN_DTYPES", "StreamOptions", "StreamResult", "result_lines", "serve", "stream_audio"]

#: raw sample formats on stdin -> numpy dtypes
STDIN_DTYPES = {"s16le": "<i2", "f32le": "<f4"}


@dataclass(frozen=True)
class StreamOptions(StepOptions):
    """Options of :func:`stream_audio`: exactly one source, ``file`` (WAV/FLAC or session
    HDF5) or ``stdin`` (raw mono samples, ``stdin_format`` at ``rate`` Hz); realtime : pace a
    file in real time (else as fast as possible; stdin is paced by its writer); port 0: any
    free port; chunk : samples read per step; t0_ns : time stamp of the first sample."""

    command: ClassVar[tuple[str, ...]] = ("classify", "audio", "stream")

    model: Path = arg(positional=True)
    file: Path | None = arg(None)
    stdin: bool = arg(False)
    stdin_format: Literal["s16le", "f32le"] = arg("s16le")
    rate: int = arg(44100)
    realtime: bool = arg(True)
    host: str = arg("127.0.0.1")
    port: int = arg(5005)
    chunk: int = arg(512)
    t0_ns: int | None = arg(None, flag="--t0-ns")
    smooth: str = arg("none")

    def to_argv(self) -> tuple[str, ...]:
        return swap_flags(super().to_argv(), {"--no-realtime": "--fast"})

    def check(self) -> None:
        """Refuse bad options before listening (not after a client connected)."""
        if (self.file is None) == (not self.stdin):
            raise InputError("give exactly one source: --file PATH or --stdin")
        if self.stdin_format not in STDIN_DTYPES:
            raise InputError(f"--stdin-format: expected s16le or f32le, got {self.stdin_format!r}")
        for name, value, low, high in (("--rate", self.rate, 1, None), ("--port", self.port, 0, 65535),
                                       ("--chunk", self.chunk, 1, None)):
            if value < low or (high is not None and value > high):
                raise InputError(f"{name} must be {'at least ' + str(low) if high is None else f'{low} to {high}'}, "
                                 f"got {value}")
        if self.smooth not in ("none", "forward"):
            raise InputError(f"--smooth: a stream is smoothed forward only (each result from the past), "
                             f"got {self.smooth!r}")


@dataclass(frozen=True)
class StreamResult(StepResult):
    """Results sent to the client."""

    sent: int


def result_lines(tl: Timeline, seq0: int) -> bytes:
    """The newline-delimited JSON of a timeline block."""
    out = []
    for i, (t, c, s) in enumerate(zip(tl.t_ns.tolist(), tl.codes.tolist(), tl.score.tolist(),
                                      strict=True)):
        out.append(json.dumps({"seq": seq0 + i, "t_ns": t, "label": tl.names[c], "code": c,
                               "score": None if s != s else round(s, 6)}))
    return ("\n".join(out) + "\n").encode() if out else b""


def _rechunk(blocks: Iterator[Any], chunk: int) -> Iterator[Any]:
    """The samples of ``blocks`` in blocks of exactly ``chunk`` (the last one shorter)."""
    import numpy as np

    rest = np.zeros(0, np.float32)
    for b in blocks:
        x = np.concatenate([rest, b]) if rest.size else np.asarray(b, np.float32)
        n = x.size // chunk * chunk
        for i in range(0, n, chunk):
            yield x[i:i + chunk]
        rest = x[n:].copy()
    if rest.size:
        yield rest


def _file_blocks(path: Path, chunk: int) -> tuple[Iterator[Any], int, int]:
    """Blocks of ``chunk`` samples of a session's audio (read from the file as they are
    sent, not loaded whole) or of a WAV/FLAC file."""
    with path.open("rb") as fh:
        is_h5 = fh.read(8) == b"\x89HDF\r\n\x1a\n"
    if is_h5:
        from lmaps.errors import FormatError
        from lmaps.formats.session import audio_track

        track = audio_track(path)
        if track is None:
            raise FormatError(f"{path}: session has no 'audio' stream")
        return _rechunk(track.blocks(), chunk), track.sample_rate, track.t0_ns
    import numpy as np

    from lmaps.formats.audio_file import read_audio

    # a WAV/FLAC file is read whole first, so that a damaged one is refused before listening
    log, _ = read_audio(path, require_start=False)
    x = np.asarray(log.samples, np.float32)
    return (x[i:i + chunk] for i in range(0, x.size, chunk)), log.sample_rate, log.t0_ns


def _read_stdin(fmt: str, chunk: int) -> Iterator[Any]:
    import numpy as np

    dtype = STDIN_DTYPES[fmt]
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


def serve(clf: AudioClassifier, blocks: Iterator[Any], rate: int, t0_ns: int | None, *, host: str,
          port: int, realtime: bool, on_listen: Callable[[str, int], None] | None = None,
          accept_timeout: float | None = None, smoothing: str = "none") -> int:
    """Accept one client on (host, port), stream the results to it; returns results sent.

    ``t0_ns`` is the time stamp of the first sample; None takes the wall clock
    (``time.time_ns()``) when the first block has been read, after the client connected.
    """
    from lmaps.sensing.stream import AudioStream

    stream = AudioStream(clf, rate, t0_ns or 0, smoothing)  # refuses a wrong rate before listening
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


def stream_audio(options: StreamOptions, on_listen: Callable[[str, int], None] | None = None,
                 accept_timeout: float | None = None) -> StreamResult:
    """Serve one client the classification of the audio source (see the module doc)."""
    from lmaps.formats.model_file import read_model
    from lmaps.sensing.classifiers import AudioClassifier

    o = options
    o.check()
    with step_scope():
        clf = read_model(o.model, "audio").classifier
        assert isinstance(clf, AudioClassifier)
        start: int | None
        realtime = o.realtime
        if o.file is not None:
            blocks, sr, t0 = _file_blocks(o.file, o.chunk)
            if sr != clf.config.sample_rate:
                raise InputError(f"{o.file}: sampled at {sr} Hz, the model needs "
                                 f"{clf.config.sample_rate} Hz; resample the file first")
            start = t0 if o.t0_ns is None else o.t0_ns
        else:
            blocks, sr = _read_stdin(o.stdin_format, o.chunk), o.rate
            start = o.t0_ns  # None: serve() stamps from the clock at the first block read
            realtime = False  # stdin is paced by its writer
        sent = serve(clf, blocks, sr, start, host=o.host, port=o.port, realtime=realtime,
                     on_listen=on_listen, accept_timeout=accept_timeout, smoothing=o.smooth)
    return StreamResult(sent)
