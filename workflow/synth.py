"""The synth steps: synthetic recordings with known truth (``lmaps synth milling|pivot|compliance``).

Each writes a folder: recording.mcap, the audio file (+ .json) where the session has audio,
and truth.h5. The same options give the same bytes: the provenance records no absolute path
and no clock time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from lmaps.errors import FormatError, InputError
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, omit_none, step_scope

__all__ = [
    "SynthComplianceOptions",
    "SynthMillingOptions",
    "SynthOptions",
    "SynthPivotOptions",
    "SynthResult",
    "SynthTopics",
    "synth",
]

MILLING_PATHS = ("raster", "brownian")
TRACKERS = ("ndi", "plus")
#: seconds of a milling session made and written at a time
BLOCK_S = 4.0


@dataclass(frozen=True)
class SynthOptions(StepOptions):
    """What every synth step takes: the output folder (created), the random seed, a TOML
    file of parameters (sections as in docs/synthetic-data.md) and overrides
    ``SECTION.KEY=VALUE`` (a TOML value; a bare word is a string), applied in order."""

    kind: ClassVar[str] = ""

    output: Path = arg(flag="-o")
    seed: int = arg(0)
    config: Path | None = arg(None)
    sets: tuple[str, ...] = arg((), flag="--set", many=True)
    # also a tracker file (ndi: tracker.csv, plus: tracker.igs.mha) of the flange and a reference
    # on the moving patient (lmaps.synthesis.tracking; docs/tracking.md)
    tracker: str | None = arg(None)

    def check(self) -> None:
        if self.kind not in ("milling", "pivot", "compliance"):
            raise InputError("use SynthMillingOptions, SynthPivotOptions or SynthComplianceOptions")
        if self.tracker is not None and self.tracker not in TRACKERS:
            raise InputError(f"--tracker: expected {' or '.join(TRACKERS)}, got {self.tracker!r}")
        if self.tracker is not None and self.kind == "compliance":
            raise InputError("--tracker: a compliance session is the robot's (a tracked tool has no compliance model)")
        if self.seed < 0:
            raise InputError(f"--seed must be a non-negative integer, got {self.seed}")
        if self.config is not None and not self.config.is_file():
            raise FormatError(f"{self.config}: no such file")

    def overrides(self) -> dict[str, Any]:
        """The ``--set`` pairs as {dotted key: value}, values read as TOML."""
        import tomllib

        pairs: dict[str, Any] = {}
        for item in self.sets:
            key, sep, text = item.partition("=")
            if not sep or not key.strip():
                raise InputError(f"--set {item!r}: expected SECTION.KEY=VALUE")
            try:
                value = tomllib.loads(f"v = {text}")["v"]
            except tomllib.TOMLDecodeError:
                value = text
            pairs[key.strip()] = value
        return pairs


@dataclass(frozen=True)
class SynthMillingOptions(SynthOptions):
    """Options of ``lmaps synth milling``: path raster or brownian (default: the config's)."""

    command: ClassVar[tuple[str, ...]] = ("synth", "milling")
    kind: ClassVar[str] = "milling"

    path: str | None = arg(None)

    def check(self) -> None:
        super().check()
        if self.path is not None and self.path not in MILLING_PATHS:
            raise InputError(f"--path: expected raster or brownian, got {self.path!r}")

    def overrides(self) -> dict[str, Any]:
        pairs = super().overrides()
        if self.path is not None:
            pairs["path.kind"] = self.path
        return pairs


@dataclass(frozen=True)
class SynthPivotOptions(SynthOptions):
    """Options of ``lmaps synth pivot``."""

    command: ClassVar[tuple[str, ...]] = ("synth", "pivot")
    kind: ClassVar[str] = "pivot"


@dataclass(frozen=True)
class SynthComplianceOptions(SynthOptions):
    """Options of ``lmaps synth compliance``."""

    command: ClassVar[tuple[str, ...]] = ("synth", "compliance")
    kind: ClassVar[str] = "compliance"


@dataclass(frozen=True)
class SynthTopics:
    """The MCAP topics written (None: not in this session)."""

    pose: str
    force: str
    audio: str | None
    labels: str
    tf: str | None


@dataclass(frozen=True)
class SynthTracker:
    """The tracker file written with ``--tracker``, and how to ingest it: ``tf`` (reference,
    tool), ``rate_hz`` and ``start_ns`` (the first frame's time; NDI files have no clock);
    ``jump_t_s``: when the patient was jolted (s from the first frame)."""

    file: Path
    format: str
    tf: tuple[str, str]
    rate_hz: float
    start_ns: int
    jump_t_s: tuple[float, ...]


@dataclass(frozen=True)
class SynthResult(StepResult):
    """What ``lmaps synth ... --json`` prints."""

    kind: str
    seed: int
    output: Path
    files: tuple[Path, ...]
    topics: SynthTopics
    tracker: SynthTracker | None = omit_none()


def _config(options: SynthOptions) -> tuple[Any, dict[str, Any], str]:
    """The session's parameters: defaults, then the TOML file, then the overrides; also the
    overrides applied and the file's SHA-256."""
    import hashlib

    import tomllib

    from lmaps.synthesis.config import CONFIGS, dotted_to_nested, with_overrides

    cfg = CONFIGS[options.kind]()
    config_hash = ""
    if options.config is not None:
        raw = options.config.read_bytes()
        config_hash = hashlib.sha256(raw).hexdigest()
        try:
            doc = tomllib.loads(raw.decode())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise InputError(f"{options.config}: not a valid TOML file ({err})") from err
        cfg = with_overrides(cfg, doc)
    pairs = options.overrides()
    return with_overrides(cfg, dotted_to_nested(pairs)), pairs, config_hash


def synth(options: SynthOptions, reporter: Reporter = NO_REPORT, *,
          block_s: float = BLOCK_S) -> SynthResult:
    """Simulate a session of ``options.kind`` and write its recordings and truth.

    A milling session is made and written ``block_s`` simulated seconds at a time (the
    files do not depend on it; memory grows with it, not with the duration).
    """
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.synth_writer import write_stream
    from lmaps.synthesis import calibration_sessions, milling_stream
    from lmaps.synthesis.config import to_dict
    from lmaps.synthesis.streaming import session_stream

    o = options
    o.check()
    kind = o.kind
    with step_scope():
        cfg, pairs, config_hash = _config(o)
        # milling sessions are made and written block by block (memory does not grow with
        # the duration); the calibration sessions are short and made whole
        if kind == "milling":
            stream = milling_stream.milling_stream(cfg, o.seed, block_s=block_s)
        elif kind == "pivot":
            stream = session_stream(calibration_sessions.pivot_session(cfg, o.seed))
        else:
            stream = session_stream(calibration_sessions.compliance_session(cfg, o.seed))
        # Not options.command_line(): no absolute paths, so the same seed and parameters give
        # the same bytes wherever the folder is.
        cmd = f"lmaps synth {kind} --seed {o.seed}" + (f" --config {o.config.name}" if o.config else "")
        cmd += "".join(f" --set {k}={v}" for k, v in sorted(pairs.items()))
        inputs = ((o.config.name, config_hash),) if o.config is not None else ()
        prov = Provenance(
            command_line=cmd, parameters={"kind": kind, "seed": o.seed, **to_dict(cfg)}, inputs=inputs
        )
        audio = getattr(cfg, "audio", None)
        poses: list[Any] = []

        def progress(block: Any) -> None:
            if o.tracker is not None and block.pose is not None:
                poses.append(block.pose)  # the tracker file is written from them at the end
            advance(1)

        with reporter.task(f"synth {kind}", stream.n_blocks) as advance:
            files = write_stream(
                o.output,
                stream,
                prov,
                cfg.topics,
                audio_format=audio.file_format if audio else "flac",
                audio_in_mcap=audio.in_mcap if audio else True,
                audio_block=audio.block if audio else 1024,
                tf=cfg.robot.tf,
                progress=progress,
            )
        tracked = None
        if o.tracker is not None:
            tracked = _write_tracker(o.output, o.tracker, poses, cfg.robot.pose_rate_hz, o.seed)
            files = [*files, tracked.file]
    topics = SynthTopics(
        pose=cfg.topics.pose,
        force=cfg.topics.force,
        audio=cfg.topics.audio if audio else None,
        labels=cfg.topics.labels,
        tf="/tf" if cfg.robot.tf else None,
    )
    return SynthResult(kind=kind, seed=o.seed, output=o.output, files=tuple(files), topics=topics, tracker=tracked)


def _write_tracker(out: Path, fmt: str, blocks: list[Any], rate_hz: float, seed: int) -> SynthTracker:
    """A tracker file of the flange poses as the tracker sees them: the block (and the
    reference fixed at its origin) moving in the tracker's frame, each tool missing in bursts.
    One frame per pose (the poses' rate), so the frame numbers stay exact."""
    import numpy as np

    from lmaps.formats.tracker import ToolTrack
    from lmaps.formats.tracker_write import write_ndi_csv, write_plus
    from lmaps.synthesis.tracking import TrackedSetup, occlusions, patient_motion

    t_ns = np.concatenate([b.t_ns for b in blocks])
    pos = np.concatenate([b.position for b in blocks])
    rot = np.concatenate([b.orientation for b in blocks])
    t0 = int(t_ns[0])
    frames = np.round((t_ns - t0) * (rate_hz / 1e9)).astype(np.int64)
    if np.any(np.diff(frames) <= 0):
        raise InputError(f"--tracker: the poses' stamps are too irregular for frames at {rate_hz:g} Hz")
    t = np.round(frames * (1e9 / rate_hz)).astype(np.int64)
    setup = TrackedSetup()
    motion = patient_motion(t / 1e9, setup, seed)
    p, q = motion.apply(pos, rot)
    rng = np.random.default_rng([seed, 0x0CC])
    seen_tool, seen_ref = occlusions(t.size, rate_hz, setup, rng), occlusions(t.size, rate_hz, setup, rng)

    def track(name: str, x: Any, r: Any, seen: Any) -> ToolTrack:
        return ToolTrack(name, "Tracker", t, np.where(seen[:, None], x, np.nan), np.where(seen[:, None], r, np.nan),
                         seen)

    if fmt == "ndi":
        tools = [track("Port 1: NDI 8700339 s/n:3A2B4C00", p, q, seen_tool),
                 track("Port 2: NDI 8700449 s/n:3A2B4C11", motion.position, motion.rotation, seen_ref)]
        path = write_ndi_csv(out / "tracker.csv", tools, rate_hz)
        tf = ("2", "1")
    else:
        tools = [track("Tool", p, q, seen_tool), track("Reference", motion.position, motion.rotation, seen_ref)]
        path = write_plus(out / "tracker.igs.mha", tools, t0_s=t0 / 1e9)
        tf = ("Reference", "Tool")
    return SynthTracker(path, fmt, tf, rate_hz, t0, motion.jump_t_s)
