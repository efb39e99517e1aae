"""The plot steps (map plot, session plot) called from Python, their refusals, and their
command lines through the CLI giving the same result."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from lmaps.cli.plot_cmd import register
from lmaps.errors import FormatError, InputError
from lmaps.formats.labels_file import write_intervals_csv
from lmaps.formats.map_file import write_map
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.formats.timeline_file import write_timeline
from lmaps.mapping.grid import Grid
from lmaps.mapping.voxel_map import VoxelMap
from lmaps.sensing.timeline import Intervals, Timeline
from lmaps.types import AudioLog, ForceLog, LabelLog
from lmaps.workflow.map_time import MapTime
from lmaps.workflow.plots import (
    MapPlotOptions,
    SessionPlotOptions,
    SliceAt,
    map_plot,
    session_plot,
)

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
T0 = 1_700_000_000_000_000_000


def cli_app() -> typer.Typer:
    """The two commands registered as cli/main.py registers them (on a fresh app)."""
    app = typer.Typer()

    @app.callback()
    def main() -> None: ...

    map_app = typer.Typer()
    register(app, map_app)
    register(app, map_app)  # registering twice adds nothing
    app.add_typer(map_app, name="map")
    return app


def via_cli(argv: tuple[str, ...]) -> dict[str, object]:
    assert argv[0] == "lmaps"
    r = CliRunner().invoke(cli_app(), [*argv[1:], "--json"])
    assert r.exit_code == 0, r.output
    out: dict[str, object] = json.loads(r.stdout)
    if argv[1:3] == ("session", "plot"):  # a long-recording command: it reports its memory
        peak = out.pop("peak_rss_mb")
        assert isinstance(peak, float) and peak > 0
    return out


def is_png(path: Path) -> bool:
    head = path.read_bytes()[:24]
    return head[:8] == PNG_MAGIC and int.from_bytes(head[16:20], "big") > 100


@pytest.fixture
def a_map(tmp_path: Path) -> Path:
    """Bone entries at t = 0..1 s then dura at t = 2 s on a base-frame grid (1 mm voxels)."""
    m = VoxelMap(Grid((450.0, -10.0, 80.0), 1.0, (14, 12, 10)))
    m.insert(2, 0.0, (456.0, -4.0, 85.0), (1, 0, 0))
    m.insert(2, 1.0, (457.0, -4.0, 85.0), (1, 0, 0))
    m.insert(3, 2.0, (458.0, -4.0, 84.0), (1, 0, 0))
    path = tmp_path / "m.h5"
    write_map(path, m, Provenance.capture({}, command_line="lmaps build ..."))
    return path


def test_map_plot_default_slices_through_the_known_voxels(a_map: Path, tmp_path: Path) -> None:
    o = MapPlotOptions(map=a_map, output=tmp_path / "f.png")
    r = map_plot(o)
    assert is_png(r.output)
    assert len(r.slices) == 3 and [s[0] for s in r.slices] == ["x", "y", "z"]
    assert r.labels[0] == "unknown" and {"bone", "dura"} <= set(r.labels)
    assert list(r.labels) == sorted(r.labels, key=("unknown", "empty", "bone", "dura").index)  # table order
    assert o.command_line() == f"lmaps map plot {a_map} -o {tmp_path / 'f.png'}"
    assert via_cli(o.to_argv()) == r.to_json()


def test_map_plot_slices_at_base_frame_mm_and_as_of_a_time(a_map: Path, tmp_path: Path) -> None:
    o = MapPlotOptions(map=a_map, output=tmp_path / "f.png", view="as_of", time=1.5,
                       slices=(SliceAt("z", 85.2), SliceAt("x", 457.0)))
    r = map_plot(o)
    assert r.slices == ("z = 85.5 mm", "x = 457.5 mm")  # the voxel layers' centres
    assert "dura" not in r.labels  # dura came at t = 2 s
    assert r.time_s == 1.5
    assert o.to_argv()[4:] == ("-o", str(tmp_path / "f.png"), "--view", "as_of", "--time", "1.5",
                               "--slice", "z=85.2", "--slice", "x=457.0")
    assert via_cli(o.to_argv()) == r.to_json()


def test_map_plot_3d(a_map: Path, tmp_path: Path) -> None:
    o = MapPlotOptions(map=a_map, output=tmp_path / "f.png", view="ptm", three_d=True)
    r = map_plot(o)
    assert is_png(r.output) and r.three_d and r.slices == ()
    assert {"bone", "dura"} <= set(r.labels) and "unknown" not in r.labels  # unknown is not drawn in 3-D
    assert "--3d" in o.to_argv()
    assert via_cli(o.to_argv()) == r.to_json()


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"view": "at"}, InputError, "--view at needs --time T"),
        ({"view": "tfm", "time": 1.0}, InputError, "--time applies to --view at or as_of only"),
        ({"three_d": True, "slices": (SliceAt("z", 85.0),)}, InputError, "leave out --slice"),
        ({"output": Path("f.jpg")}, InputError, r"name it \.png"),
        ({"slices": (SliceAt("z", 95.0),)}, InputError, r"outside the map's grid, which spans z 80 \.\. 90 mm"),
        ({"view": "as_of", "time": 50.0}, InputError, r"outside the map's history, which spans 0 \.\. 2 s"),
        ({"view": "at", "time": MapTime(absolute_ns=T0)}, InputError, "records no time origin|outside"),
        ({"view": "sideways"}, InputError, "unknown projection"),
    ],
)
def test_map_plot_refuses(a_map: Path, tmp_path: Path, kwargs: dict[str, object], error: type[Exception],
                          message: str) -> None:
    opts: dict[str, object] = {"map": a_map, "output": tmp_path / "f.png", **kwargs}
    if "output" in kwargs:
        opts["output"] = tmp_path / str(kwargs["output"])
    with pytest.raises(error, match=message):
        map_plot(MapPlotOptions(**opts))  # type: ignore[arg-type]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.h5"]  # nothing written


def test_map_plot_refuses_to_overwrite_its_input(a_map: Path) -> None:
    with pytest.raises(InputError, match=r"name it \.png"):
        map_plot(MapPlotOptions(map=a_map, output=a_map))
    png = a_map.with_suffix(".png")
    png.write_bytes(b"x")
    with pytest.raises(FormatError, match="overwrite an input"):
        map_plot(MapPlotOptions(map=png, output=png))


@pytest.mark.parametrize("text", ["z85", "w=3", "z=abc", "z=nan", ""])
def test_slice_parse_refuses_malformed_planes(text: str) -> None:
    with pytest.raises(InputError, match="write AXIS=MM"):
        SliceAt.parse(text)


def test_slice_parse_reads_axis_and_mm() -> None:
    assert SliceAt.parse(" Z=85.25") == SliceAt("z", 85.25)
    assert str(SliceAt("y", -3.0)) == "y=-3.0"


def test_cli_map_plot_refusal_is_one_line(a_map: Path, tmp_path: Path) -> None:
    r = CliRunner().invoke(cli_app(), ["map", "plot", str(a_map), "-o", str(tmp_path / "f.png"), "--slice", "q=1"])
    assert r.exit_code != 0 and isinstance(r.exception, InputError)


# ---------------------------------------------------------------------------- session plot


@pytest.fixture
def a_session(tmp_path: Path) -> tuple[Path, Path, Path]:
    t = T0 + np.arange(0, 2_000_000_000, 10_000_000, dtype=np.int64)
    f = np.zeros((t.size, 3))
    f[100:, 2] = 4.0
    rate = 8000
    audio = AudioLog((0.1 * np.sin(np.arange(2 * rate))).astype(np.float32), rate, T0)
    labels = LabelLog(np.array([T0, T0 + 1_000_000_000]), np.array([0, 1], np.int16), ("air", "bone"))
    s = tmp_path / "session.h5"
    write_session(s, Session(force=ForceLog(t, f, f * 0.01), audio=audio, labels=labels), Provenance("test"))
    tl = Timeline(t[::20], np.where(np.arange(10) < 5, 1, 2).astype(np.int16), np.zeros(10, np.float32),
                  ("unknown", "empty", "bone"))
    c = tmp_path / "classes.h5"
    write_timeline(c, tl, "fused", Provenance("test"))
    truth = tmp_path / "truth.csv"
    write_intervals_csv(truth, Intervals(np.array([T0, T0 + 900_000_000]), np.array([T0 + 900_000_000, t[-1]]),
                                         np.array([0, 1], np.int16), ("air", "dura")))
    return s, c, truth


def test_session_plot_draws_the_panels_and_timelines(a_session: tuple[Path, Path, Path], tmp_path: Path) -> None:
    s, c, truth = a_session
    o = SessionPlotOptions(session=s, output=tmp_path / "s.png", classes=(c,), truth=truth)
    r = session_plot(o)
    assert is_png(r.output)
    assert r.panels == ("|F| (N)", "|torque| (N·m)", "audio level\n(dB re full scale)", "timelines")
    assert r.timelines == ("session labels", "fused classes", "truth: contact")
    assert r.labels == ("air", "bone", "empty", "dura")
    assert r.t0_ns == T0 and r.duration_s == pytest.approx(2.0)
    assert o.command_line() == f"lmaps session plot {s} -o {tmp_path / 's.png'} --classes {c} --truth {truth}"
    assert via_cli(o.to_argv()) == r.to_json()


def test_session_plot_without_timelines(a_session: tuple[Path, Path, Path], tmp_path: Path) -> None:
    s = tmp_path / "force-only.h5"
    t = T0 + np.arange(0, 100, dtype=np.int64) * 10_000_000
    write_session(s, Session(force=ForceLog(t, np.ones((100, 3)), np.zeros((100, 3)))), Provenance("test"))
    r = session_plot(SessionPlotOptions(session=s, output=tmp_path / "s.png"))
    assert r.panels == ("|F| (N)", "|torque| (N·m)") and r.timelines == () and r.labels == ()


def test_session_plot_refuses(a_session: tuple[Path, Path, Path], tmp_path: Path) -> None:
    s, _, _ = a_session
    with pytest.raises(InputError, match=r"name it \.png"):
        session_plot(SessionPlotOptions(session=s, output=tmp_path / "s.pdf"))
    empty = tmp_path / "empty.h5"
    write_session(empty, Session(), Provenance("test"))
    with pytest.raises(InputError, match="no samples to plot"):
        session_plot(SessionPlotOptions(session=empty, output=tmp_path / "e.png"))
    png = tmp_path / "in.png"
    png.write_bytes(b"x")
    with pytest.raises(FormatError, match="overwrite an input"):
        session_plot(SessionPlotOptions(session=s, output=png, classes=(png,)))
