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
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, step_scope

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

    def check(self) -> None:
        if self.kind not in ("milling", "pivot", "compliance"):
            raise InputError("use SynthMillingOptions, SynthPivotOptions or SynthComplianceOptions")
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
class SynthResult(StepResult):
    """What ``lmaps synth ... --json`` prints."""

    kind: str
    seed: int
    output: Path
    files: tuple[Path, ...]
    topics: SynthTopics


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
                progress=lambda _block: advance(1),
            )
    topics = SynthTopics(
        pose=cfg.topics.pose,
        force=cfg.topics.force,
        audio=cfg.topics.audio if audio else None,
        labels=cfg.topics.labels,
        tf="/tf" if cfg.robot.tf else None,
    )
    return SynthResult(kind=kind, seed=o.seed, output=o.output, files=tuple(files), topics=topics)
