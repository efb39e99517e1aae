"""A tracker file as a recording (``inspect``, ``ingest``): each tool is a pose candidate, and
``--tf REFERENCE:TOOL`` chains two tools (the tool in the reference's frame).

NDI CSV exports carry no clock: their times are the frame numbers at the tracker's rate
(``--rate``, 60 Hz by default) from ``--start`` (ns since the epoch; 0 when not given, with a
warning, since the other streams of a session are on a clock). PLUS files carry their
timestamps (s), used as they are.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lmaps.errors import InputError
from lmaps.formats.recording import Candidate, Recording, RecordingSummary, TopicSummary, time_stats
from lmaps.formats.tracker import TrackerFile, chain
from lmaps.formats.tracker_ndi import DEFAULT_RATE_HZ, is_ndi_csv, read_ndi_csv
from lmaps.formats.tracker_plus import is_plus_header, read_plus
from lmaps.types import PoseLog

__all__ = ["TRACKER_SOURCE", "TrackerRecording", "sniff_tracker", "tracked_source"]

TRACKER_SOURCE = "tracker "  # how a session's pose source begins when the poses came from a tracker file

_KIND = {"ndi-csv": "NDI tool", "plus-mha": "PLUS transform"}


def sniff_tracker(path: Path, head: bytes) -> bool:
    """Whether ``path`` (whose first bytes are ``head``) is a tracker file lmaps reads."""
    if is_plus_header(head):
        return True
    text = head.decode("utf-8-sig", "replace")  # 4 KiB may end inside a character
    if is_ndi_csv(text.splitlines()[0] if text else ""):
        return True
    if len(head) >= 4096 and "\n" not in text:  # a header longer than the bytes given: read it whole
        with path.open("rb") as fh:
            line = fh.readline(1 << 20).decode("utf-8-sig", "replace")
        return is_ndi_csv(line)
    return False


class TrackerRecording(Recording):
    """An NDI CSV export or a PLUS sequence metafile."""

    def __init__(self, path: Path, rate_hz: float | None = None, start_ns: int | None = None) -> None:
        super().__init__(path)
        with path.open("rb") as fh:
            head = fh.read(64)
        self.file: TrackerFile = read_plus(path) if is_plus_header(head) else read_ndi_csv(
            path, rate_hz if rate_hz is not None else DEFAULT_RATE_HZ)
        self.format = self.file.format
        self.offset_ns = 0
        if self.file.format == "ndi-csv":
            self.offset_ns = start_ns if start_ns is not None else 0
            if start_ns is None:
                self.warnings.append(f"{path}: an NDI export has no clock: its times start at 0 (give --start NS, "
                                     "the first frame's time, to put it on the other streams' clock)")

    def candidates(self) -> list[Candidate]:
        return [Candidate("pose", t.name, self, f"{_KIND[self.format]}, {t.n_valid} valid of {t.t_ns.size} frames")
                for t in self.file.tools]

    def summary(self) -> RecordingSummary:
        topics = []
        for t in self.file.tools:
            stamps = t.t_ns[t.valid] + self.offset_ns
            dropped = ", ".join(f"{n} {s}" for s, n in t.dropped)
            note = (f"{t.n_valid} valid of {t.t_ns.size} frames" + (f"; dropped: {dropped}" if dropped else "")
                    + (f"; also picked as {', '.join(t.aliases)}" if t.aliases else "")
                    + (f"; frames at {self.file.rate_hz:g} Hz (--rate)" if self.file.rate_hz is not None else ""))
            topics.append(TopicSummary(t.name, _KIND[self.format], self.format, "pose", t.n_valid,
                                       frame_ids=(f"{t.frame_id}->{t.name}",), note=note, **time_stats(stamps)))
        starts = [x.start_ns for x in topics if x.start_ns is not None]
        ends = [x.end_ns for x in topics if x.end_ns is not None]
        return RecordingSummary(str(self.path), self.format, tuple(topics), (),
                                min(starts) if starts else None, max(ends) if ends else None)

    def pose(self, tool: str | None, tf: tuple[str, str] | None) -> tuple[PoseLog, list[str], str]:
        """The chosen tool's valid frames (in the tracker's frame), or with ``tf`` = (reference,
        tool) the tool in the reference's frame; warnings count the frames dropped; the source's
        description for the session (it begins with :data:`TRACKER_SOURCE`)."""
        where = str(self.path)
        if tf is not None:
            ref, child = self.file.tool(tf[0]), self.file.tool(tf[1])
            if ref is child:
                raise InputError(f"--tf {tf[0]}:{tf[1]}: both name the tool {ref.name} of {where}")
            res = chain(ref, child, f"{where}: --tf {tf[0]}:{tf[1]}")
            poses = res.poses
            source = f"{TRACKER_SOURCE}{where} ({self.format}): {child.name} in {ref.name}'s frame"
            notes = [f"{where}: {child.name} in {ref.name}'s frame: {poses.t_ns.size} frames; dropped "
                     f"{res.dropped_tool} where {child.name} was not seen and {res.dropped_reference} where "
                     f"{ref.name} was not" + (" (interpolated onto the tool's frames)" if res.interpolated else "")]
        else:
            if tool is None:
                if len(self.file.tools) != 1:
                    raise InputError(f"{where}: several tools; choose one with --tool NAME or chain two with --tf "
                                     f"REFERENCE:TOOL; its tools are {self.file.names()}")
                track = self.file.tools[0]
            else:
                track = self.file.tool(tool)
            if track.n_valid == 0:
                raise InputError(f"{where}: {track.name} has no valid frame ({track.t_ns.size} frames)")
            poses = track.poses()
            source = f"{TRACKER_SOURCE}{where} ({self.format}): {track.name} in the tracker's frame"
            lost = track.t_ns.size - track.n_valid
            notes = [f"{where}: {track.name}: dropped {lost} of {track.t_ns.size} frames where it was not seen "
                     f"({', '.join(f'{n} {s}' for s, n in track.dropped)})"] if lost else []
        shifted = PoseLog(poses.t_ns + np.int64(self.offset_ns), poses.position, poses.orientation, poses.frame_id,
                          poses.child_frame_id)
        return shifted, notes, source


def tracked_source(session: str | Path) -> str | None:
    """The pose source of a session whose poses came from a tracker file, else None."""
    from lmaps.formats._hdf5 import attr_text, open_h5

    with open_h5(session) as f:
        source = attr_text(f["pose"].attrs.get("source", "")) if "pose" in f else ""
    return source if source.startswith(TRACKER_SOURCE) else None
