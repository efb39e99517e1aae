"""Bad input to the navigation commands, as a hostile user would give it: NRRD plans for
``navigate replay`` / ``navigate serve``, box plans, the pipeline's ``--plan`` and its manifest's
``[navigation]``. Each case: its exit code, one line naming the file (or option) and the
problem, no traceback, nothing written, the inputs untouched."""

from __future__ import annotations

import gzip
import hashlib
import tracemalloc
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import FormatError
from lmaps.formats.plan_nrrd import read_nrrd_plan
from tests.navigation.test_replay import _recording
from tests.workflow.test_pipeline_navigation import _no_truth_copy

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()
SIZES = (24, 24, 36)  # 0.5 mm voxels: x, y -6..6 mm, z -1..17 mm around the recording's descent
RAW = np.where(-0.75 + 0.5 * np.indices(SIZES)[2] >= 3, 1, np.where(-0.75 + 0.5 * np.indices(SIZES)[2] >= 1, 2, 0))
RAW = RAW.astype(np.uint8).tobytes(order="F")
SEGMENTS = (
    "Segment0_Name:=Bone",
    "Segment0_LabelValue:=1",
    "Segment0_Layer:=0",
    "Segment1_Name:=Dura",
    "Segment1_LabelValue:=2",
    "Segment1_Layer:=0",
)


def nrrd_bytes(
    *fields: str,
    drop: tuple[str, ...] = (),
    payload: bytes = RAW,
    sizes: str = "24 24 36",
    encoding: str = "raw",
    kind: str = "uint8",
    directions: str = "(0.5,0,0) (0,0.5,0) (0,0,0.5)",
    segments: tuple[str, ...] = SEGMENTS,
) -> bytes:
    """A hand-written NRRD header (fields replaced by name, ``drop`` removed) and its payload."""
    base = {
        "type": f"type: {kind}",
        "dimension": f"dimension: {len(sizes.split())}",
        "space": "space: left-posterior-superior",
        "sizes": f"sizes: {sizes}",
        "space directions": f"space directions: {directions}",
        "space origin": "space origin: (-5.75,-5.75,-0.75)",
        "encoding": f"encoding: {encoding}",
    }
    lines = dict(base)
    for line in (*segments, *fields):
        key = line.split(":=" if ":=" in line else ":", 1)[0].strip()
        lines[key] = line
    for key in drop:
        lines.pop(key, None)
    return ("NRRD0004\n" + "\n".join(lines.values()) + "\n\n").encode("utf-8") + payload


def _bomb(mb: int) -> bytes:
    """A gzip payload inflating to ``mb`` MB of zeros (about a thousandth of that on disk)."""
    c = zlib.compressobj(9, zlib.DEFLATED, zlib.MAX_WBITS | 16)
    chunk = bytes(1 << 20)
    return b"".join([*(c.compress(chunk) for _ in range(mb)), c.flush()])


def _write(data: bytes) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        (tmp / "plan.seg.nrrd").write_bytes(data)
        return tmp / "plan.seg.nrrd"

    return make


def _detached(name: str, make_target: Callable[[Path], object] | None = None) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        if make_target is not None:
            make_target(tmp)
        (tmp / "plan.seg.nrrd").write_bytes(nrrd_bytes(f"data file: {name}", payload=b""))
        return tmp / "plan.seg.nrrd"

    return make


def _folder(tmp: Path) -> Path:
    (tmp / "x.nrrd").mkdir()
    return tmp / "x.nrrd"


_ROT = "(0.469846,0.171010,0) (-0.171010,0.469846,0) (0,0,0.5)"  # 20 degrees about z

# (id, make the plan in tmp, exit code, words the line holds)
NRRD_CASES: list[tuple[str, Callable[[Path], Path], int, str]] = [
    ("space-missing", _write(nrrd_bytes(drop=("space",))), 3, "space None"),
    ("space-scanner", _write(nrrd_bytes("space: scanner-xyz")), 3, "space 'scanner-xyz'"),
    ("space-with-time", _write(nrrd_bytes("space: left-posterior-superior-time")), 3, "RAS mm"),
    ("directions-nan", _write(nrrd_bytes(directions="(nan,0,0) (0,0.5,0) (0,0,0.5)")), 3, "finite"),
    ("directions-inf", _write(nrrd_bytes(directions="(inf,0,0) (0,0.5,0) (0,0,0.5)")), 3, "finite"),
    ("directions-zero-axis", _write(nrrd_bytes(directions="(0.5,0,0) (0,0.5,0) (0,0,0)")), 3, "not cubes"),
    ("directions-all-zero", _write(nrrd_bytes(directions="(0,0,0) (0,0,0) (0,0,0)")), 3, "not cubes"),
    ("directions-rotated", _write(nrrd_bytes(directions=_ROT)), 3, "not cubes"),
    ("directions-permuted", _write(nrrd_bytes(directions="(0,0.5,0) (0.5,0,0) (0,0,0.5)")), 3, "not cubes"),
    ("voxels-not-cubic", _write(nrrd_bytes(directions="(0.5,0,0) (0,0.5,0) (0,0,0.6)")), 3, "not cubes"),
    ("directions-missing", _write(nrrd_bytes(drop=("space directions",))), 3, "space directions"),
    ("origin-missing", _write(nrrd_bytes(drop=("space origin",))), 3, "space origin"),
    ("origin-nan", _write(nrrd_bytes("space origin: (nan,0,0)")), 3, "finite"),
    (
        "two-d",
        _write(nrrd_bytes(sizes="24 24", directions="(0.5,0,0) (0,0.5,0)", payload=RAW[: 24 * 24])),
        3,
        "2 axes",
    ),
    (
        "four-d",
        _write(nrrd_bytes(sizes="2 24 24 36", directions="none (0.5,0,0) (0,0.5,0) (0,0,0.5)", payload=RAW * 2)),
        3,
        "4 axes",
    ),
    (
        "float-fractional-labels",
        _write(
            nrrd_bytes(
                "endian: little", kind="float", payload=(np.frombuffer(RAW, np.uint8) + 0.5).astype("<f4").tobytes()
            )
        ),
        3,
        "must be integers",
    ),
    (
        "int16-negative-label",
        _write(
            nrrd_bytes(
                "endian: little", kind="int16", payload=(np.frombuffer(RAW, np.uint8).astype("<i2") - 1).tobytes()
            )
        ),
        3,
        "label value -1",
    ),
    ("zero-size-axis", _write(nrrd_bytes(sizes="0 24 36", payload=b"")), 3, "at least one voxel"),
    ("negative-size", _write(nrrd_bytes(sizes="-24 24 36")), 3, "at least one voxel"),
    ("sizes-not-numbers", _write(nrrd_bytes(sizes="a b c")), 3, "not a readable NRRD"),
    ("huge-sizes-little-data-raw", _write(nrrd_bytes(sizes="100000 100000 100000")), 3, "MB for power control"),
    (
        "huge-sizes-little-data-gzip",
        _write(nrrd_bytes(sizes="100000 100000 100000", encoding="gzip", payload=gzip.compress(RAW))),
        3,
        "MB for power control",
    ),
    ("sizes-overflow-int64", _write(nrrd_bytes(sizes="4294967296 4294967296 4294967296", payload=b"")), 3, "MB"),
    ("truncated-raw", _write(nrrd_bytes(payload=RAW[:1000])), 3, "not a readable NRRD"),
    # the data complete but the stream's end (CRC, length) cut off: pynrrd alone accepted it
    ("gzip-truncated-after-data", _write(nrrd_bytes(encoding="gzip", payload=gzip.compress(RAW)[:-8])), 3, "truncated"),
    ("gzip-truncated", _write(nrrd_bytes(encoding="gzip", payload=gzip.compress(RAW)[:40])), 3, "truncated"),
    (
        "gzip-corrupted",
        _write(nrrd_bytes(encoding="gzip", payload=gzip.compress(RAW)[:-8] + bytes(8))),
        3,
        "not a readable NRRD",
    ),
    ("gzip-not-gzip", _write(nrrd_bytes(encoding="gzip", payload=b"not gzip at all")), 3, "not a readable NRRD"),
    ("gzip-bomb", _write(nrrd_bytes(encoding="gzip", payload=_bomb(64))), 3, "inflates to more than"),
    ("encoding-unknown", _write(nrrd_bytes(encoding="lzma")), 3, "Unsupported encoding"),
    ("data-file-missing", _detached("nothere.raw"), 3, "not a regular file"),
    ("data-file-dev-zero", _detached("/dev/zero"), 3, "not a regular file"),
    ("data-file-folder", _detached("dir.raw", lambda t: (t / "dir.raw").mkdir()), 3, "not a regular file"),
    ("data-file-traversal-passwd", _detached("../../../../../../../../etc/passwd"), 3, "not a readable NRRD"),
    ("segment0-value-missing", _write(nrrd_bytes(drop=("Segment0_LabelValue",))), 3, "no segment names"),
    ("segment1-value-missing", _write(nrrd_bytes(drop=("Segment1_LabelValue",))), 3, "label value 2 has no segment"),
    ("segment-value-not-int", _write(nrrd_bytes("Segment1_LabelValue:=2.0")), 3, "not an integer"),
    ("segment-value-300", _write(nrrd_bytes("Segment1_LabelValue:=300")), 3, "not in 0..255"),
    ("segment-value-0-bone", _write(nrrd_bytes("Segment0_LabelValue:=0")), 3, "background"),
    ("segments-same-name", _write(nrrd_bytes("Segment1_Name:=Bone")), 3, "same name"),
    ("segments-same-name-case", _write(nrrd_bytes("Segment1_Name:=BONE")), 3, "same name"),
    ("segments-same-value", _write(nrrd_bytes("Segment1_LabelValue:=1")), 3, "share label value 1"),
    ("segment-named-unknown", _write(nrrd_bytes("Segment1_Name:=unknown")), 3, "named unknown"),
    ("segment-layer-1", _write(nrrd_bytes("Segment1_Layer:=1")), 3, "overlapping"),
    (
        "data-value-no-segment",
        _write(nrrd_bytes(payload=RAW.replace(b"\x02", b"\x05"))),
        3,
        "label value 5 has no segment",
    ),
    ("plain-nrrd-no-labels", _write(nrrd_bytes(segments=())), 3, "no lmaps_labels"),
    ("lmaps-labels-duplicate", _write(nrrd_bytes("lmaps_labels:=unknown|bone|bone", segments=())), 3, "same name"),
    ("working-label-absent", _write(nrrd_bytes("Segment0_Name:=Skull")), 2, "working volume"),
    ("empty-file", _write(b""), 3, "empty"),
    ("not-nrrd-text", _write(b"hello world\n"), 3, "magic"),
    ("not-nrrd-binary", _write(b"\x89PNG\r\n\x1a\n" + bytes(100)), 3, "magic"),
    ("nrrd-version-9", _write(b"NRRD0009\ntype: uint8\n"), 3, "version"),
    ("folder-named-x-nrrd", _folder, 3, "x.nrrd"),
]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return _recording(tmp_path_factory.mktemp("rec"))


def _digests(folder: Path) -> dict[str, str]:
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_line(output: str, *words: str) -> str:
    lines = output.strip().splitlines()
    assert len(lines) == 1, output
    assert "Traceback" not in output
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def _replay(recording: tuple[Path, Path], plan: str, out: Path, *extra: str) -> tuple[int, str]:
    s, c = recording
    argv = ["navigate", "replay", str(s), "--classes", str(c), "--plan", plan, "--tip-offset", "0,0,0"]
    r = runner.invoke(app, [*argv, "-o", str(out), "--quiet", *extra])
    return r.exit_code, r.output


def test_the_hand_written_plan_itself_is_good(recording: tuple[Path, Path], tmp_path: Path) -> None:
    """The cases below spoil one thing each of this plan, which replays."""
    for encoding, payload in (("raw", RAW), ("gzip", gzip.compress(RAW))):
        plan = _write(nrrd_bytes(encoding=encoding, payload=payload))(tmp_path)
        code, output = _replay(recording, str(plan), tmp_path / "d.h5", "--plan-in-base-frame")
        assert code == 0, output
        assert (tmp_path / "d.h5").is_file()
        (tmp_path / "d.h5").unlink()
    (tmp_path / "data.raw").write_bytes(RAW)  # a detached data file beside its header is fine
    plan = _detached("data.raw")(tmp_path)
    code, output = _replay(recording, str(plan), tmp_path / "d.h5", "--plan-in-base-frame")
    assert code == 0, output


@pytest.mark.parametrize(("make", "code", "words"), [c[1:] for c in NRRD_CASES], ids=[c[0] for c in NRRD_CASES])
def test_bad_nrrd_plans_for_replay(
    recording: tuple[Path, Path],
    tmp_path: Path,
    make: Callable[[Path], Path],
    code: int,
    words: str,
) -> None:
    plan = make(tmp_path)
    before = _digests(tmp_path)
    out = tmp_path / "d.h5"
    got, output = _replay(recording, str(plan), out, "--plan-in-base-frame")
    assert got == code, output
    _one_line(output, plan.name, words)
    assert not out.exists()
    assert _digests(tmp_path) == before


@pytest.mark.parametrize(
    "case",
    ["space-missing", "directions-rotated", "four-d", "gzip-bomb", "data-file-dev-zero", "segment-value-0-bone"],
)
def test_bad_nrrd_plans_for_serve_fail_before_listening(tmp_path: Path, case: str) -> None:
    _, make, code, words = next(c for c in NRRD_CASES if c[0] == case)
    plan = make(tmp_path)
    r = runner.invoke(app, ["navigate", "serve", "--plan", str(plan), "--port", "0", "--plan-in-base-frame"])
    assert r.exit_code == code, r.output
    _one_line(r.output, plan.name, words)


def test_a_gzip_bomb_is_refused_without_inflating_it(tmp_path: Path) -> None:
    plan = _write(nrrd_bytes(encoding="gzip", payload=_bomb(64)))(tmp_path)
    tracemalloc.start()
    try:
        with pytest.raises(FormatError, match="inflates to more than"):
            read_nrrd_plan(plan, in_base_frame=True)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20  # pynrrd alone inflated all 64 MB before comparing sizes


BOX_CASES = [
    ("five-numbers", "box:1,2,3,4,5", "six finite numbers"),
    ("seven-numbers", "box:-1,-1,0,1,1,14,5", "six finite numbers"),
    ("empty", "box:", "box:X0"),
    ("words", "box:a,b,c,d,e,f", "box:X0"),
    ("nan", "box:nan,0,0,1,1,1", "six finite numbers"),
    ("inf", "box:-inf,0,0,1,1,1", "six finite numbers"),
    ("inverted", "box:1,1,1,0,0,0", "the box is empty"),
    ("flat", "box:0,0,0,1,1,0", "the box is empty"),
    ("huge", "box:0,0,0,1e6,1e6,1e6", "MB for power control"),
    ("terabytes", "box:0,0,0,2000,2000,2000", "MB for power control"),
    ("overflowing", "box:-1e300,0,0,1e300,1,1", "MB for power control"),
]


@pytest.mark.parametrize(("spec", "words"), [c[1:] for c in BOX_CASES], ids=[c[0] for c in BOX_CASES])
def test_bad_box_plans_for_replay(recording: tuple[Path, Path], tmp_path: Path, spec: str, words: str) -> None:
    out = tmp_path / "d.h5"
    got, output = _replay(recording, spec, out)
    assert got == 2, output
    _one_line(output, "--plan", words)
    assert not out.exists()


def test_a_box_plan_with_an_unknown_risk_label_names_the_plan(recording: tuple[Path, Path], tmp_path: Path) -> None:
    got, output = _replay(recording, "box:-6,-6,-1,6,6,17", tmp_path / "d.h5", "--risk", "tumour")
    assert got == 2, output
    _one_line(output, "--plan 'box:", "'tumour'")


# the pipeline: cases that fail before the run starts (a copy of sample_data without truth)
BOX = "box:451,-9,82,469,9,94"
PIPELINE_PLAN_CASES = [
    ("box-five-numbers", "box:1,2,3,4,5", 2, "six finite numbers"),
    ("box-nan", "box:nan,0,0,1,1,1", 2, "six finite numbers"),
    ("box-inverted", "box:469,9,94,451,-9,82", 2, "the box is empty"),
    ("box-huge", "box:0,0,0,1e6,1e6,1e6", 2, "MB for power control"),
    ("box-overflowing", "box:-1e300,0,0,1e300,1,1", 2, "MB for power control"),
    ("folder", "{study}/milling-raster", 3, "is a folder"),
    ("missing", "{study}/nothere.seg.nrrd", 3, "does not exist"),
]
MANIFEST_CASES = [
    ("not-a-table", "navigation = 3", 2, "must be a table"),
    ("array-of-tables", f'[[navigation]]\nplan = "{BOX}"', 2, "must be a table"),
    ("no-plan", "[navigation]\nsafety = 1.0", 2, "needs a plan"),
    ("plan-number", "[navigation]\nplan = 5", 2, "navigation.plan"),
    ("plan-empty", '[navigation]\nplan = ""', 2, "navigation.plan"),
    ("plan-folder", '[navigation]\nplan = "milling-raster"', 3, "is a folder"),
    ("plan-missing", '[navigation]\nplan = "nope.seg.nrrd"', 3, "does not exist"),
    ("plan-passwd", '[navigation]\nplan = "../../../../../../../../etc/passwd"', 3, "passwd"),
    ("unknown-key", f'[navigation]\nplan = "{BOX}"\nsafty = 1.0', 2, "unknown key 'safty'"),
    ("safety-string", f'[navigation]\nplan = "{BOX}"\nsafety = "2"', 2, "navigation.safety"),
    ("safety-bool", f'[navigation]\nplan = "{BOX}"\nsafety = true', 2, "navigation.safety"),
    ("safety-negative", f'[navigation]\nplan = "{BOX}"\nsafety = -1.0', 2, "navigation.safety"),
    ("safety-nan", f'[navigation]\nplan = "{BOX}"\nsafety = nan', 2, "navigation.safety"),
    ("safety-inf", f'[navigation]\nplan = "{BOX}"\nsafety = inf', 2, "navigation.safety"),
    ("warning-below-safety", f'[navigation]\nplan = "{BOX}"\nsafety = 2.0\nwarning = 1.0', 2, "navigation.warning"),
    ("latency-huge", f'[navigation]\nplan = "{BOX}"\nlatency_ms = 1e12', 2, "navigation.latency_ms"),
    ("latency-1e308", f'[navigation]\nplan = "{BOX}"\nlatency_ms = 1e308', 2, "navigation.latency_ms"),
    ("risk-string", f'[navigation]\nplan = "{BOX}"\nrisk = "dura"', 2, "navigation.risk"),
    ("risk-empty", f'[navigation]\nplan = "{BOX}"\nrisk = []', 2, "navigation.risk"),
    ("risk-number", f'[navigation]\nplan = "{BOX}"\nrisk = [1]', 2, "navigation.risk"),
    ("working-string", f'[navigation]\nplan = "{BOX}"\nworking = "bone"', 2, "navigation.working"),
    ("outside-off-string", f'[navigation]\nplan = "{BOX}"\noutside_off = "yes"', 2, "navigation.outside_off"),
    ("in-base-frame-number", f'[navigation]\nplan = "{BOX}"\nplan_in_base_frame = 1', 2, "plan_in_base_frame"),
    ("box-huge", '[navigation]\nplan = "box:0,0,0,1e5,1e5,1e5"', 2, "MB for power control"),
    ("nrrd-bomb", '[navigation]\nplan = "bomb.seg.nrrd"\nplan_in_base_frame = true', 3, "inflates to more than"),
    ("nrrd-not-base-frame", '[navigation]\nplan = "good.seg.nrrd"', 2, "good.seg.nrrd: this NRRD does not say"),
]


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = _no_truth_copy(tmp_path_factory.mktemp("study") / "study")
    r = runner.invoke(app, ["pipeline", "--init", str(folder)])
    assert r.exit_code == 0, r.output
    (folder / "bomb.seg.nrrd").write_bytes(nrrd_bytes(encoding="gzip", payload=_bomb(64)))
    (folder / "good.seg.nrrd").write_bytes(nrrd_bytes())
    return folder


def _pipeline(study: Path, out: Path, *extra: str) -> tuple[int, str]:
    before = _digests(study)
    r = runner.invoke(app, ["pipeline", str(study), "-o", str(out), "--quiet", *extra])
    assert _digests(study) == before
    assert not out.exists()
    return r.exit_code, r.output


@pytest.mark.parametrize(
    ("plan", "code", "words"), [c[1:] for c in PIPELINE_PLAN_CASES], ids=[c[0] for c in PIPELINE_PLAN_CASES]
)
def test_bad_pipeline_plans_fail_before_the_run(study: Path, tmp_path: Path, plan: str, code: int, words: str) -> None:
    got, output = _pipeline(study, tmp_path / "out", "--plan", plan.format(study=study))
    assert got == code, output
    _one_line(output, "--plan", words)


@pytest.mark.parametrize(
    ("table", "code", "words"), [c[1:] for c in MANIFEST_CASES], ids=[c[0] for c in MANIFEST_CASES]
)
def test_bad_navigation_tables_fail_before_the_run(
    study: Path, tmp_path: Path, table: str, code: int, words: str
) -> None:
    manifest = study / "lmaps.toml"
    draft = manifest.read_text()
    try:
        manifest.write_text(f"{table}\n\n{draft}")
        got, output = _pipeline(study, tmp_path / "out")
    finally:
        manifest.write_text(draft)
    assert got == code, output
    _one_line(output, words)
    # the manifest, or the plan file it names (a box's line names the plan, not the manifest)
    assert any(w in output for w in ("lmaps.toml", ".seg.nrrd", "--plan 'box:", "/etc/passwd"))
