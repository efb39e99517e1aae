"""The pipeline's manifest: every role, inference without one, the --init draft, and one-line
refusals naming the file and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from lmaps.errors import FormatError, InputError
from lmaps.workflow.manifest import discover, load_manifest
from lmaps.workflow.manifest_draft import InitOptions, draft_manifest, init_manifest


def _folder(tmp_path: Path) -> Path:
    for name, files in {
        "pivot-1": ["rec.mcap"],
        "stiffness-test": ["rec.mcap"],
        "cut-a": ["robot.csv", "audio.wav"],
        "cut-b": ["rec.mcap", "audio.flac"],
        "notes": ["readme.md"],
    }.items():
        (tmp_path / name).mkdir()
        for f in files:
            (tmp_path / name / f).write_text("t,x\n")
    (tmp_path / "cut-a" / "labels.csv").write_text("t_start,t_end,label\n0,1,bone\n")
    return tmp_path


def test_inference_uses_whole_words_and_every_file(tmp_path: Path) -> None:
    m = discover(_folder(tmp_path))
    roles = {r.name: r.role for r in m.recordings}
    # 'stiffness' is a compliance run (the old substring rule made it a milling session).
    assert roles == {"pivot-1": "pivot", "stiffness-test": "compliance", "cut-a": "milling", "cut-b": "milling"}
    cut_a = next(r for r in m.recordings if r.name == "cut-a")
    assert [p.name for p in cut_a.inputs] == ["audio.wav", "robot.csv"]  # all files; the intervals are labels
    assert cut_a.labels is not None and cut_a.labels.name == "labels.csv"
    assert m.path is None and m.main.name == "cut-a"


def test_init_writes_a_draft_that_loads_as_the_same_manifest(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    made = init_manifest(InitOptions(folder))
    assert made.manifest == folder / "lmaps.toml" and made.recordings == 4
    text = made.manifest.read_text()
    assert "guess" in text and "from a word of the folder name" in text
    m = load_manifest(made.manifest)
    inferred = discover(folder.parent / folder.name, None)  # now reads the manifest
    assert inferred.path == made.manifest
    assert [(r.name, r.role, r.inputs, r.labels) for r in m.recordings] == [
        (r.name, r.role, r.inputs, r.labels) for r in inferred.recordings
    ]
    with pytest.raises(FormatError, match="exists"):
        init_manifest(InitOptions(folder))
    assert draft_manifest(m).count("[[recording]]") == 4


def _write(tmp_path: Path, body: str) -> Path:
    (tmp_path / "a.mcap").write_bytes(b"")
    (tmp_path / "b.mcap").write_bytes(b"")
    p = tmp_path / "lmaps.toml"
    p.write_text(body)
    return p


EVERY_ROLE = """
[pipeline]
blueprint = [0.0, 0.0, 180.0]
voxel = 0.25
opt = "1"
[classes]
cortical = "bone"
[[recording]]
name = "p"
role = "pivot"
inputs = ["a.mcap"]
[[recording]]
name = "c"
role = "compliance"
inputs = ["a.mcap"]
[[recording]]
name = "t"
role = "training"
inputs = ["b.mcap"]
label_topic = "/contact_state"
[[recording]]
name = "m"
role = "milling"
inputs = ["a.mcap", "b.mcap"]
main = true
[recording.ingest]
sort_time = true
"""


def test_a_manifest_with_every_role(tmp_path: Path) -> None:
    m = load_manifest(_write(tmp_path, EVERY_ROLE))
    assert [r.role for r in m.recordings] == ["pivot", "compliance", "training", "milling"]
    assert m.blueprint == (0.0, 0.0, 180.0) and m.voxel == 0.25 and m.opt == "1"
    assert m.class_map == (("cortical", "bone"),)
    assert m.main.name == "m" and m.main.inputs == (tmp_path / "a.mcap", tmp_path / "b.mcap")
    assert dict(m.main.ingest) == {"sort_time": True}
    assert m.recordings[2].label_topic == "/contact_state"
    assert m.smooth is None
    m = load_manifest(_write(tmp_path, EVERY_ROLE.replace('opt = "1"', 'opt = "1"\nsmooth = "forward"', 1)))
    assert m.smooth == "forward"
    assert m.removal_law is None
    (tmp_path / "laws").mkdir()
    (tmp_path / "laws" / "bone.h5").write_bytes(b"")
    m = load_manifest(_write(tmp_path, EVERY_ROLE + '\n[models]\nremoval = "laws/bone.h5"\n'))
    assert m.removal_law == tmp_path / "laws" / "bone.h5"  # relative to the manifest's folder


@pytest.mark.parametrize(
    ("change", "error", "message"),
    [
        (('"a.mcap", "b.mcap"]', '"a.mcap", "missing.mcap"]'), FormatError, r"recording\[3\] 'm'.*missing"),
        (('role = "training"', 'role = "drilling"'), InputError, r"recording\[2\] 't': unknown role 'drilling'"),
        (('role = "compliance"', 'role = "pivot"'), InputError, r"recording\[1\] 'c': a second pivot recording"),
        (("blueprint = [0.0, 0.0, 180.0]", "blueprint = [0.0, 180.0]"), InputError, "pipeline.blueprint"),
        (("opt = \"1\"", "opt = \"3\""), InputError, "pipeline.opt"),
        (("opt = \"1\"", "opt = \"1\"\nsmooth = \"sticky\""), InputError, "pipeline.smooth must be one of"),
        (("sort_time = true", "no_such_option = 1"), InputError, r"recording\[3\] 'm': ingest: unknown key 'no_such"),
        (("[classes]", "[clases]"), InputError, "unknown key 'clases'"),
        (('name = "t"', 'name = "p"'), InputError, "two recordings are named 'p'"),
        (('name = "t"', 'name = "../t"'), InputError, "plain file name"),
        (("voxel = 0.25", "voxel = -1"), InputError, "pipeline.voxel"),
        (("opt = \"1\"", "opt = [1"), InputError, "not valid TOML"),
    ],
)
def test_manifest_errors_name_the_file_and_the_key(
    tmp_path: Path, change: tuple[str, str], error: type[Exception], message: str
) -> None:
    assert change[0] in EVERY_ROLE
    path = _write(tmp_path, EVERY_ROLE.replace(change[0], change[1], 1))
    with pytest.raises(error, match=message) as info:
        load_manifest(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_no_milling_recording_is_refused(tmp_path: Path) -> None:
    body = EVERY_ROLE.split("[[recording]]\nname = \"m\"")[0]
    with pytest.raises(InputError, match="no recording has role 'milling'"):
        load_manifest(_write(tmp_path, body))


def test_a_class_map_to_a_label_the_map_does_not_have_is_refused(tmp_path: Path) -> None:
    path = _write(tmp_path, EVERY_ROLE.replace('cortical = "bone"', 'cortical = "granite"'))
    with pytest.raises(InputError, match=r"classes.cortical = 'granite' is not a map label"):
        load_manifest(path)
