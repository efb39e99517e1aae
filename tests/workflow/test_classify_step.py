"""The classifier steps called from Python: train, apply, eval (--cv), fuse, score and the
audio stream on small synthetic sessions whose classes are known; the models trained on a
label topic of contact states (issue 11); refusals; command lines through the CLI."""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli._common import MEMORY_COMMANDS
from lmaps.cli.main import app
from lmaps.errors import ClassifierError, FormatError, InputError
from lmaps.formats.labels_file import write_intervals_csv
from lmaps.formats.model_file import read_model
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.formats.timeline_file import read_timeline
from lmaps.mapping.labels import LabelTable
from lmaps.sensing.fusion import FORCE_TO_MAP
from lmaps.sensing.timeline import Intervals
from lmaps.sensing.vocabulary import CONTACT_TO_AUDIO
from lmaps.types import LabelLog
from lmaps.workflow.classify import (
    ApplyOptions,
    EvalOptions,
    FuseOptions,
    MapRule,
    Prior,
    Rename,
    ScoreTimelineOptions,
    StreamOptions,
    TrainOptions,
    apply_classifier,
    evaluate_classifier,
    fuse_timelines,
    score_timeline,
    stream_audio,
    train_classifier,
)

from ..sensing.signals import FORCE_CLASSES, audio_signal, force_signal, segments

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()
N = 3


def _truth_h5(path: Path, channels: dict[str, Intervals]) -> None:
    with h5py.File(path, "w") as h:
        for ch, iv in channels.items():
            g = h.create_group(f"intervals/{ch}")
            g["t_start_ns"], g["t_end_ns"], g["label"] = iv.t_start_ns, iv.t_end_ns, iv.codes
            g.attrs["names"] = json.dumps(list(iv.names))


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Sessions as a real recording without truth.h5 has them: force, audio and a label topic
    of contact states (off, air, bone, dura), the audio made from the same states (a silent
    miller when off, milling noise in air and dura). A CSV and a truth HDF5 of the same
    states are written beside, for the steps that take files."""
    d = tmp_path_factory.mktemp("classify_step")
    for i in range(N):
        states = segments(FORCE_CLASSES, 6, 0.5, i)
        heard = states.relabelled(CONTACT_TO_AUDIO)
        topic = LabelLog(states.t_start_ns, states.codes, states.names)
        session = Session(force=force_signal(states, i), audio=audio_signal(heard, i), labels=topic)
        write_session(d / f"s{i}.h5", session, Provenance("test"))
        write_intervals_csv(d / f"states{i}.csv", states)
        _truth_h5(d / f"truth{i}.h5", {"force_state": states, "audio_state": heard,
                                        "contact": states.relabelled({"off": "air"})})
    return d


def _sessions(d: Path, n: int = N) -> tuple[Path, ...]:
    return tuple(d / f"s{i}.h5" for i in range(n))


def _cli_json(argv: tuple[str, ...]) -> dict[str, object]:
    assert argv[0] == "lmaps"
    res = runner.invoke(app, [*argv[1:], "--json"])
    assert res.exit_code == 0, res.output
    out: dict[str, object] = json.loads(res.stdout)
    if any(tuple(argv[1:1 + len(c)]) == c for c in MEMORY_COMMANDS):  # they report their memory
        peak = out.pop("peak_rss_mb")
        assert isinstance(peak, float) and peak > 0
    return out


def _truth_accuracy(timeline: Path, truth: Intervals, mapping: dict[str, str] | None = None) -> float:
    """Share of a timeline's results whose label is the truth's at its time stamp."""
    tl = read_timeline(timeline).timeline
    t = truth.relabelled(mapping) if mapping else truth
    raw = t.codes_at(tl.t_ns)
    ok = raw >= 0
    want = np.asarray(t.names, dtype=object)[raw[ok]]
    got = np.asarray(tl.names, dtype=object)[tl.codes[ok]]
    return float(np.mean(want == got))


def test_force_train_apply_eval_from_csv_labels(data: Path, tmp_path: Path) -> None:
    s = _sessions(data)
    labels = tuple(data / f"states{i}.csv" for i in range(N))
    opts = TrainOptions(sensor="force", sessions=s[:2], labels=labels[:2], output=tmp_path / "f.h5")
    tr = train_classifier(opts)
    assert set(tr.classes) == set(FORCE_CLASSES) and tr.relabel is None
    assert sum(tr.counts.values()) == tr.stats.used > 0 and tr.stats.unlabelled > 0
    mf = read_model(opts.output, "force")
    assert mf.provenance.command_line == opts.command_line()
    assert mf.training["classes"] == list(tr.classes) and mf.training["fit"]["window_s"] == 0.1
    ev = evaluate_classifier(EvalOptions("force", opts.output, s, labels, cv=True))
    assert ev.accuracy > 0.95 and ev.samples == int(np.sum(ev.confusion))
    assert [r.session for r in ev.recordings] == list(s)
    assert ev.cross_validation is not None and ev.cross_validation.accuracy > 0.9
    assert [f.held_out for f in ev.cross_validation.folds] == list(s)
    ap = apply_classifier(ApplyOptions("force", opts.output, s[2], tmp_path / "ft.h5"))
    assert ap.results == sum(ap.counts.values()) and ap.labels == ("unknown", *tr.classes)
    assert read_timeline(ap.timeline).sensor == "force"
    states = segments(FORCE_CLASSES, 6, 0.5, 2)
    assert _truth_accuracy(ap.timeline, states) > 0.9


def test_label_topic_models_fuse_onto_the_map_labels(data: Path, tmp_path: Path) -> None:
    """Issue 11: both models from a contact-state label topic (no truth, no --labels); the
    audio model learns the audio classes those states imply, so fuse maps every label."""
    s = _sessions(data)
    force = train_classifier(TrainOptions(sensor="force", sessions=s[:2], output=tmp_path / "f.h5"))
    audio = train_classifier(TrainOptions(sensor="audio", sessions=s[:2], output=tmp_path / "a.h5"))
    assert force.labels == audio.labels == "session label topic"
    assert set(force.classes) == set(FORCE_CLASSES)
    assert set(audio.classes) == {"motion", "milling", "bone"}
    assert audio.relabel == {"off": "motion", "air": "milling", "dura": "milling"}
    assert audio.to_json()["relabel"] == audio.relabel and "relabel" not in force.to_json()
    assert read_model(audio.model).training["relabel"] == audio.relabel
    # eval renames the label topic as training did
    ev = evaluate_classifier(EvalOptions("audio", audio.model, (s[2],)))
    assert set(ev.labels) == {"motion", "milling", "bone"} and ev.accuracy > 0.95
    ft = apply_classifier(ApplyOptions("force", force.model, s[2], tmp_path / "ft.h5")).timeline
    at = apply_classifier(ApplyOptions("audio", audio.model, s[2], tmp_path / "at.h5")).timeline
    fused = fuse_timelines(FuseOptions(ft, at, tmp_path / "fused.h5"))
    assert fused.labels == LabelTable.default().names and fused.warnings == ()
    assert fused.results == len(read_timeline(fused.timeline).timeline)
    states = segments(FORCE_CLASSES, 6, 0.5, 2)
    assert _truth_accuracy(fused.timeline, states, FORCE_TO_MAP) > 0.9
    # the truth file's contact channel (air, bone, dura) scores it too
    sc = score_timeline(ScoreTimelineOptions(fused.timeline, data / "truth2.h5"))
    assert sc.channel == "contact" and sc.accuracy > 0.9 and sc.samples > 0


def test_fuse_maps_an_audio_model_kept_on_contact_states(data: Path, tmp_path: Path) -> None:
    """An audio model trained on the contact states themselves (--relabel off=off keeps
    them; older models did so): fuse reads off and air as the audio classes they imply, and
    says so, instead of refusing 'off'."""
    s = _sessions(data)
    raw = train_classifier(TrainOptions(sensor="audio", sessions=s[:1], output=tmp_path / "a.h5",
                                        relabel=(Rename("off", "off"),)))
    assert set(raw.classes) == set(FORCE_CLASSES)
    force = train_classifier(TrainOptions(sensor="force", sessions=s[:1], output=tmp_path / "f.h5"))
    at = apply_classifier(ApplyOptions("audio", raw.model, s[2], tmp_path / "at.h5")).timeline
    ft = apply_classifier(ApplyOptions("force", force.model, s[2], tmp_path / "ft.h5")).timeline
    fused = fuse_timelines(FuseOptions(ft, at, tmp_path / "fused.h5"))
    assert fused.audio_map["off"] == "unknown" and fused.audio_map["air"] == "empty"
    assert len(fused.warnings) == 1 and "contact-state labels" in fused.warnings[0]
    assert "warnings" not in fused.to_json()
    res = runner.invoke(app, list(FuseOptions(ft, at, tmp_path / "fused2.h5").to_argv()[1:]))
    assert res.exit_code == 0 and "warning: " in res.stderr


def test_train_from_truth_h5_uses_the_sensor_channel(data: Path, tmp_path: Path) -> None:
    s = _sessions(data, 2)
    lab = (data / "truth0.h5", data / "truth1.h5")
    audio = train_classifier(TrainOptions(sensor="audio", sessions=s, labels=lab, output=tmp_path / "a.h5"))
    assert set(audio.classes) == {"motion", "milling", "bone"} and audio.relabel is None
    ev = evaluate_classifier(EvalOptions("audio", audio.model, (data / "s2.h5",), (data / "truth2.h5",)))
    assert ev.accuracy > 0.95


def test_steps_refuse_bad_options_before_reading(data: Path, tmp_path: Path) -> None:
    s = _sessions(data)
    out = tmp_path / "m.h5"
    cases: list[tuple[object, type[Exception], str]] = [
        (lambda: train_classifier(TrainOptions(sensor="audio", sessions=s, output=out, window=0.2)),
         InputError, "--window is not an option of the audio classifier"),
        (lambda: train_classifier(TrainOptions(sensor="force", sessions=s, output=out, k=3)),
         InputError, "-k is not an option of the force classifier"),
        (lambda: train_classifier(TrainOptions(sensor="sound", sessions=s, output=out)),  # type: ignore[arg-type]
         InputError, "sensor must be 'force' or 'audio'"),
        (lambda: train_classifier(TrainOptions(sensor="force", sessions=s, output=out, reject=1.5)),
         InputError, "--reject must be a finite number between 0 and 1"),
        (lambda: train_classifier(TrainOptions(sensor="audio", sessions=s, output=out, frame=4)),
         InputError, "--frame must be at least 8"),
        (lambda: train_classifier(TrainOptions(sensor="force", sessions=s, output=out,
                                               labels=(data / "states0.csv", data / "states1.csv"))),
         InputError, "2 --labels files for 3 sessions"),
        (lambda: apply_classifier(ApplyOptions("audio", out, s[0], tmp_path / "t.h5", reject_sigma=2.0)),
         InputError, "--reject-sigma is an option of the force classifier only"),
        (lambda: apply_classifier(ApplyOptions("force", out, s[0], tmp_path / "t.h5", reject=float("nan"))),
         InputError, "--reject must be a finite number"),
        (lambda: evaluate_classifier(EvalOptions("force", out, s[:1], cv=True)),
         InputError, "needs at least two sessions"),
        (lambda: fuse_timelines(FuseOptions(out, out, tmp_path / "f.h5", smooth=2)),
         InputError, "--smooth needs an odd number"),
        (lambda: fuse_timelines(FuseOptions(out, out, tmp_path / "f.h5", audio_offset=float("inf"))),
         InputError, "--audio-offset must be a finite number"),
        (lambda: stream_audio(StreamOptions(out)), InputError, "give exactly one source"),
        (lambda: stream_audio(StreamOptions(out, stdin=True, stdin_format="u8")),  # type: ignore[arg-type]
         InputError, "--stdin-format"),
    ]
    for call, kind, message in cases:
        with pytest.raises(kind, match=message):
            call()  # type: ignore[operator]
        assert not out.exists() and not (tmp_path / "t.h5").exists() and not (tmp_path / "f.h5").exists()
    with pytest.raises(InputError, match="expected NAME=CLASS"):
        Rename.parse("off", "--relabel", "NAME=CLASS")
    with pytest.raises(InputError, match="expected force:NAME=LABEL"):
        MapRule.parse("sound:motion=empty")


def test_steps_refuse_bad_inputs(data: Path, tmp_path: Path) -> None:
    bare = tmp_path / "bare.h5"
    write_session(bare, Session(force=force_signal(segments(FORCE_CLASSES, 2, 0.5, 0), 0)), Provenance("t"))
    with pytest.raises(InputError, match="no label topic"):
        train_classifier(TrainOptions(sensor="force", sessions=(bare,), output=tmp_path / "m.h5"))
    with pytest.raises(FormatError, match="session has no 'audio' stream"):
        train_classifier(TrainOptions(sensor="audio", sessions=(bare,), output=tmp_path / "m.h5",
                                      labels=(data / "states0.csv",)))
    far = tmp_path / "far.csv"
    write_intervals_csv(far, Intervals(np.array([10**15]), np.array([10**15 + 1]), np.zeros(1, np.int16), ("air",)))
    with pytest.raises(ClassifierError):
        train_classifier(TrainOptions(sensor="force", sessions=(data / "s0.h5",), labels=(far,),
                                      output=tmp_path / "m.h5"))
    force = train_classifier(TrainOptions(sensor="force", sessions=(data / "s0.h5",), output=tmp_path / "f.h5"))
    with pytest.raises(FormatError, match="not a 'audio' one"):
        apply_classifier(ApplyOptions("audio", force.model, data / "s0.h5", tmp_path / "t.h5"))
    with pytest.raises(ClassifierError, match="falls in a labelled interval"):
        evaluate_classifier(EvalOptions("force", force.model, (data / "s0.h5",), (far,)))
    ft = apply_classifier(ApplyOptions("force", force.model, data / "s1.h5", tmp_path / "ft.h5")).timeline
    with pytest.raises(FormatError, match="expected an audio timeline as the second"):
        fuse_timelines(FuseOptions(ft, ft, tmp_path / "fu.h5"))
    with pytest.raises(InputError, match="'zzz' is not a label of"):
        score_timeline(ScoreTimelineOptions(ft, data / "states1.csv", maps=(Rename("zzz", "air"),)))
    assert not (tmp_path / "m.h5").exists() and not (tmp_path / "fu.h5").exists()


def test_command_lines_run_through_the_cli_give_the_same_results(data: Path, tmp_path: Path) -> None:
    s = _sessions(data)
    labels = (data / "states0.csv", data / "states1.csv")
    force = TrainOptions(sensor="force", sessions=s[:2], labels=labels, output=tmp_path / "f.h5",
                         features=("force", "torque"), covariance="diag", exclude=("dura",),
                         priors=(Prior("off", 0.2), Prior("air", 0.4), Prior("bone", 0.4)),
                         relabel=(Rename("off", "off"),))
    audio = TrainOptions(sensor="audio", sessions=s[:2], output=tmp_path / "a.h5", log=False, bands=16,
                         hop=256, window_function="hann", k=3, weights="uniform")
    argv = audio.to_argv()
    assert argv[:4] == ("lmaps", "classify", "audio", "train") and "--linear" in argv
    assert argv[argv.index("--window") + 1] == "hann" and "--no-log" not in argv
    assert force.to_argv()[force.to_argv().index("--priors") + 1] == "off=0.2,air=0.4,bone=0.4"
    for opts in (force, audio):
        direct = train_classifier(opts).to_json()
        assert _cli_json(opts.to_argv()) == direct
    ap = ApplyOptions("force", force.output, s[2], tmp_path / "ft.h5", reject_sigma=3.0)
    aa = ApplyOptions("audio", audio.output, s[2], tmp_path / "at.h5", reject=50.0)
    ev = EvalOptions("audio", audio.output, s, cv=True, save=tmp_path / "ev.json")
    fu = FuseOptions(ap.output, aa.output, tmp_path / "fu.h5", smooth=3, hold=0.1, audio_offset=0.01,
                     maps=(MapRule("audio", "motion", "empty"),), force_offset=-0.05)
    sc = ScoreTimelineOptions(fu.output, data / "truth2.h5", maps=(Rename("air", "empty"),),
                              save=tmp_path / "sc.json")
    assert ap.to_argv()[:6] == ("lmaps", "classify", "force", "apply", str(force.output), str(s[2]))
    assert fu.to_argv().count("--map") == 1 and "audio:motion=empty" in fu.to_argv()
    runs = ((ap, apply_classifier), (aa, apply_classifier), (ev, evaluate_classifier),
            (fu, fuse_timelines), (sc, score_timeline))
    for opts, step in runs:
        direct = step(opts).to_json()  # type: ignore[operator]
        if isinstance(opts, (ApplyOptions, FuseOptions)):
            assert read_timeline(opts.output).provenance.command_line == opts.command_line()
        assert _cli_json(opts.to_argv()) == direct, opts.command_line()
    assert json.loads((tmp_path / "ev.json").read_text())["cross_validation"]["folds"][0]["held_out"] == str(s[0])
    assert json.loads((tmp_path / "sc.json").read_text())["channel"] == "contact"
    # the force offset moves the force results' times in the fused timeline (the core's fuse)
    from lmaps.sensing.fusion import AUDIO_TO_MAP, FORCE_TO_MAP, fuse

    tls = [read_timeline(ap.output).timeline, read_timeline(aa.output).timeline]
    want = fuse(tls, [FORCE_TO_MAP, {**AUDIO_TO_MAP, "motion": "empty"}], hold_s=0.1, offsets_s=[-0.05, 0.01], smooth=3)
    np.testing.assert_array_equal(read_timeline(fu.output).timeline.t_ns, want.t_ns)


def test_stream_step_serves_the_apply_results(data: Path, tmp_path: Path) -> None:
    audio = train_classifier(TrainOptions(sensor="audio", sessions=_sessions(data, 2), output=tmp_path / "a.h5"))
    s2 = data / "s2.h5"
    offline = read_timeline(apply_classifier(ApplyOptions("audio", audio.model, s2, tmp_path / "at.h5")).timeline)
    opts = StreamOptions(audio.model, file=s2, realtime=False, port=0, chunk=700)
    assert opts.to_argv()[-5:] == ("--fast", "--port", "0", "--chunk", "700")
    ready = threading.Event()
    addr: list[tuple[str, int]] = []
    sent: list[int] = []

    def on_listen(h: str, p: int) -> None:
        addr.append((h, p))
        ready.set()

    th = threading.Thread(daemon=True, target=lambda: sent.append(
        stream_audio(opts, on_listen=on_listen, accept_timeout=10).sent))
    th.start()
    assert ready.wait(10)
    with socket.create_connection(addr[0], timeout=10) as c:
        got = b""
        while chunk := c.recv(65536):
            got += chunk
    th.join(10)
    lines = [json.loads(x) for x in got.decode().splitlines()]
    assert sent == [len(offline.timeline)] and [x["t_ns"] for x in lines] == offline.timeline.t_ns.tolist()
    assert [x["label"] for x in lines] == offline.timeline.label_names()
