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
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lmaps.errors import InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats.mcap_writer import Ros2McapWriter
from lmaps.formats.provenance import Provenance
from lmaps.formats.truth_file import write_truth
from lmaps.synthesis.config import Topics
from lmaps.synthesis.records import SynthSession

AUDIO_FORMATS = ("flac", "wav")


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
    side.write_text(json.dumps({"t0_ns": int(t0_ns), "sample_rate": int(sample_rate)}) + "\n")
    return [path, side]


def write_mcap(path: Path, s: SynthSession, topics: Topics, *, audio_in_mcap: bool = True,
               audio_block: int = 1024, tf: bool = True) -> None:
    with atomic_path(path) as tmp, Ros2McapWriter(tmp, compression="zstd",
                                                  chunk_size=1 << 20) as w:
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
            # the writer scales by 32767: hand it pcm / 32767 so that the int16 are exact
            w.write_audio(topics.audio, pcm16(a.samples) / 32767.0, a.sample_rate, a.t0_ns,
                          block=audio_block)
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
    write_mcap(files[0], s, topics, audio_in_mcap=audio_in_mcap, audio_block=audio_block, tf=tf)
    if s.audio is not None:
        if audio_format not in AUDIO_FORMATS:
            raise InputError(f"audio format must be one of {AUDIO_FORMATS}, got {audio_format!r}")
        files += write_audio_file(out / f"audio.{audio_format}", s.audio.samples,
                                  s.audio.sample_rate, s.audio.t0_ns)
    truth = out / "truth.h5"
    write_truth(truth, s.truth, provenance)
    files.append(truth)
    return files
