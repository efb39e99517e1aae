"""WAV / FLAC microphone tracks through soundfile, read in blocks.

The start time (``t0_ns``, the stamp of the first sample) comes from, in this order:

1. ``start_ns`` given by the caller (``lmaps ingest --start``);
2. a companion file beside the audio: ``NAME.wav.json`` / ``NAME.json`` holding
   ``{"t0_ns": 1700000000000000000}``, or ``NAME.wav.t0`` holding the integer alone;
3. the file's own metadata: a comment ``t0_ns=<int>`` or a ``date`` tag holding an ISO 8601
   date and time with a zone (microsecond resolution);
4. otherwise the caller decides (``start_time`` returns ``None``).

The sample rate is the file's integer rate, kept exactly. Only linear PCM (8-32 bit) and
IEEE float are accepted; multi-channel files need a chosen channel.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.types import AudioLog

AUDIO_SUFFIXES = (".wav", ".flac", ".wave")
LINEAR = {"PCM_S8", "PCM_U8", "PCM_16", "PCM_24", "PCM_32", "FLOAT", "DOUBLE"}
BLOCK = 1 << 16


@dataclass(frozen=True)
class AudioInfo:
    path: Path
    format: str
    subtype: str
    sample_rate: int
    channels: int
    frames: int

    @property
    def duration_s(self) -> float:
        return self.frames / self.sample_rate if self.sample_rate else 0.0


def _sf_error(path: Path, err: Exception) -> FormatError:
    return FormatError(f"{path}: not a readable WAV/FLAC file ({str(err).strip()})")


def audio_info(path: str | Path) -> AudioInfo:
    import soundfile as sf

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise FormatError(f"{path}: empty file, not a WAV/FLAC file")
    try:
        i = sf.info(str(path))
    except (RuntimeError, sf.LibsndfileError) as err:
        raise _sf_error(path, err) from err
    if i.format == "WAV":
        _check_wav_length(path)
    return AudioInfo(path, i.format, i.subtype, int(i.samplerate), int(i.channels), int(i.frames))


def _check_wav_length(path: Path) -> None:
    """Refuse a WAV whose ``data`` chunk states more bytes than the file holds (a truncated
    file: libsndfile quietly gives the frames that are there). Sizes 0 and 0xFFFFFFFF are
    the placeholders of streaming writers and are not checked."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        if fh.read(4) != b"RIFF":
            return
        fh.seek(12)
        pos = 12
        while pos + 8 <= size:
            head = fh.read(8)
            if len(head) < 8:
                return
            n = int.from_bytes(head[4:], "little")
            if head[:4] == b"data":
                have = size - pos - 8
                if n not in (0, 0xFFFFFFFF) and n > have:
                    raise FormatError(f"{path}: truncated: the WAV header gives {n} bytes of "
                                      f"samples, the file holds {have}")
                return
            pos += 8 + n + (n & 1)  # chunks are padded to an even length
            fh.seek(pos)


def _companion(path: Path) -> int | None:
    for cand in (path.with_name(path.name + ".json"), path.with_suffix(".json")):
        if cand.is_file():
            try:
                doc = json.loads(cand.read_text())
                return int(doc["t0_ns"])
            except (ValueError, KeyError, TypeError) as err:
                raise FormatError(f"{cand}: expected a JSON object with an integer 't0_ns' "
                                  f"({err})") from err
    cand = path.with_name(path.name + ".t0")
    if cand.is_file():
        try:
            return int(cand.read_text().strip())
        except ValueError as err:
            raise FormatError(f"{cand}: expected one integer (ns)") from err
    return None


def _metadata(path: Path) -> int | None:
    import soundfile as sf

    try:
        with sf.SoundFile(str(path)) as f:
            meta: dict[str, Any] = f.copy_metadata()
    except (RuntimeError, sf.LibsndfileError) as err:
        raise _sf_error(path, err) from err
    m = re.search(r"t0_ns\s*=\s*(-?\d+)", str(meta.get("comment", "")))
    if m:
        return int(m.group(1))
    date = str(meta.get("date", "")).strip()
    if "T" in date or " " in date:
        try:
            d = datetime.fromisoformat(date.replace("Z", "+00:00"))
        except ValueError:
            return None
        if d.tzinfo is not None:
            epoch = datetime(1970, 1, 1, tzinfo=timezone.utc)
            return ((d - epoch) // timedelta(microseconds=1)) * 1000
    return None


def start_time(path: str | Path, start_ns: int | None = None) -> tuple[int | None, str]:
    """(t0_ns, where it came from); ``(None, "none")`` if nothing gives one."""
    path = Path(path)
    if start_ns is not None:
        return int(start_ns), "--start"
    c = _companion(path)
    if c is not None:
        return c, "companion file"
    m = _metadata(path)
    if m is not None:
        return m, "file metadata"
    return None, "none"


def check_audio(info: AudioInfo, channel: int | None) -> None:
    if info.subtype not in LINEAR:
        raise FormatError(f"{info.path}: audio subtype {info.subtype} is not linear PCM or float; "
                          "convert it (e.g. to PCM_16 WAV or FLAC)")
    if info.channels > 1 and channel is None:
        raise InputError(f"{info.path}: {info.channels} channels, expected mono; choose one "
                         "with --audio-channel K (0-based)")
    if channel is not None and not 0 <= channel < info.channels:
        raise InputError(f"{info.path}: no channel {channel} (the file has {info.channels})")
    if info.frames == 0:
        raise FormatError(f"{info.path}: no audio samples")


def check_end(info: AudioInfo, frames: int = 4096) -> None:
    """Read the last ``frames`` frames (a seek and one block: cheap), so that a truncated or
    damaged file is refused as reading it all would (a FLAC's header states the full length
    even when half of the file is missing)."""
    import soundfile as sf

    if info.frames == 0:
        return
    n = min(frames, info.frames)
    try:
        with sf.SoundFile(str(info.path)) as f:
            f.seek(info.frames - n)
            got = len(f.read(n, dtype="float32", always_2d=True))
    except (RuntimeError, sf.LibsndfileError) as err:
        raise FormatError(f"{info.path}: truncated or damaged: the end of its {info.frames} "
                          f"frames is not readable ({str(err).strip()})") from err
    if got < n:
        raise FormatError(f"{info.path}: truncated: the header gives {info.frames} frames, "
                          f"only {info.frames - n + got} are readable")


def iter_blocks(path: str | Path, channel: int | None = None,
                block: int = BLOCK) -> Iterator[np.ndarray]:
    """Mono float32 blocks (full scale 1.0) of one channel."""
    import soundfile as sf

    info = audio_info(path)
    check_audio(info, channel)
    k = channel or 0
    try:
        for b in sf.blocks(str(info.path), blocksize=block, dtype="float32", always_2d=True):
            yield np.ascontiguousarray(b[:, k])
    except (RuntimeError, sf.LibsndfileError) as err:
        raise _sf_error(info.path, err) from err


def _start(info: AudioInfo, start_ns: int | None, require_start: bool) -> tuple[int, str]:
    t0, how = start_time(info.path, start_ns)
    if t0 is None:
        if require_start:
            raise InputError(f"{info.path}: no start time (no companion {info.path.name}.json, "
                             "no t0_ns in the metadata); pass --start")
        t0, how = 0, "none (t0 = 0)"
    return int(t0), how


def _describe(info: AudioInfo, channel: int | None, how: str) -> str:
    return (f"{info.path} ({info.format} {info.subtype}, {info.sample_rate} Hz, "
            f"{info.channels} ch{'' if channel is None else f', channel {channel}'}, "
            f"t0 from {how})")


def _copy_blocks(info: AudioInfo, channel: int | None, block: int, sink: Any) -> None:
    """Every frame the header states, block by block into ``sink.append`` (frames beyond the
    header's count are left out); truncation and NaN/inf refused once the file is read."""
    n = 0
    finite = True
    for b in iter_blocks(info.path, channel, block):
        m = min(b.size, info.frames - n)
        if m <= 0:
            continue
        x = b[:m]
        finite = finite and bool(np.isfinite(x).all())
        sink.append(x)
        n += m
    if n < info.frames:
        raise FormatError(f"{info.path}: truncated: {n} of {info.frames} frames readable")
    if not finite:
        raise InputError(f"{info.path}: NaN or inf in the samples")


class _Frames:
    """A preallocated array filled by appends (the whole track, one copy)."""

    def __init__(self, n: int) -> None:
        self.out = np.empty(n, dtype=np.float32)
        self.count = 0

    def append(self, x: np.ndarray) -> None:
        self.out[self.count:self.count + x.size] = x
        self.count += x.size


def read_audio(path: str | Path, *, start_ns: int | None = None, channel: int | None = None,
               require_start: bool = True, block: int = BLOCK) -> tuple[AudioLog, str]:
    """The track as an AudioLog, and a description of its source (file, start-time origin)."""
    info = audio_info(path)
    check_audio(info, channel)
    t0, how = _start(info, start_ns, require_start)
    frames = _Frames(info.frames)
    _copy_blocks(info, channel, block, frames)
    return AudioLog(frames.out, info.sample_rate, t0), _describe(info, channel, how)


def stream_audio(path: str | Path, sink: Any, *, start_ns: int | None = None, channel: int | None = None,
                 require_start: bool = True, block: int = BLOCK) -> tuple[int, int, str]:
    """The track block by block into ``sink`` (an :class:`~lmaps.formats.session.AudioSink`:
    ``append(samples)``), as :func:`read_audio` reads it; returns (sample rate, t0_ns,
    description). Memory: one block, whatever the length of the file."""
    info = audio_info(path)
    check_audio(info, channel)
    t0, how = _start(info, start_ns, require_start)
    _copy_blocks(info, channel, block, sink)
    return info.sample_rate, t0, _describe(info, channel, how)
