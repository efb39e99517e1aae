"""Write a synthetic session into a folder: recording.mcap, audio.flac|wav (+ .json with its
start time), truth.h5. Same session, same bytes (no wall-clock time goes into any file).

MCAP topics (ROS 2, CDR, real message definitions via mcap-ros2-support):

=====================  =====================================  ==========================
topic                  type                                   content
=====================  =====================================  ==========================
pose topic             geometry_msgs/msg/PoseStamped          flange in base, metres
/tf                    tf2_msgs/msg/TFMessage                 base -> flange (same poses)
force topic            geometry_msgs/msg/WrenchStamped        N, N*m, sensor frame
audio topic            audio_common_msgs/msg/AudioDataStamped S16LE mono blocks
audio topic + _info    audio_common_msgs/msg/AudioInfo        one message
label topic            std_msgs/msg/String                    force_state at each change
=====================  =====================================  ==========================

Messages of all topics are written in one order, sorted by (log time, topic) (stable: the
order of a topic's own messages is kept), so that every chunk covers a short time span and
a streaming reader sees them in time order. Sessions are written block by block
(:func:`write_stream`, blocks of a :class:`lmaps.synthesis.streaming.SynthStream`): the
messages of a block are held until every later message is known to come after them (each
block says from when on its successors' messages are), then written in order; the audio
file is written a block at a time and the truth arrays that grow with the recording are
staged on disk and copied into truth.h5 at the end. Memory does not grow with the duration,
and the files are the same for any split into blocks (and the same as for the session held
whole, :func:`write_session`). The provenance (lmaps version, command line, parameters,
inputs) is an MCAP metadata record named ``lmaps.provenance`` (string map, written before
the first message; no clock time in it). Audio is written as int16 in the readers'
convention (``int16 / 32768``).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats.cdr_encode import payload_bytes
from lmaps.formats.mcap_batch import add_messages
from lmaps.formats.mcap_writer import Ros2McapWriter, audio_pcm
from lmaps.formats.provenance import Provenance
from lmaps.formats.truth_file import StagedRows, write_truth
from lmaps.synthesis.config import Topics
from lmaps.synthesis.records import SynthSession
from lmaps.synthesis.streaming import T_MAX, SynthBlock, SynthStream, session_stream

AUDIO_FORMATS = ("flac", "wav")
PROVENANCE_METADATA = "lmaps.provenance"


class _TimeOrderedWriter(Ros2McapWriter):
    """A Ros2McapWriter that holds the encoded messages and writes them sorted by (log time,
    topic, order of writing) when told that no earlier message will come
    (:meth:`flush_before`) and when closed (the typed helpers of the base class fill it, a
    block of messages at a time: :meth:`write_encoded`)."""

    def __init__(self, path: str | os.PathLike[str], **kwargs: Any) -> None:
        super().__init__(path, **kwargs)
        self._held: list[_Held] = []
        self._seq = 0

    def __enter__(self) -> _TimeOrderedWriter:
        return self

    def write_encoded(self, topic: str, typename: str, log_times_ns: np.ndarray,
                      payloads: np.ndarray | Sequence[bytes]) -> None:
        n = len(payloads)
        if n:
            seq = np.arange(self._seq, self._seq + n, dtype=np.int64)
            self._held.append(_Held(topic, typename, np.asarray(log_times_ns, np.int64), seq,
                                    payloads))
            self._seq += n

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (string map, in the given key order)."""
        self._w.add_metadata(name, dict(data))

    def flush_before(self, t_ns: int) -> None:
        """Write the held messages logged before ``t_ns`` (no message still to come is)."""
        held = self._held
        if not held:
            return
        rank = {topic: i for i, topic in enumerate(sorted({h.topic for h in held}))}
        t = np.concatenate([h.t for h in held])
        seq = np.concatenate([h.seq for h in held])
        topic = np.concatenate([np.full(h.t.size, rank[h.topic]) for h in held])
        batch = np.concatenate([np.full(h.t.size, i) for i, h in enumerate(held)])
        row = np.concatenate([np.arange(h.t.size) for h in held])
        order = np.lexsort((seq, topic, t))
        k = int(np.searchsorted(t[order], t_ns, side="left"))
        if k == 0:
            return
        ready = order[:k]
        payloads = [payload_bytes(h.payload) for h in held]
        rb, rr = batch[ready], row[ready]
        data = [payloads[b][r] for b, r in zip(rb.tolist(), rr.tolist(), strict=True)]
        # each topic's schema and channel are registered just before its first message, as
        # in message-by-message writing: the messages go in runs between those points
        cid = np.zeros(len(held), dtype=np.int64)
        known = self._w._channel_ids
        bs, firsts = np.unique(rb, return_index=True)
        start = 0
        for pos, b in sorted(zip(firsts.tolist(), bs.tolist(), strict=True)):
            h = held[b]
            if h.topic not in known or h.typename not in self._schemas:
                add_messages(self._w._writer, cid[rb[start:pos]], t[ready[start:pos]],
                             data[start:pos])
                start = pos
            cid[b] = self._channel(h.topic, h.typename)
        add_messages(self._w._writer, cid[rb[start:]], t[ready[start:]], data[start:])
        self._held = [h.after(t_ns) for h in held if h.t.size and h.t.max() >= t_ns]

    def close(self) -> None:
        if not self._fh.closed:
            self.flush_before(T_MAX + 1)
        super().close()


@dataclass(frozen=True)
class _Held:
    """Encoded messages of one topic waiting to be written: (N,) log times and write order,
    payloads as an (N, size) uint8 matrix or N byte strings."""

    topic: str
    typename: str
    t: np.ndarray
    seq: np.ndarray
    payload: np.ndarray | Sequence[bytes]

    def after(self, t_ns: int) -> _Held:
        """The messages logged at or after ``t_ns``."""
        keep = self.t >= t_ns
        if keep.all():
            return self
        idx = np.flatnonzero(keep)
        p = self.payload[idx] if isinstance(self.payload, np.ndarray) else [
            self.payload[i] for i in idx.tolist()]
        return replace(self, t=self.t[idx], seq=self.seq[idx], payload=p)


def pcm16(samples: np.ndarray) -> np.ndarray:
    """int16 PCM of float samples in the readers' convention (int16 / 32768)."""
    return np.clip(np.round(np.asarray(samples, np.float64) * 32768), -32768, 32767).astype(np.int16)


def _check_audio_format(fmt: str) -> None:
    if fmt not in AUDIO_FORMATS:
        raise InputError(f"audio format must be one of {AUDIO_FORMATS}, got {fmt!r}")


def _open_audio(stack: contextlib.ExitStack, path: Path, sample_rate: int, t0_ns: int) -> Any:
    import soundfile as sf

    fmt = path.suffix.lstrip(".").lower()
    _check_audio_format(fmt)
    tmp = stack.enter_context(atomic_path(path))
    f = stack.enter_context(sf.SoundFile(str(tmp), "w", samplerate=int(sample_rate), channels=1,
                                         subtype="PCM_16", format=fmt.upper()))
    f.comment = f"t0_ns={int(t0_ns)}"
    f.software = "lmaps synth"
    return f


def _write_sidecar(path: Path, sample_rate: int, t0_ns: int) -> Path:
    side = path.with_name(path.name + ".json")
    with atomic_path(side) as tmp:
        tmp.write_text(json.dumps({"t0_ns": int(t0_ns), "sample_rate": int(sample_rate)}) + "\n")
    return side


def write_audio_file(path: Path, samples: np.ndarray, sample_rate: int, t0_ns: int) -> list[Path]:
    """16-bit PCM WAV or FLAC with ``t0_ns=<int>`` in its comment, plus ``NAME.json``."""
    with contextlib.ExitStack() as stack:
        f = _open_audio(stack, path, sample_rate, t0_ns)
        f.write(pcm16(samples))
    return [path, _write_sidecar(path, sample_rate, t0_ns)]


class _McapBlocks:
    """Writes the MCAP messages of each block (audio in ``audio_block``-frame messages)."""

    def __init__(self, w: _TimeOrderedWriter, topics: Topics, *, audio_rate: int | None,
                 audio_t0_ns: int, audio_in_mcap: bool, audio_block: int, tf: bool) -> None:
        self.w, self.topics, self.tf = w, topics, tf
        self.rate, self.t0, self.block = audio_rate, audio_t0_ns, audio_block
        self.audio = audio_rate is not None and audio_in_mcap
        self.frames = 0  # audio frames written as messages
        self.pending = np.zeros((0, 1), np.int16)
        if self.audio and audio_rate is not None:
            w.write_audio_info(topics.audio + "_info", audio_rate, audio_t0_ns)

    def _audio_next_ns(self) -> int:
        if not self.audio or self.rate is None:
            return T_MAX
        return self.t0 + (self.frames * 1_000_000_000) // self.rate

    def add(self, b: SynthBlock, last: bool) -> None:
        w, topics = self.w, self.topics
        if b.pose is not None and b.pose.t_ns.size:
            p = b.pose
            w.write_pose(topics.pose, p.t_ns, p.position, p.orientation, frame_id=p.frame_id,
                         child_frame_id=p.child_frame_id, log_time_ns=b.pose_log_time_ns)
            if self.tf:
                w.write_tf(p.t_ns, p.frame_id, p.child_frame_id, p.position, p.orientation,
                           log_time_ns=b.pose_log_time_ns)
        if b.force is not None and b.force.t_ns.size:
            fl = b.force
            w.write_wrench(topics.force, fl.t_ns, fl.force, fl.torque, frame_id=fl.frame_id,
                           log_time_ns=b.force_log_time_ns)
        if self.audio and self.rate is not None and (b.audio is not None or last):
            # samples are int16 / 32768 already: the writer gives back the same int16
            got = np.zeros(0, np.float32) if b.audio is None else b.audio
            pcm = np.concatenate([self.pending, audio_pcm(got)])
            k = pcm.shape[0] if last else pcm.shape[0] - pcm.shape[0] % self.block
            w.write_audio_frames(topics.audio, pcm[:k], self.rate, self.t0, first_frame=self.frames,
                                 block=self.block)
            self.frames += k
            self.pending = pcm[k:]
        if b.labels is not None and b.labels.t_ns.size:
            lab = b.labels
            w.write_labels(topics.labels, lab.t_ns, [lab.names[c] for c in lab.codes])
        w.flush_before(min(int(b.t_end_ns), self._audio_next_ns()))


def _lookahead(blocks: Iterator[SynthBlock]) -> Iterator[tuple[SynthBlock, bool]]:
    """Each block with whether it is the last."""
    prev = next(blocks, None)
    while prev is not None:
        nxt = next(blocks, None)
        yield prev, nxt is None
        prev = nxt


def write_stream(out_dir: str | Path, stream: SynthStream, provenance: Provenance, topics: Topics,
                 *, audio_format: str = "flac", audio_in_mcap: bool = True,
                 audio_block: int = 1024, tf: bool = True,
                 progress: Callable[[SynthBlock], None] | None = None) -> list[Path]:
    """Write the session of ``stream`` into ``out_dir`` (created) block by block; returns
    the files written (the same files, byte for byte, as :func:`write_session` of the
    session held whole). ``progress`` is called after each block."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    has_audio = stream.audio_rate is not None
    if has_audio:
        _check_audio_format(audio_format)
    mcap_path, audio_path, truth_path = out / "recording.mcap", out / f"audio.{audio_format}", out / "truth.h5"
    staged: dict[str, dict[str, StagedRows]] = {}
    with contextlib.ExitStack() as stack:
        stage_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix=".truth-", dir=out)))
        tmp_mcap = stack.enter_context(atomic_path(mcap_path))
        w = stack.enter_context(_TimeOrderedWriter(tmp_mcap, compression="zstd", chunk_size=1 << 20))
        w.add_metadata(PROVENANCE_METADATA, provenance.to_attrs())
        rate = stream.audio_rate
        mc = _McapBlocks(w, topics, audio_rate=rate, audio_t0_ns=stream.audio_t0_ns,
                         audio_in_mcap=audio_in_mcap, audio_block=audio_block, tf=tf)
        sound = _open_audio(stack, audio_path, rate, stream.audio_t0_ns) if rate is not None else None
        for b, last in _lookahead(stream.blocks):
            mc.add(b, last)
            if sound is not None and b.audio is not None and b.audio.size:
                sound.write(pcm16(b.audio))
            for g, block_rows in b.truth.items():
                for name, rows in block_rows.items():
                    sg = staged.setdefault(g, {})
                    if name not in sg:
                        sg[name] = StagedRows(stage_dir / f"{g}.{name}", rows)
                    sg[name].append(rows)
            if progress is not None:
                progress(b)
        truth = stream.finish()
        # the staged arrays stand in for ndarrays: write_truth copies them in slabs
        arrays: dict[str, dict[str, Any]] = {g: dict(v) for g, v in truth.arrays.items()}
        for g, names in staged.items():
            arrays.setdefault(g, {}).update(names)
        write_truth(truth_path, replace(truth, arrays=arrays), provenance)
        for names in staged.values():
            for staged_rows in names.values():
                staged_rows.close()
    files = [mcap_path]
    if rate is not None:
        files += [audio_path, _write_sidecar(audio_path, rate, stream.audio_t0_ns)]
    return [*files, truth_path]


def write_mcap(path: Path, s: SynthSession, topics: Topics, *, audio_in_mcap: bool = True,
               audio_block: int = 1024, tf: bool = True,
               provenance: Provenance | None = None) -> None:
    """The session's streams as one ROS 2 MCAP file, messages in (log time, topic) order,
    the provenance as a metadata record (see the module docstring)."""
    stream = session_stream(s)
    with atomic_path(path) as tmp, _TimeOrderedWriter(tmp, compression="zstd",
                                                      chunk_size=1 << 20) as w:
        if provenance is not None:
            w.add_metadata(PROVENANCE_METADATA, provenance.to_attrs())
        mc = _McapBlocks(w, topics, audio_rate=stream.audio_rate, audio_t0_ns=stream.audio_t0_ns,
                         audio_in_mcap=audio_in_mcap, audio_block=audio_block, tf=tf)
        for b, last in _lookahead(stream.blocks):
            mc.add(b, last)


def write_session(out_dir: str | Path, s: SynthSession, provenance: Provenance, topics: Topics,
                  *, audio_format: str = "flac", audio_in_mcap: bool = True,
                  audio_block: int = 1024, tf: bool = True, block_s: float | None = None) -> list[Path]:
    """Write every file of ``s`` into ``out_dir`` (created); returns the files written.
    ``block_s`` writes it in blocks of that many seconds (the same files)."""
    return write_stream(out_dir, session_stream(s, block_s), provenance, topics,
                        audio_format=audio_format, audio_in_mcap=audio_in_mcap,
                        audio_block=audio_block, tf=tf)
