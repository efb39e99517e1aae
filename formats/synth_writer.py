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
a streaming reader sees them in time order; the session's messages are held in memory until
the sort (about 1 KB each: fine for sessions of minutes, not for hours). The provenance
(lmaps version, command line, parameters, inputs) is an MCAP metadata record named
``lmaps.provenance`` (string map, written before the first message; no clock time in it).
Audio is written as int16 in the readers' convention (``int16 / 32768``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats.mcap_writer import Ros2McapWriter
from lmaps.formats.provenance import Provenance
from lmaps.formats.truth_file import write_truth
from lmaps.synthesis.config import Topics
from lmaps.synthesis.records import SynthSession

AUDIO_FORMATS = ("flac", "wav")
PROVENANCE_METADATA = "lmaps.provenance"


class _TimeOrderedWriter(Ros2McapWriter):
    """A Ros2McapWriter that holds the messages and writes them sorted by (log time, topic)
    when closed (the typed helpers of the base class fill it)."""

    def __init__(self, path: str | os.PathLike[str], **kwargs: Any) -> None:
        super().__init__(path, **kwargs)
        self._held: list[tuple[int, str, int, str, Mapping[str, Any]]] = []

    def __enter__(self) -> _TimeOrderedWriter:
        return self

    def write(self, topic: str, typename: str, message: Mapping[str, Any], log_time_ns: int) -> None:
        self._held.append((int(log_time_ns), topic, len(self._held), typename, message))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (string map, in the given key order)."""
        self._w.add_metadata(name, dict(data))

    def close(self) -> None:
        if not self._fh.closed:
            held, self._held = self._held, []
            held.sort(key=lambda m: (m[0], m[1], m[2]))
            for t, topic, _, typename, message in held:
                super().write(topic, typename, message, t)
        super().close()


def pcm16(samples: np.ndarray) -> np.ndarray:
    """int16 PCM of float samples in the readers' convention (int16 / 32768)."""
    return np.clip(np.round(np.asarray(samples, np.float64) * 32768), -32768, 32767).astype(np.int16)


def write_audio_file(path: Path, samples: np.ndarray, sample_rate: int, t0_ns: int) -> list[Path]:
    """16-bit PCM WAV or FLAC with ``t0_ns=<int>`` in its comment, plus ``NAME.json``."""
    import soundfile as sf

    fmt = path.suffix.lstrip(".").lower()
    if fmt not in AUDIO_FORMATS:
        raise InputError(f"audio format must be one of {AUDIO_FORMATS}, got {fmt!r}")
    pcm = pcm16(samples)
    with atomic_path(path) as tmp, sf.SoundFile(str(tmp), "w", samplerate=int(sample_rate),
                                                channels=1, subtype="PCM_16",
                                                format=fmt.upper()) as f:
        f.comment = f"t0_ns={int(t0_ns)}"
        f.software = "lmaps synth"
        f.write(pcm)
    side = path.with_name(path.name + ".json")
    with atomic_path(side) as tmp:
        tmp.write_text(json.dumps({"t0_ns": int(t0_ns), "sample_rate": int(sample_rate)}) + "\n")
    return [path, side]


def write_mcap(path: Path, s: SynthSession, topics: Topics, *, audio_in_mcap: bool = True,
               audio_block: int = 1024, tf: bool = True,
               provenance: Provenance | None = None) -> None:
    """The session's streams as one ROS 2 MCAP file, messages in (log time, topic) order,
    the provenance as a metadata record (see the module docstring)."""
    with atomic_path(path) as tmp, _TimeOrderedWriter(tmp, compression="zstd",
                                                      chunk_size=1 << 20) as w:
        if provenance is not None:
            w.add_metadata(PROVENANCE_METADATA, provenance.to_attrs())
        p = s.pose
        w.write_pose(topics.pose, p.t_ns, p.position, p.orientation, frame_id=p.frame_id,
                     child_frame_id=p.child_frame_id, log_time_ns=s.pose_log_time_ns)
        if tf:
            w.write_tf(p.t_ns, p.frame_id, p.child_frame_id, p.position, p.orientation,
                       log_time_ns=s.pose_log_time_ns)
        if s.force is not None:
            fl = s.force
            w.write_wrench(topics.force, fl.t_ns, fl.force, fl.torque, frame_id=fl.frame_id,
                           log_time_ns=s.force_log_time_ns)
        if s.audio is not None and audio_in_mcap:
            a = s.audio
            # samples are int16 / 32768 already: the writer gives back the same int16
            w.write_audio(topics.audio, a.samples, a.sample_rate, a.t0_ns, block=audio_block)
        if s.labels is not None and s.labels.t_ns.size:
            lab = s.labels
            w.write_labels(topics.labels, lab.t_ns, [lab.names[c] for c in lab.codes])


def write_session(out_dir: str | Path, s: SynthSession, provenance: Provenance, topics: Topics,
                  *, audio_format: str = "flac", audio_in_mcap: bool = True,
                  audio_block: int = 1024, tf: bool = True) -> list[Path]:
    """Write every file of ``s`` into ``out_dir`` (created); returns the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "recording.mcap"]
    write_mcap(files[0], s, topics, audio_in_mcap=audio_in_mcap, audio_block=audio_block, tf=tf,
               provenance=provenance)
    if s.audio is not None:
        if audio_format not in AUDIO_FORMATS:
            raise InputError(f"audio format must be one of {AUDIO_FORMATS}, got {audio_format!r}")
        files += write_audio_file(out / f"audio.{audio_format}", s.audio.samples,
                                  s.audio.sample_rate, s.audio.t0_ns)
    truth = out / "truth.h5"
    write_truth(truth, s.truth, provenance)
    files.append(truth)
    return files
