"""The HDF5 session: one time-aligned, self-describing file of recorded streams.

Layout (format ``session``, version 1)::

    /                 attrs: lmaps_format="session", lmaps_format_version, provenance
    /force/t_ns       (N,) int64 ns          /force/force (N, 3) N   /force/torque (N, 3) N*m
    /pose/t_ns        (N,) int64 ns          /pose/position (N, 3) mm
    /pose/orientation (N, 4) unit quaternion x, y, z, w
    /audio/samples    (N,) float32 (full scale 1.0), attrs sample_rate (Hz), t0_ns
    /labels/t_ns      (N,) int64 ns          /labels/label (N,) int16, attrs names (list)

Each group carries ``units``, ``frame_id`` and ``source`` attributes. Every group is
optional; readers ask for the streams they need and get a clear error if one is missing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lmaps.errors import FormatError, InputError
from lmaps.formats._atomic import atomic_path
from lmaps.formats._hdf5 import check_format, open_h5, read_array, read_attr, stamp_format
from lmaps.formats.provenance import Provenance
from lmaps.types import AudioLog, ForceLog, LabelLog, PoseLog

KIND = "session"
VERSION = 1
_COMPRESS: dict[str, Any] = {"compression": "gzip", "shuffle": True}


@dataclass(frozen=True)
class Session:
    """The streams of one recording; any of them may be absent."""

    force: ForceLog | None = None
    pose: PoseLog | None = None
    audio: AudioLog | None = None
    labels: LabelLog | None = None
    sources: tuple[tuple[str, str], ...] = ()  # (stream, description of its source)

    def require(self, stream: str, path: str | Path = "session") -> Any:
        value = getattr(self, stream)
        if value is None:
            raise FormatError(f"{path}: session has no '{stream}' stream")
        return value


def _dataset(g: Any, name: str, data: np.ndarray, units: str) -> None:
    kwargs = dict(_COMPRESS) if data.size else {}
    if data.size:
        kwargs["chunks"] = True
    ds = g.create_dataset(name, data=data, **kwargs)
    ds.attrs["units"] = units


def write_session(path: str | Path, session: Session, provenance: Provenance) -> None:
    """Write a session file atomically."""
    sources = dict(session.sources)
    with atomic_path(path) as tmp, open_h5(tmp, "w") as f:
        stamp_format(f, KIND, VERSION)
        f.attrs.update(provenance.to_attrs())
        if session.force is not None:
            g = f.create_group("force")
            g.attrs.update(frame_id=session.force.frame_id, source=sources.get("force", ""))
            _dataset(g, "t_ns", session.force.t_ns, "ns")
            _dataset(g, "force", session.force.force, "N")
            _dataset(g, "torque", session.force.torque, "N*m")
        if session.pose is not None:
            g = f.create_group("pose")
            g.attrs.update(
                frame_id=session.pose.frame_id,
                child_frame_id=session.pose.child_frame_id,
                source=sources.get("pose", ""),
            )
            _dataset(g, "t_ns", session.pose.t_ns, "ns")
            _dataset(g, "position", session.pose.position, "mm")
            _dataset(g, "orientation", session.pose.orientation, "quaternion xyzw")
        if session.audio is not None:
            g = f.create_group("audio")
            g.attrs.update(
                sample_rate=session.audio.sample_rate,
                t0_ns=session.audio.t0_ns,
                source=sources.get("audio", ""),
            )
            _dataset(g, "samples", session.audio.samples, "full scale")
        if session.labels is not None:
            g = f.create_group("labels")
            g.attrs.update(names=json.dumps(list(session.labels.names)))
            g.attrs["source"] = sources.get("labels", "")
            _dataset(g, "t_ns", session.labels.t_ns, "ns")
            _dataset(g, "label", session.labels.codes, "code")


_UNITS = {("force", "force"): "N", ("force", "torque"): "N*m", ("pose", "position"): "mm"}


def _attr(g: Any, name: str, path: Path, kind: str) -> Any:
    if name not in g.attrs:
        raise FormatError(f"{path}: session group '{g.name}' lacks the attribute '{name}'; re-run lmaps ingest")
    return read_attr(g, name, path, "session", kind)


# (dataset, expected kind, shape, dtype) per stream: every dataset checked before it is used
_LAYOUT: dict[str, tuple[tuple[str, str, tuple[int | None, ...], Any], ...]] = {
    "force": (("t_ns", "int", (None,), np.int64), ("force", "float", (None, 3), np.float64),
              ("torque", "float", (None, 3), np.float64)),
    "pose": (("t_ns", "int", (None,), np.int64), ("position", "float", (None, 3), np.float64),
             ("orientation", "float", (None, 4), np.float64)),
    "audio": (("samples", "float", (None,), np.float32),),
    "labels": (("t_ns", "int", (None,), np.int64), ("label", "int", (None,), np.int16)),
}


def _read(g: Any, name: str, path: Path) -> np.ndarray:
    if name not in g:
        raise FormatError(f"{path}: session group '{g.name}' has no dataset '{name}'")
    want = _UNITS.get((g.name.strip("/"), name))
    units = g[name].attrs.get("units", want)
    units = units.decode() if isinstance(units, bytes) else units
    if want is not None and units != want:
        raise FormatError(f"{path}: {g.name}/{name} is in {units!r}; lmaps sessions hold {want} (re-ingest the "
                          "recording, giving its units)")
    _, kind, shape, dtype = next(x for x in _LAYOUT[g.name.strip("/")] if x[0] == name)
    return np.asarray(read_array(g, name, path, "session", kind, shape, dtype))


def _text(g: Any, name: str, default: str, path: Path) -> str:
    return str(read_attr(g, name, path, "session", "str", default))


def _names(g: Any, path: Path) -> tuple[str, ...]:
    names = _attr(g, "names", path, "json")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise FormatError(f"{path}: session group '{g.name}' attribute 'names' is not a JSON list of names")
    return tuple(names)


STREAMS = ("force", "pose", "audio", "labels")


def read_session(path: str | Path, streams: tuple[str, ...] = STREAMS) -> Session:
    """Read a session file written by :func:`write_session`: only the ``streams`` named
    (a command that needs no audio neither reads nor checks the audio group)."""
    path = Path(path)
    unknown = set(streams) - set(STREAMS)
    if unknown:
        raise ValueError(f"unknown session streams {sorted(unknown)}; streams are {STREAMS}")
    with open_h5(path) as f:
        check_format(f, path, KIND, VERSION)
        sources: list[tuple[str, str]] = []
        force = pose = audio = labels = None
        try:
            if "force" in streams and "force" in f:
                g = f["force"]
                force = ForceLog(
                    _read(g, "t_ns", path),
                    _read(g, "force", path),
                    _read(g, "torque", path),
                    frame_id=_text(g, "frame_id", "sensor", path),
                )
            if "pose" in streams and "pose" in f:
                g = f["pose"]
                pose = PoseLog(
                    _read(g, "t_ns", path),
                    _read(g, "position", path),
                    _read(g, "orientation", path),
                    frame_id=_text(g, "frame_id", "base", path),
                    child_frame_id=_text(g, "child_frame_id", "flange", path),
                )
            if "audio" in streams and "audio" in f:
                g = f["audio"]
                audio = AudioLog(
                    _read(g, "samples", path),
                    sample_rate=_attr(g, "sample_rate", path, "int"),
                    # without its start time the audio would be placed at the clock's 0
                    t0_ns=_attr(g, "t0_ns", path, "int"),
                )
            if "labels" in streams and "labels" in f:
                g = f["labels"]
                labels = LabelLog(
                    _read(g, "t_ns", path),
                    _read(g, "label", path),
                    names=_names(g, path),
                )
            for stream in ("force", "pose", "audio", "labels"):
                if stream in streams and stream in f:
                    sources.append((stream, _text(f[stream], "source", "", path)))
        except InputError as err:
            raise FormatError(f"{path}: {err}") from err
    return Session(force, pose, audio, labels, tuple(sources))
