"""`lmaps classify` refuses bad options and inputs in one line with the documented codes."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.formats.labels_file import write_intervals_csv
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.sensing.timeline import Intervals

from .signals import AUDIO_CLASSES, FORCE_CLASSES, audio_signal, force_signal, segments

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("refusals")
    for i in range(2):
        f = segments(FORCE_CLASSES, 8, 0.5, i)
        a = segments(AUDIO_CLASSES, 4, 0.25, 10 + i)
        write_session(d / f"s{i}.h5", Session(force=force_signal(f, i), audio=audio_signal(a, i)),
                      Provenance("test"))
        write_intervals_csv(d / f"f{i}.csv", f)
        write_intervals_csv(d / f"a{i}.csv", a)
        with h5py.File(d / f"truth{i}.h5", "w") as h:
            contact = Intervals(f.t_start_ns, f.t_end_ns,
                                np.asarray([0, 0, 1, 2], np.int16)[f.codes], ("air", "bone", "dura"))
            for ch, iv in (("audio_state", a), ("force_state", f), ("contact", contact)):
                g = h.create_group(f"intervals/{ch}")
                g["t_start_ns"], g["t_end_ns"], g["label"] = iv.t_start_ns, iv.t_end_ns, iv.codes
                g.attrs["names"] = json.dumps(list(iv.names))
    s0 = str(d / "s0.h5")
    for sensor, lab in (("force", "f0.csv"), ("audio", "a0.csv")):
        _ok(["classify", sensor, "train", s0, "--labels", str(d / lab), "-o", str(d / f"{sensor}_m.h5")])
        _ok(["classify", sensor, "apply", str(d / f"{sensor}_m.h5"), s0, "-o", str(d / f"{sensor}_tl.h5")])
    _ok(["classify", "fuse", str(d / "force_tl.h5"), str(d / "audio_tl.h5"), "-o", str(d / "fused.h5")])
    return d


def _ok(args: list[str]) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.stdout


def _fails(args: list[str], code: int, *needles: str) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == code, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    for n in needles:
        assert n in res.output, res.output
    return res.output


def test_audio_train_negative_seed_is_a_usage_error(data: Path) -> None:
    out = data / "neg.h5"
    _fails(["classify", "audio", "train", str(data / "s0.h5"), "--labels", str(data / "a0.csv"),
            "-o", str(out), "--seed", "-1"], 2, "--seed")
    assert not out.exists()


def test_fuse_library_refuses_non_finite_offsets_and_holds() -> None:
    import numpy as np

    from lmaps.errors import InputError
    from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, fuse
    from lmaps.sensing.timeline import Timeline

    ft = Timeline(np.array([0, 10], np.int64), np.array([1, 2], np.int16),
                  np.ones(2, np.float32), ("unknown", "air", "bone"))
    at = Timeline(np.array([5], np.int64), np.array([1], np.int16), np.ones(1, np.float32),
                  ("unknown", "milling"))
    maps = [FORCE_TO_MAP, AUDIO_TO_MAP]
    for bad in (float("nan"), float("inf"), -float("inf"), 1e300):
        with pytest.raises(InputError, match="time offset of timeline 2"):
            fuse([ft, at], maps, offsets_s=[0.0, bad])
    for bad in (float("nan"), float("inf"), -1.0):
        with pytest.raises(InputError, match="hold"):
            fuse([ft, at], maps, hold_s=bad)
    with pytest.raises(InputError, match="offsets"):
        fuse([ft, at], maps, offsets_s=[0.0])
    assert len(fuse([ft, at], maps, offsets_s=[0.0, 0.001])) == 3


@pytest.mark.parametrize("flag", ["--audio-offset", "--force-offset"])
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_fuse_cli_refuses_non_finite_offsets(data: Path, value: str, flag: str) -> None:
    out = data / "bad_fused.h5"
    _fails(["classify", "fuse", str(data / "force_tl.h5"), str(data / "audio_tl.h5"),
            "-o", str(out), f"{flag}={value}"], 2, flag)
    assert not out.exists()


@pytest.mark.parametrize(("sensor", "value"), [("force", "nan"), ("force", "-3"), ("force", "1.5"),
                                               ("audio", "nan"), ("audio", "-3"),
                                               ("audio", "inf")])
def test_apply_refuses_bad_reject(data: Path, sensor: str, value: str) -> None:
    out = data / "bad_tl.h5"
    _fails(["classify", sensor, "apply", str(data / f"{sensor}_m.h5"), str(data / "s0.h5"),
            "-o", str(out), f"--reject={value}"], 2, "--reject must be a finite number")
    assert not out.exists()


def test_classifiers_refuse_bad_reject_thresholds() -> None:
    """A library-level check too, whatever the caller (eval, stream, scripts)."""
    from dataclasses import replace

    from lmaps.errors import InputError
    from lmaps.sensing.classifiers import AudioClassifier, ForceClassifier

    f = segments(FORCE_CLASSES, 4, 0.5, 0)
    force = ForceClassifier.train([force_signal(f, 0)], [f])[0]
    a = segments(AUDIO_CLASSES, 2, 0.25, 0)
    audio = AudioClassifier.train([audio_signal(a, 0)], [a])[0]
    for bad in (float("nan"), -0.1, 1.5):
        with pytest.raises(InputError, match="reject_below"):
            replace(force, reject_below=bad)
    with pytest.raises(InputError, match="reject_sigma"):
        replace(force, reject_sigma=float("inf"))
    for bad in (float("nan"), -3.0, float("inf")):
        with pytest.raises(InputError, match="reject_distance"):
            replace(audio, reject_distance=bad)
    assert replace(audio, reject_distance=2.0).reject_distance == 2.0


@pytest.fixture(scope="module")
def far_labels(data: Path) -> Path:
    """Intervals long after every recording: they cover no result."""
    import numpy as np

    from lmaps.sensing.timeline import Intervals

    iv = Intervals(np.array([10**15], np.int64), np.array([10**15 + 10**9], np.int64),
                   np.array([0], np.int16), ("air",))
    path = data / "far.csv"
    write_intervals_csv(path, iv)
    return path


@pytest.mark.parametrize("sensor", ["force", "audio"])
def test_eval_with_labels_covering_nothing_is_a_classifier_error(data: Path, far_labels: Path,
                                                                 sensor: str) -> None:
    _fails(["classify", sensor, "eval", str(data / f"{sensor}_m.h5"), str(data / "s0.h5"),
            "--labels", str(far_labels)], 5, "falls in a labelled interval", str(far_labels))


@pytest.mark.parametrize("timeline", ["force_tl.h5", "audio_tl.h5", "fused.h5"])
def test_score_with_labels_covering_nothing_is_a_classifier_error(data: Path, far_labels: Path,
                                                                  timeline: str) -> None:
    _fails(["classify", "score", str(data / timeline), "--labels", str(far_labels)], 5,
           f"no result of {data / timeline} falls in a labelled interval of {far_labels}")


@pytest.mark.parametrize("item", ["foo", "air", "=empty", "air="])
def test_score_refuses_a_map_item_without_name_and_label(data: Path, item: str) -> None:
    _fails(["classify", "score", str(data / "force_tl.h5"), "--labels", str(data / "f0.csv"),
            "--map", item], 2, "expected TRUTH_NAME=LABEL")


def test_score_refuses_a_map_name_not_in_the_truth(data: Path) -> None:
    _fails(["classify", "score", str(data / "fused.h5"), "--labels", str(data / "f0.csv"),
            "--map", "zzz=air"], 2, "'zzz' is not a label of", "its labels: ", "dura")


@pytest.mark.parametrize(("timeline", "channel"), [("force_tl.h5", "force_state"),
                                                   ("audio_tl.h5", "audio_state"),
                                                   ("fused.h5", "contact")])
def test_score_defaults_the_channel_to_the_timelines_sensor(data: Path, timeline: str,
                                                            channel: str) -> None:
    doc = json.loads(_ok(["classify", "score", str(data / timeline), "--labels",
                          str(data / "truth0.h5"), "--json"]))
    assert doc["channel"] == channel
    assert doc["samples"] > 0
    explicit = json.loads(_ok(["classify", "score", str(data / timeline), "--labels",
                               str(data / "truth0.h5"), "--channel", channel, "--json"]))
    assert explicit["accuracy"] == doc["accuracy"]


@pytest.mark.parametrize(("first", "second", "needle"), [
    ("fused.h5", "audio_tl.h5", "is a fused timeline; expected a force timeline as the first"),
    ("audio_tl.h5", "force_tl.h5", "is an audio timeline; expected a force timeline as the first"),
    ("force_tl.h5", "force_tl.h5", "is a force timeline; expected an audio timeline as the second"),
])
def test_fuse_checks_each_inputs_sensor(data: Path, first: str, second: str, needle: str) -> None:
    out = data / "bad_fused.h5"
    _fails(["classify", "fuse", str(data / first), str(data / second), "-o", str(out)], 3, needle)
    assert not out.exists()


def _within(seconds: float, fn: object) -> object:
    """Run ``fn`` in a daemon thread; fail (instead of hanging) if it has not returned."""
    import threading

    out: dict[str, object] = {}

    def target() -> None:
        try:
            out["value"] = fn()  # type: ignore[operator]
        except BaseException as err:  # handed back to the test
            out["error"] = err

    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(seconds)
    assert not th.is_alive(), "still running (listening for a client?)"
    if "error" in out:
        raise out["error"]  # type: ignore[misc]
    return out.get("value")


def test_stream_refuses_a_bad_stdin_format_before_listening(data: Path) -> None:
    res = _within(30, lambda: runner.invoke(app, [
        "classify", "audio", "stream", str(data / "audio_m.h5"), "--stdin",
        "--stdin-format", "foo", "--port", "0"]))
    assert res.exit_code == 2, res.output  # type: ignore[attr-defined]
    assert "--stdin-format" in res.output  # type: ignore[attr-defined]
    assert "listening" not in res.output  # type: ignore[attr-defined]


def test_run_stream_refuses_a_bad_stdin_format_before_listening(data: Path) -> None:
    from lmaps.cli.stream_cmd import run_stream
    from lmaps.errors import InputError

    with pytest.raises(InputError, match="--stdin-format"):
        _within(30, lambda: run_stream(data / "audio_m.h5", file=None, stdin=True,
                                       stdin_format="foo", rate=44100, realtime=False,
                                       host="127.0.0.1", port=0, chunk=512, t0_ns=None))
