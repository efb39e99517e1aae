"""The ingest and inspect steps: recordings into one HDF5 session, or a summary of one.

``ingest(IngestOptions(inputs=(...), output=...))`` reads any mix of MCAP, rosbag2 folders,
ROS 1 bags, CSV logs and WAV/FLAC files of one recording into a session file (written
atomically: a refusal leaves nothing). CSV inputs follow the CSV options of the call
(``columns``, ``time_unit``, ``rate``, ``length_unit``, ``angle_unit``, ``orientation``,
``quat_order``, ``matrix_order``), or, for a file named in ``csv_files``, conventions of
their own. docs/ingest.md describes the conventions with a worked row each.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from lmaps.errors import InputError
from lmaps.formats.csv_conventions import CsvConventions, CsvFile, format_columns
from lmaps.formats.recording import TopicSummary
from lmaps.workflow._step import NO_REPORT, Reporter, StepOptions, StepResult, arg, internal, jsonable, step_scope

if TYPE_CHECKING:
    from lmaps.formats.session import Session

__all__ = [
    "IngestOptions",
    "IngestResult",
    "IngestedStream",
    "InspectOptions",
    "InspectResult",
    "ingest",
    "inspect",
]

STREAM_KINDS = ("force", "pose", "audio", "labels")


@dataclass(frozen=True, kw_only=True)
class CsvOptionFields(StepOptions):
    """The CSV options shared by ``lmaps ingest`` and ``lmaps inspect`` (applied to every CSV
    input that has no :class:`CsvFile` entry of its own). Units as named."""

    columns: tuple[tuple[str, str], ...] = arg(())
    time_unit: str | None = arg(None)
    rate: float | None = arg(None)
    length_unit: str = arg("mm")
    angle_unit: str | None = arg(None)
    orientation: str = arg("auto")
    quat_order: str = arg("xyzw")
    matrix_order: str = arg("row")

    def __post_init__(self) -> None:
        # Callers that build options from a manifest (TOML tables, arrays) may pass a mapping
        # and lists; the record keeps the declared tuple types.
        cols: Any = self.columns
        if isinstance(cols, Mapping):
            object.__setattr__(self, "columns", tuple((str(k), str(v)) for k, v in cols.items()))
        elif isinstance(cols, list):
            object.__setattr__(self, "columns", tuple(tuple(c) for c in cols))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):
                object.__setattr__(self, f.name, tuple(value))

    def csv_conventions(self) -> CsvConventions:
        conv = CsvConventions(
            columns=self.columns,
            time_unit=self.time_unit,
            rate_hz=self.rate,
            length_unit=self.length_unit,
            angle_unit=self.angle_unit,
            orientation=self.orientation,
            quat_order=self.quat_order,
            matrix_order=self.matrix_order,
        )
        conv.check()
        return conv

    def _argv_with(self, extra: dict[str, str | None]) -> tuple[str, ...]:
        """``to_argv`` for fields whose spelling is not the generic one (pairs, PARENT:CHILD)."""
        cleared: dict[str, None] = dict.fromkeys(extra)
        plain = dataclasses.replace(self, columns=(), **cleared)  # type: ignore[arg-type]
        argv = list(StepOptions.to_argv(plain))
        if self.columns:
            argv += ["--columns", format_columns(self.columns)]
        for key, text in extra.items():
            if text is not None:
                argv += ["--" + key.replace("_", "-"), text]
        return tuple(argv)

    def to_argv(self) -> tuple[str, ...]:
        return self._argv_with({})


@dataclass(frozen=True)
class IngestOptions(CsvOptionFields):
    """Options of :func:`ingest` (``lmaps ingest INPUT... -o SESSION``).

    inputs : recordings (MCAP, rosbag2 folder, ROS 1 bag, CSV, WAV/FLAC), all of one session.
    tf : (parent, child) frames: the pose from the tf tree (``--tf PARENT:CHILD``).
    start_ns : audio start, and the first time of ``rate`` CSV files (ns since the epoch).
    csv_files : conventions for single CSV inputs (each replaces the CSV options for its file).
    sort_time : sort backward time stamps (with a warning) instead of refusing them.
    """

    command: ClassVar[tuple[str, ...]] = ("ingest",)

    inputs: tuple[Path, ...] = arg(positional=True, many=True)
    output: Path = arg(flag="-o")
    force_topic: str | None = arg(None)
    pose_topic: str | None = arg(None)
    tf: tuple[str, str] | None = arg(None)
    audio: str | None = arg(None)
    labels: str | None = arg(None)
    skip: tuple[str, ...] = arg((), many=True)
    time: str = arg("header")
    ros_length_unit: str = arg("m")
    start_ns: int | None = arg(None, flag="--start")
    audio_channel: int | None = arg(None)
    allow_partial: bool = arg(False)
    drop_nonfinite: bool = arg(False)
    sort_time: bool = arg(False)
    csv_files: tuple[CsvFile, ...] = arg((), flag="--csv-file", many=True)
    tool: str | None = arg(None)  # a tracker file's tool as the pose (name, port, ROM)

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "inputs", tuple(Path(p) for p in self.inputs))
        object.__setattr__(self, "output", Path(self.output))
        files: Any = self.csv_files
        object.__setattr__(self, "csv_files", tuple(CsvFile.parse(f) if isinstance(f, str) else f for f in files))

    def to_argv(self) -> tuple[str, ...]:
        return self._argv_with({"tf": None if self.tf is None else f"{self.tf[0]}:{self.tf[1]}"})

    def check(self) -> None:
        """Refuse options that cannot be used, before reading anything."""
        if not self.inputs:
            raise InputError("no input recordings given")
        for name, value, allowed in (("--time", self.time, ("header", "log")),
                                     ("--ros-length-unit", self.ros_length_unit, ("mm", "m"))):
            if value not in allowed:
                raise InputError(f"{name}: expected one of {', '.join(allowed)}, got {value!r}")
        for s in self.skip:
            if s not in STREAM_KINDS:
                raise InputError(f"--skip: unknown stream {s!r}; expected one of {', '.join(STREAM_KINDS)}")
        if self.tf is not None and not (len(self.tf) == 2 and all(self.tf)):
            raise InputError(f"--tf: expected PARENT:CHILD frames, got {self.tf!r}")
        if self.tf is not None and self.pose_topic is not None:
            raise InputError("give the pose as --pose-topic or as --tf PARENT:CHILD, not both")
        if self.tool is not None and (self.tf is not None or self.pose_topic is not None):
            raise InputError("give the pose as --tool, --pose-topic or --tf PARENT:CHILD, one of them")
        self.csv_conventions()
        known = {p.resolve() for p in self.inputs}
        for f in self.csv_files:
            f.conventions.check()
            if f.path.resolve() not in known:
                raise InputError(f"--csv-file {f.path}: not one of the inputs "
                                 f"({', '.join(str(p) for p in self.inputs)})")
        out = self.output.resolve()
        if any(out == p.resolve() or out.is_relative_to(p.resolve()) for p in self.inputs):
            raise InputError(f"{self.output}: the output would overwrite an input; choose another path")

    def read_options(self) -> Any:
        """The reading half, as :class:`lmaps.formats.ingest.IngestOptions`."""
        from lmaps.formats.ingest import IngestOptions as ReadOptions

        return ReadOptions(
            force_topic=self.force_topic, pose_topic=self.pose_topic, tf=self.tf,
            audio=self.audio, labels=self.labels, skip=self.skip, time=self.time,
            length_unit=self.length_unit, ros_length_unit=self.ros_length_unit,
            columns=dict(self.columns), start_ns=self.start_ns, audio_channel=self.audio_channel,
            allow_partial=self.allow_partial, drop_nonfinite=self.drop_nonfinite,
            strict_time=not self.sort_time, csv=self.csv_conventions(), csv_files=self.csv_files,
            tool=self.tool)


@dataclass(frozen=True)
class IngestedStream:
    """One stream of the session: samples (audio: frames) and where it came from."""

    count: int
    source: str


@dataclass(frozen=True)
class IngestResult(StepResult):
    """What ``lmaps ingest --json`` prints: the session written, its streams, the warnings.

    ``session`` (the logs read), ``chosen`` (the source picked for each stream) and
    ``stats`` (reader statistics) are for Python callers. The audio track and the force and
    pose topics are written to the file block by block as they are read, never held whole:
    ``session`` reads the session back from ``output`` on first use (``logs`` holds the
    streams that were read whole).
    """

    output: Path
    streams: dict[str, IngestedStream]
    warnings: tuple[str, ...]
    logs: Session = internal()
    chosen: dict[str, str] = internal(default_factory=dict)
    stats: dict[str, Any] = internal(default_factory=dict)

    @functools.cached_property
    def session(self) -> Session:
        """The session as written, read back from ``output`` (every stream, the audio whole)."""
        from lmaps.formats.session import read_session

        return read_session(self.output)


def _parameters(options: StepOptions) -> dict[str, Any]:
    """Non-default option values for the provenance (as the command line has them)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(options):
        value = getattr(options, f.name)
        if f.name in ("inputs", "output") or value in (None, (), False) or value == f.default:
            continue
        out[f.name] = [v.to_spec() for v in value] if f.name == "csv_files" else jsonable(value)
    return out


def ingest(options: IngestOptions, reporter: Reporter = NO_REPORT) -> IngestResult:
    """Read recordings into one time-aligned HDF5 session, written atomically."""
    from contextlib import ExitStack

    from lmaps.formats.ingest import ingest_to
    from lmaps.formats.provenance import Provenance

    o = options
    o.check()
    read = o.read_options()
    stack = ExitStack()
    bar: list[Any] = [lambda n=1: None]

    def on_total(n: int) -> None:
        bar[0] = stack.enter_context(reporter.task("reading messages", n))

    def provenance(chosen: dict[str, str]) -> Provenance:
        params = {**_parameters(o), "streams": chosen}
        return Provenance.capture(parameters=params, inputs=[str(p) for p in o.inputs],
                                  command_line=o.command_line())

    with step_scope(), stack:
        # the session is written as the inputs are read (the audio in blocks), atomically
        got = ingest_to(o.output, list(o.inputs), read, provenance, advance=lambda n: bar[0](n),
                        on_total=on_total)
    sources = dict(got.session.sources)
    return IngestResult(
        output=o.output,
        streams={k: IngestedStream(n, sources.get(k, "")) for k, n in got.counts().items()},
        warnings=tuple(got.warnings),
        logs=got.session,
        chosen=dict(got.chosen),
        stats=dict(got.stats),
    )


@dataclass(frozen=True)
class InspectOptions(CsvOptionFields):
    """Options of :func:`inspect` (``lmaps inspect FILE``): the recording and, for a CSV
    file, how to read its columns. ``start_ns`` is the first time of a ``rate`` CSV."""

    command: ClassVar[tuple[str, ...]] = ("inspect",)

    file: Path = arg(positional=True)
    start_ns: int | None = arg(None, flag="--start")

    def check(self) -> None:
        self.csv_conventions()


@dataclass(frozen=True)
class InspectResult(StepResult):
    """What ``lmaps inspect --json`` prints: topics (streams), types, counts, rates (Hz,
    min/median/max from log times), gaps (intervals over 5x the median), frame ids,
    problems, start and end (ns) and the duration (s). ``warnings`` go to stderr."""

    path: str
    format: str
    topics: tuple[TopicSummary, ...]
    problems: tuple[str, ...]
    start_ns: int | None
    end_ns: int | None
    duration_s: float
    warnings: tuple[str, ...] = internal(())


def inspect(options: InspectOptions, reporter: Reporter = NO_REPORT) -> InspectResult:
    """Summarise one recording (nothing is written)."""
    from lmaps.formats.recording import open_recording

    o = options
    o.check()
    with step_scope(), open_recording(o.file, csv=o.csv_conventions(), start_ns=o.start_ns) as rec:
        s = rec.summary()
    return InspectResult(path=s.path, format=s.format, topics=s.topics, problems=s.problems,
                         start_ns=s.start_ns, end_ns=s.end_ns, duration_s=s.duration_s,
                         warnings=tuple(rec.warnings))
