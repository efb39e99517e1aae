"""Figures checked on the matplotlib objects (not pixels): axes in base-frame mm, labels with
units, one legend entry per label shown, one surface per label in 3-D, the session panels."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.formats.figures import pyplot
from lmaps.formats.plot_map import (
    MapPanel,
    SliceSpec,
    default_slice,
    label_surface,
    map_3d_figure,
    map_3d_png,
    map_slices_figure,
    map_slices_png,
    slice_index,
)
from lmaps.formats.plot_session import (
    Band,
    audio_level_db,
    session_figure,
    session_png,
    time_origin_text,
    timeline_intervals,
)
from lmaps.mapping.grid import Grid
from lmaps.mapping.labels import LabelTable
from lmaps.sensing.timeline import Intervals, Timeline
from lmaps.types import AudioLog, ForceLog

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
GRID = Grid((450.0, -10.0, 80.0), 0.5, (12, 10, 8))  # x 450..456, y -10..-5, z 80..84 mm
LABELS = LabelTable.default()


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from the PNG's IHDR chunk (the file opens as a PNG)."""
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC and head[12:16] == b"IHDR"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def layered(dura: bool = True) -> np.ndarray:
    """z layers: dura (z < 81), bone (81..82), empty above; x >= 10 never observed."""
    v = np.full(GRID.shape, 1, np.uint8)
    v[:, :, :4] = 2
    if dura:
        v[:, :, :2] = 3
    v[10:, :, :] = 0
    return v


def legend_texts(fig: Any) -> list[str]:
    return [t.get_text() for lg in fig.legends for t in lg.get_texts()]


def close(fig: Any) -> None:
    pyplot().close(fig)


def test_slice_index_takes_base_frame_mm_and_names_the_range() -> None:
    assert slice_index(GRID, 2, 80.0) == 0
    assert slice_index(GRID, 2, 80.49) == 0
    assert slice_index(GRID, 2, 80.5) == 1
    assert slice_index(GRID, 0, 455.99) == 11
    assert SliceSpec(2, 1).position_mm(GRID) == pytest.approx(80.75)  # the voxels' centre
    with pytest.raises(InputError, match=r"z=84: outside the map.s grid, which spans z 80 \.\. 84 mm"):
        slice_index(GRID, 2, 84.0)
    with pytest.raises(InputError, match=r"spans y -10 \.\. -5 mm"):
        slice_index(GRID, 1, 0.0)


def test_default_slice_is_the_middle_of_the_known_voxels() -> None:
    v = np.zeros(GRID.shape, np.uint8)
    v[2:7, 1, 3] = 2
    assert default_slice(v, 0) == SliceSpec(0, 4)
    assert default_slice(v, 2) == SliceSpec(2, 3)
    assert default_slice(np.zeros(GRID.shape, np.uint8), 1) == SliceSpec(1, 5)  # nothing known: the middle


def test_slices_are_in_base_frame_mm_with_a_legend_of_the_labels_shown() -> None:
    panels = [MapPanel("truth", layered(), GRID), MapPanel("PTM", layered(dura=False), GRID)]
    fig = map_slices_figure(panels, LABELS, [SliceSpec(1, 3), SliceSpec(2, 3)], title="t")
    axes = fig.axes
    assert len(axes) == 4  # two slices (rows) x two panels (columns)
    xz, xy = axes[0], axes[2]  # row-major: the y slices of both panels, then the z slices
    assert (xz.get_xlabel(), xz.get_ylabel()) == ("x (mm)", "z (mm)")
    assert (xy.get_xlabel(), xy.get_ylabel()) == ("x (mm)", "y (mm)")
    assert xz.get_xlim() == pytest.approx((450.0, 456.0)) and xz.get_ylim() == pytest.approx((80.0, 84.0))
    assert xy.get_ylim() == pytest.approx((-10.0, -5.0))
    assert xz.images[0].get_extent() == pytest.approx([450.0, 456.0, 80.0, 84.0])
    assert "y = -8.25 mm" in xz.get_title()  # the plane through voxel centres
    assert legend_texts(fig) == ["unknown", "empty", "bone", "dura"]
    close(fig)
    fig = map_slices_figure([MapPanel("", layered(dura=False)[:10], Grid(GRID.origin_mm, 0.5, (10, 10, 8)))],
                            LABELS, [SliceSpec(2, 5)])
    assert legend_texts(fig) == ["empty"]  # only what the slice shows
    close(fig)


def test_label_surface_runs_along_the_voxel_faces_in_mm() -> None:
    mask = np.zeros(GRID.shape, bool)
    mask[2:5, 1:4, 0:3] = True
    verts, faces = label_surface(mask, GRID)
    assert faces.shape[1] == 3 and faces.shape[0] > 0
    lo = np.asarray(GRID.origin_mm) + np.array([2, 1, 0]) * 0.5
    hi = np.asarray(GRID.origin_mm) + np.array([5, 4, 3]) * 0.5
    # within half a voxel of the boundary: on or inside the faces of the box
    assert np.all(verts >= lo - 1e-9) and np.all(verts <= hi + 1e-9)
    assert verts.min(axis=0) == pytest.approx(lo, abs=0.26) and verts.max(axis=0) == pytest.approx(hi, abs=0.26)


def _overlaps(boxes: list[Any]) -> list[tuple[int, int]]:
    return [(i, j) for (i, a), (j, b) in itertools.combinations(enumerate(boxes), 2) if a.overlaps(b)]


def test_3d_view_has_one_surface_per_label_present_and_readable_ticks() -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = map_3d_figure([MapPanel("truth", layered(), GRID), MapPanel("PTM", layered(dura=False), GRID)], LABELS)
    ax_truth, ax_ptm = fig.axes
    polys = [c for c in ax_truth.collections if isinstance(c, Poly3DCollection)]
    assert sorted(p.get_label() for p in polys) == ["bone", "dura", "empty"]
    assert sorted(p.get_label() for p in ax_ptm.collections if isinstance(p, Poly3DCollection)) == ["bone", "empty"]
    assert legend_texts(fig) == ["empty", "bone", "dura"]
    assert (ax_truth.get_xlabel(), ax_truth.get_ylabel(), ax_truth.get_zlabel()) == ("x (mm)", "y (mm)", "z (mm)")
    assert ax_truth.get_xlim() == pytest.approx((450.0, 456.0)) and ax_truth.get_zlim() == pytest.approx((80.0, 84.0))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        boxes = [t.get_window_extent(renderer) for axis in (ax.xaxis, ax.yaxis, ax.zaxis)
                 for t in axis.get_ticklabels() if t.get_visible() and t.get_text()]
        assert len(boxes) >= 4
        assert _overlaps(boxes) == [], "tick labels overlap"
    close(fig)


def test_3d_cut_leaves_out_the_front_half() -> None:
    v = layered()
    fig = map_3d_figure([MapPanel("p", v, GRID)], LABELS, cut=SliceSpec(1, 5))
    assert len(fig.axes[0].collections) == 3
    close(fig)
    v[:, 5:, :] = 0  # everything behind the cut unknown: nothing left to draw
    fig = map_3d_figure([MapPanel("p", v, GRID)], LABELS, cut=SliceSpec(1, 5))
    assert len(fig.axes[0].collections) == 0 and legend_texts(fig) == []
    close(fig)


def test_map_pngs_are_written(tmp_path: Path) -> None:
    panels = [MapPanel("truth", layered(), GRID)]
    p = map_slices_png(tmp_path / "s.png", panels, LABELS, [SliceSpec(1, 2)], description="lmaps map plot m.h5")
    w, h = png_size(p)
    assert w > 200 and h > 200
    assert b"lmaps map plot m.h5" in p.read_bytes()  # the command line in the PNG's text
    w, h = png_size(map_3d_png(tmp_path / "3d.png", panels, LABELS))
    assert w > 200 and h > 200
    assert sorted(x.name for x in tmp_path.iterdir()) == ["3d.png", "s.png"]


# ---------------------------------------------------------------------------- session

T0 = 1_700_000_000_000_000_000


def session_logs() -> tuple[ForceLog, AudioLog, list[Band]]:
    t = T0 + np.arange(0, 3_000_000_000, 10_000_000, dtype=np.int64)  # 3 s at 100 Hz
    f = np.zeros((t.size, 3))
    f[:, 2] = np.where((t - T0) > 1_000_000_000, 5.0, 0.0)
    force = ForceLog(t, f, f * 0.01)
    rate = 8000
    x = (0.5 * np.sin(2 * np.pi * 440 * np.arange(3 * rate) / rate)).astype(np.float32)
    audio = AudioLog(x, rate, T0 + 500_000_000)
    truth = Intervals(np.array([T0, T0 + 1_000_000_000]), np.array([T0 + 1_000_000_000, T0 + 3_000_000_000]),
                      np.array([0, 1], np.int16), ("air", "bone"))
    tl = Timeline(np.array([T0, T0 + 1_000_000_000, T0 + 2_000_000_000]), np.array([1, 2, 2], np.int16),
                  np.full(3, np.nan, np.float32), ("unknown", "empty", "bone"))
    return force, audio, [Band("fused classes", timeline_intervals(tl)), Band("truth: contact", truth)]


def test_session_figure_has_the_panels_units_and_legend() -> None:
    force, audio, bands = session_logs()
    fig = session_figure(t0_ns=T0, force=force, audio=audio, bands=bands)
    axes = fig.axes
    assert [a.get_ylabel() for a in axes] == ["|F| (N)", "|torque| (N·m)", "audio level\n(dB re full scale)", ""]
    assert [t.get_text() for t in axes[3].get_yticklabels()] == ["truth: contact", "fused classes"]
    assert [t.get_text() for t in axes[3].get_legend().get_texts()] == ["empty", "bone", "air"]
    assert "s from the session's first sample, t0 = 1700000000.000 s" in axes[3].get_xlabel()
    assert all(a.get_shared_x_axes().joined(a, axes[0]) for a in axes)
    assert axes[0].lines[0].get_ydata().max() == pytest.approx(5.0)
    assert axes[2].lines[0].get_xdata()[0] == pytest.approx(0.55)  # audio starts 0.5 s in; window centre
    close(fig)
    fig = session_figure(t0_ns=T0, bands=bands[1:])
    assert len(fig.axes) == 1
    close(fig)
    with pytest.raises(ValueError, match="nothing to plot"):
        session_figure(t0_ns=T0)


def test_audio_level_is_rms_in_db_over_tenth_second_windows() -> None:
    _, audio, _ = session_logs()
    t, db = audio_level_db(audio)
    assert t.size == 30 and db.shape == (30,)
    assert db == pytest.approx(20 * np.log10(0.5 / np.sqrt(2)), abs=0.01)
    silent = AudioLog(np.zeros(800, np.float32), 8000)
    assert audio_level_db(silent)[1] == pytest.approx([-120.0])


def test_timeline_intervals_merge_equal_neighbours_and_end_one_step_late() -> None:
    tl = Timeline(np.array([0, 10, 20, 30], np.int64), np.array([1, 1, 2, 2], np.int16),
                  np.zeros(4, np.float32), ("unknown", "a", "b"))
    iv = timeline_intervals(tl)
    assert iv.t_start_ns.tolist() == [0, 20] and iv.t_end_ns.tolist() == [20, 40] and iv.codes.tolist() == [1, 2]
    assert timeline_intervals(tl, end_ns=100).t_end_ns.tolist() == [20, 100]


def test_time_origin_text_gives_seconds_and_utc() -> None:
    assert time_origin_text(T0 + 250_000_000) == "1700000000.250 s (2023-11-14 22:13:20 UTC)"
    assert time_origin_text(5_000_000_000) == "5.000 s"


def test_session_png_is_written(tmp_path: Path) -> None:
    force, audio, bands = session_logs()
    w, h = png_size(session_png(tmp_path / "s.png", t0_ns=T0, force=force, audio=audio, bands=bands))
    assert w > 600 and h > 400


# ---------------------------------------------------------------------------- calibration (issue 18)


def _captured(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    import lmaps.formats.calibration_plots as cp

    figs: list[Any] = []
    monkeypatch.setattr(cp, "_save", lambda fig, path: figs.append(fig) or Path(path))
    return figs


def test_pivot_threshold_line_is_inside_the_axes(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "calibration"))
    from calib_truth import pivot_poses

    from lmaps.calibration.pivot import PivotCalibration
    from lmaps.formats.calibration_plots import pivot_residuals_png

    figs = _captured(monkeypatch)
    cal = PivotCalibration.from_poses(pivot_poses(n=60, noise_mm=0.02)[0])
    pivot_residuals_png(cal, "unused.png")
    ax = figs[0].axes[0]
    lo, hi = ax.get_ylim()
    assert np.isfinite(cal.threshold_mm) and lo < cal.threshold_mm < hi * 0.9  # not on the frame
    assert any(t.get_text().startswith("rejection threshold") for t in ax.get_legend().get_texts())
    close(figs[0])


def test_compliance_scatter_names_its_approaches(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "calibration"))
    from calib_truth import TOOL_OFFSET, approach_logs

    from lmaps.calibration.compliance import ComplianceEstimate
    from lmaps.calibration.tool import ToolModel
    from lmaps.formats.calibration_plots import compliance_fit_png

    figs = _captured(monkeypatch)
    force, poses, _ = approach_logs(approaches=4)
    est = ComplianceEstimate.from_logs(force, poses, tool=ToolModel(TOOL_OFFSET))
    compliance_fit_png(est, "unused.png")
    names = legend_texts(figs[0])
    assert names == [f"approach {int(a) + 1}" for a in np.unique(est.approach)]
    assert [a.get_xlabel() for a in figs[0].axes] == ["Fx (N, tool frame)", "Fy (N, tool frame)", "Fz (N, tool frame)"]
    close(figs[0])
