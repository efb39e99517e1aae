"""Tracked tools end to end: a tracker file written from a synthetic recording's poses with a
moving patient, through ingest (--tf REFERENCE:TOOL), pivot calibration and the map, against
the same recording given as ROS poses."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.formats.session import read_session
from lmaps.formats.tracker import ToolTrack
from lmaps.formats.tracker_write import write_ndi_csv, write_plus
from lmaps.synthesis.tracking import TrackedSetup, occlusions, patient_motion
from lmaps.workflow.ingest import IngestOptions, ingest
from lmaps.workflow.pipeline import PipelineOptions, run_pipeline

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

SAMPLES = Path(__file__).resolve().parents[2] / "sample_data"
RATE = 250.0  # the synthetic poses' rate: one tracker frame per pose
MOTION = TrackedSetup(drift_mm_per_min=6.0, drift_deg_per_min=3.0, jumps=2, jump_mm=3.0)


def _tracker_for(folder: Path, out: Path, fmt: str, seed: int) -> tuple[Path, int]:
    """A tracker file of the recording's poses: the tool and a reference on the moving block.
    Returns the file and its first frame's time (ns)."""
    session = out / f"ros-{folder.name}.h5"
    ingest(IngestOptions(inputs=(folder / "recording.mcap",), output=session, skip=("audio",)))
    pose = read_session(session, streams=("pose",)).pose
    assert pose is not None
    t0 = int(pose.t_ns[0])
    frames = np.round((pose.t_ns - t0) * (RATE / 1e9)).astype(np.int64)
    assert np.all(np.diff(frames) > 0)  # the stamps' jitter (20 us) keeps one pose per frame
    t = np.round(frames * (1e9 / RATE)).astype(np.int64)
    motion = patient_motion(t / 1e9, MOTION, seed)
    p, q = motion.apply(pose.position, pose.orientation)
    rng = np.random.default_rng(seed)
    seen_tool, seen_ref = (occlusions(t.size, RATE, MOTION, rng) for _ in range(2))

    def track(name: str, pos: np.ndarray, rot: np.ndarray, seen: np.ndarray) -> ToolTrack:
        return ToolTrack(name, "Tracker", t, np.where(seen[:, None], pos, np.nan),
                         np.where(seen[:, None], rot, np.nan), seen)

    if fmt == "ndi":
        tools = [track("Port 1: NDI 8700339 s/n:1", p, q, seen_tool),
                 track("Port 2: NDI 8700449 s/n:2", motion.position, motion.rotation, seen_ref)]
        return write_ndi_csv(out / "tracker.csv", tools, RATE), t0
    tools = [track("Tool", p, q, seen_tool), track("Reference", motion.position, motion.rotation, seen_ref)]
    return write_plus(out / "tracker.igs.mha", tools, t0_s=t0 / 1e9), t0


def _study(dest: Path, tracked: str | None, seed: int = 1) -> Path:
    """pivot + two milling recordings (no compliance: a tracked tool has no compliance model);
    with ``tracked`` ("ndi", "plus" or "tracker-frame") the poses come from a tracker file."""
    lines = ['[pipeline]', 'blueprint = [0.0, 0.0, 180.0]', '']
    for i, name in enumerate(("pivot", "milling-raster", "milling-brownian")):
        src, d = SAMPLES / name, dest / name
        d.mkdir(parents=True)
        for f in src.iterdir():
            shutil.copy(f, d / f.name)
        inputs = [f"{name}/recording.mcap"] + ([f"{name}/audio.flac"] if (d / "audio.flac").exists() else [])
        ingest_opts: list[str] = []
        if tracked is not None:
            fmt = "ndi" if tracked == "tracker-frame" else tracked
            path, t0 = _tracker_for(src, d, fmt, seed + i)
            inputs.append(f"{name}/{path.name}")
            ingest_opts = (['tf = ["2", "1"]', f"rate = {RATE}", f"start_ns = {t0}"] if fmt == "ndi"
                           else ['tf = ["Reference", "Tool"]'])
            if tracked == "tracker-frame":
                ingest_opts = ['tool = "1"', f"rate = {RATE}", f"start_ns = {t0}"]
        if (d / "audio.flac").exists():
            ingest_opts.append('audio = "audio.flac"')  # the MCAP may carry an audio topic too
        role = "pivot" if name == "pivot" else "milling"
        lines += ["[[recording]]", f'name = "{name}"', f'role = "{role}"',
                  "inputs = [" + ", ".join(f'"{x}"' for x in inputs) + "]", f'truth = "{name}/truth.h5"']
        if ingest_opts:
            lines += ["[recording.ingest]", *ingest_opts]
        lines.append("")
    (dest / "lmaps.toml").write_text("\n".join(lines))
    return dest


def _tips(map_file: Path) -> tuple[np.ndarray, np.ndarray]:
    with h5py.File(map_file, "r") as f:
        return f["timeline/t_ns"][()], f["timeline/positions_mm"][()]


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["ndi", "plus"])
def test_a_tracked_recording_maps_as_its_ros_poses_within_a_voxel(tmp_path: Path, fmt: str) -> None:
    ros = run_pipeline(PipelineOptions(_study(tmp_path / "ros", None), tmp_path / "out-ros"))
    tracked = run_pipeline(PipelineOptions(_study(tmp_path / "trk", fmt), tmp_path / "out-trk"))
    assert not ros.failed and not tracked.failed
    a, b = ros.calibration, tracked.calibration
    assert a is not None and b is not None
    assert np.abs(np.asarray(a.tip_offset_mm) - np.asarray(b.tip_offset_mm)).max() < 0.05
    for name in ("milling-raster", "milling-brownian"):
        t_a, tip_a = _tips(tmp_path / "out-ros" / name / "map.h5")
        t_b, tip_b = _tips(tmp_path / "out-trk" / name / "map.h5")
        common, ia, ib = np.intersect1d(t_a, t_b, return_indices=True)
        assert common.size > 0.95 * t_a.size  # the tracker's missing frames (1 %) lose a few entries
        assert np.linalg.norm(tip_a[ia] - tip_b[ib], axis=1).max() < 0.5  # the voxel
    sa = json.loads((tmp_path / "out-ros" / "summary.json").read_text())["sessions"]
    sb = json.loads((tmp_path / "out-trk" / "summary.json").read_text())["sessions"]
    for name in ("milling-raster", "milling-brownian"):
        for view in ("ptm", "tfm"):
            share = [s[name][view]["correct"] / (s[name][view]["correct"] + s[name][view]["incorrect"])
                     for s in (sa, sb)]
            assert abs(share[0] - share[1]) < 0.02, (name, view, share)


@pytest.mark.slow
def test_in_the_trackers_frame_the_patients_motion_smears_the_map(tmp_path: Path) -> None:
    ref = run_pipeline(PipelineOptions(_study(tmp_path / "ref", "ndi"), tmp_path / "out-ref"))
    raw = run_pipeline(PipelineOptions(_study(tmp_path / "raw", "tracker-frame"), tmp_path / "out-raw"))
    by_ref = {s.name: s for s in ref.sessions}
    by_raw = {s.name: s for s in raw.sessions}
    for name in ("milling-raster", "milling-brownian"):
        e_ref, e_raw = by_ref[name].tip_error, by_raw[name].tip_error
        assert e_ref is not None and e_raw is not None
        # the reference's frame: the ROS poses' error (no deflection correction for a tracked tool);
        # the tracker's frame adds the patient's drift and jumps of 3 mm
        print(name, "reference frame", e_ref, "tracker frame", e_raw)
        assert e_raw.mean > e_ref.mean + 1.0 and e_raw.max > e_ref.max + 2.0


def test_tool_and_tf_together_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="one of them"):
        ingest(IngestOptions(inputs=(SAMPLES / "pivot" / "recording.mcap",), output=tmp_path / "s.h5", tool="1",
                             tf=("2", "1")))
    with pytest.raises(InputError, match=r"--tool 1: no tracker file"):
        ingest(IngestOptions(inputs=(SAMPLES / "pivot" / "recording.mcap",), output=tmp_path / "s.h5", tool="1"))
    assert not (tmp_path / "s.h5").exists()


@pytest.mark.parametrize("fmt", ["ndi", "plus"])
def test_synth_tracker_writes_the_flange_through_a_moving_patient(tmp_path: Path, fmt: str) -> None:
    from lmaps.workflow.synth import SynthPivotOptions, synth

    res = synth(SynthPivotOptions(output=tmp_path / "p", seed=3, tracker=fmt))
    trk = res.tracker
    assert trk is not None and trk.file in res.files and len(trk.jump_t_s) == 3
    assert "tracker" in res.to_json() and trk.file.exists()
    ros = ingest(IngestOptions(inputs=(tmp_path / "p" / "recording.mcap",), output=tmp_path / "ros.h5"))
    rate = {"rate": trk.rate_hz, "start_ns": trk.start_ns} if fmt == "ndi" else {}
    chained = ingest(IngestOptions(inputs=(trk.file,), output=tmp_path / "ref.h5", tf=trk.tf, **rate))
    raw = ingest(IngestOptions(inputs=(trk.file,), output=tmp_path / "raw.h5", tool=trk.tf[1], **rate))
    a = read_session(ros.output, streams=("pose",)).pose
    b = read_session(chained.output, streams=("pose",)).pose
    c = read_session(raw.output, streams=("pose",)).pose
    assert a is not None and b is not None and c is not None
    assert 0.97 * a.t_ns.size < b.t_ns.size < a.t_ns.size  # occlusions: ~2 % of the frames lost
    i = np.searchsorted(a.t_ns, b.t_ns - 100_000)  # the frame times are the stamps without their jitter
    assert np.abs(a.t_ns[i] - b.t_ns).max() < 100_000
    np.testing.assert_allclose(b.position, a.position[i], atol=2e-3)  # the reference frame: the flange's
    j = np.searchsorted(a.t_ns, c.t_ns - 100_000)
    moved = np.linalg.norm(c.position - a.position[j], axis=1)
    assert moved.max() > 2.0  # the tracker's frame: the patient's jolts (2 mm) and drift
    with pytest.raises(InputError, match="--tracker: expected ndi or plus"):
        synth(SynthPivotOptions(output=tmp_path / "q", tracker="optotrak"))
