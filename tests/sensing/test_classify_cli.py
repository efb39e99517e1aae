"""`lmaps classify` end to end on small labelled sessions; files; bad input; the TCP stream."""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import FormatError
from lmaps.formats.labels_file import read_intervals, write_intervals_csv
from lmaps.formats.model_file import read_model
from lmaps.formats.provenance import Provenance
from lmaps.formats.session import Session, write_session
from lmaps.formats.timeline_file import read_timeline
from lmaps.types import ForceLog
from lmaps.workflow.classify_stream import serve

from .signals import AUDIO_CLASSES, FORCE_CLASSES, audio_signal, force_signal, segments

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("classify")
    for i in range(3):
        f = segments(FORCE_CLASSES, 8, 0.5, i)
        a = segments(AUDIO_CLASSES, 4, 0.25, 10 + i)
        write_session(d / f"s{i}.h5", Session(force=force_signal(f, i), audio=audio_signal(a, i)),
                      Provenance("test"))
        write_intervals_csv(d / f"f{i}.csv", f)
        # the audio truth as a truth HDF5 in the documented layout
        with h5py.File(d / f"truth{i}.h5", "w") as h:
            for ch, iv in (("audio_state", a), ("force_state", f)):
                g = h.create_group(f"intervals/{ch}")
                g["t_start_ns"], g["t_end_ns"], g["label"] = iv.t_start_ns, iv.t_end_ns, iv.codes
                g.attrs["names"] = json.dumps(list(iv.names))
    return d


def _ok(args: list[str]) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.stdout


def test_force_train_apply_eval_and_cross_validation(data: Path) -> None:
    m = data / "fm.h5"
    s = [str(data / f"s{i}.h5") for i in range(3)]
    lab = [x for i in range(3) for x in ("--labels", str(data / f"f{i}.csv"))]
    _ok(["classify", "force", "train", s[0], s[1], *lab[:4], "-o", str(m)])
    doc = json.loads(_ok(["classify", "force", "eval", str(m), *s, *lab, "--cv", "--json"]))
    assert set(doc["labels"]) == set(FORCE_CLASSES)
    conf = np.array(doc["confusion"])
    assert conf.shape == (4, 4) and conf.sum() == doc["samples"]
    assert doc["accuracy"] == pytest.approx(np.trace(conf) / conf.sum())
    assert doc["accuracy"] > 0.97
    cv = doc["cross_validation"]
    assert cv["scheme"] == "leave-one-recording-out" and len(cv["folds"]) == 3 and cv["accuracy"] > 0.95
    assert doc["label_stats"]["unlabelled"] > 0  # windows over a change of state are left out
    out = data / "ft.h5"
    _ok(["classify", "force", "apply", str(m), s[2], "-o", str(out)])
    tf = read_timeline(out)
    assert tf.sensor == "force" and tf.timeline.names[0] == "unknown"
    mf = read_model(m, "force")
    assert mf.provenance.inputs and mf.training["fit"]["window_s"] == 0.1


def test_audio_from_truth_h5_then_fusion_and_score(data: Path) -> None:
    m = data / "am.h5"
    s = [str(data / f"s{i}.h5") for i in range(3)]
    lab = [x for i in range(3) for x in ("--labels", str(data / f"truth{i}.h5"))]
    doc = json.loads(_ok(["classify", "audio", "train", s[0], s[1], *lab[:4], "-o", str(m), "--json"]))
    assert doc["channel"] is None and set(doc["classes"]) == set(AUDIO_CLASSES)
    ev = json.loads(_ok(["classify", "audio", "eval", str(m), s[2], lab[4], lab[5], "--json"]))
    assert ev["accuracy"] > 0.97 and set(ev["labels"]) == set(AUDIO_CLASSES)
    _ok(["classify", "audio", "apply", str(m), s[2], "-o", str(data / "at.h5")])
    fm = data / "fm2.h5"
    _ok(["classify", "force", "train", s[0], "--labels", str(data / "truth0.h5"), "-o", str(fm)])
    _ok(["classify", "force", "apply", str(fm), s[2], "-o", str(data / "ft2.h5")])
    fused = json.loads(_ok(["classify", "fuse", str(data / "ft2.h5"), str(data / "at.h5"),
                            "-o", str(data / "fu.h5"), "--smooth", "3", "--json"]))
    assert fused["labels"] == ["unknown", "empty", "bone", "dura"]
    tl = read_timeline(data / "fu.h5").timeline
    assert len(tl) == fused["results"]
    sc = json.loads(_ok(["classify", "score", str(data / "at.h5"), "--labels", str(data / "truth2.h5"),
                         "--channel", "audio_state", "--json"]))
    assert sc["accuracy"] > 0.9


def test_model_file_round_trip_and_version_refusal(data: Path) -> None:
    m = data / "am.h5"
    if not m.exists():
        pytest.skip("needs the audio model of the previous test")
    a = read_model(m, "audio").classifier
    x = np.random.default_rng(0).normal(size=(50, a.model.dim))
    assert np.array_equal(a.model.predict(x)[0], read_model(m).classifier.model.predict(x)[0])
    with pytest.raises(FormatError, match="not a 'force' one"):
        read_model(m, "force")
    newer = data / "newer.h5"
    newer.write_bytes(m.read_bytes())
    with h5py.File(newer, "a") as h:
        h.attrs["lmaps_format_version"] = 99
    with pytest.raises(FormatError, match="newer than this lmaps reads"):
        read_model(newer)


def test_csv_intervals_in_seconds_and_bad_input(tmp_path: Path, data: Path) -> None:
    p = tmp_path / "iv.csv"
    p.write_text("t_start,t_end,label\n0,0.5,air\n0.5,1.25,bone\n")
    iv = read_intervals(p)
    assert iv.names == ("air", "bone") and iv.t_end_ns.tolist() == [500_000_000, 1_250_000_000]
    p.write_text("start,stop,label\n0,1,air\n")
    with pytest.raises(FormatError, match="lacks t_start,t_end"):
        read_intervals(p)
    # a class with too few samples for a covariance: exit code 5 and a one-line message
    few = tmp_path / "few.csv"
    few.write_text("t_start_ns,t_end_ns,label\n0,4000000000,air\n4000000000,4010000000,bone\n")
    res = runner.invoke(app, ["classify", "force", "train", str(data / "s0.h5"), "--labels", str(few),
                              "-o", str(tmp_path / "m.h5")])
    assert res.exit_code == 5 and "too few samples" in res.output
    # an empty recording
    empty = tmp_path / "empty.h5"
    z = np.zeros((0, 3))
    write_session(empty, Session(force=ForceLog(np.zeros(0, np.int64), z, z)), Provenance("t"))
    res = runner.invoke(app, ["classify", "force", "train", str(empty), "--labels", str(few),
                              "-o", str(tmp_path / "m.h5")])
    assert res.exit_code == 2 and "empty" in res.output
    # no labels anywhere
    res = runner.invoke(app, ["classify", "force", "train", str(data / "s0.h5"), "-o", str(tmp_path / "m.h5")])
    assert res.exit_code == 2 and "no label topic" in res.output


def test_stream_sends_json_lines_over_tcp(data: Path) -> None:
    m = data / "am.h5"
    if not m.exists():
        pytest.skip("needs the audio model")
    clf = read_model(m, "audio").classifier
    truth = segments(AUDIO_CLASSES, 1, 0.25, 99)
    log = audio_signal(truth, 99)
    offline = clf.classify(log)  # type: ignore[union-attr]
    blocks = (log.samples[i:i + 700] for i in range(0, log.samples.size, 700))
    addr: list[tuple[str, int]] = []
    ready = threading.Event()
    result: list[int] = []

    def on_listen(h: str, p: int) -> None:
        addr.append((h, p))
        ready.set()

    th = threading.Thread(target=lambda: result.append(serve(
        clf, blocks, 44100, 0, host="127.0.0.1", port=0, realtime=False, on_listen=on_listen,
        accept_timeout=10)))
    th.start()
    assert ready.wait(10)
    with socket.create_connection(addr[0], timeout=10) as c:
        data_in = b""
        while chunk := c.recv(65536):
            data_in += chunk
    th.join(10)
    lines = [json.loads(x) for x in data_in.decode().splitlines()]
    assert result == [len(offline)] and len(lines) == len(offline)
    assert [x["t_ns"] for x in lines] == offline.t_ns.tolist()
    assert [x["label"] for x in lines] == offline.label_names()
    assert [x["seq"] for x in lines] == list(range(len(lines)))


def test_stdin_stream_stamps_from_the_first_block_after_the_client_connects(
        data: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without --t0-ns, stdin samples are stamped from the clock at the first read after
    accept(): a client connecting 0.5 s late must not see stamps 0.5 s in the past."""
    import io
    import sys
    import time
    import types

    from lmaps.cli.stream_cmd import run_stream

    m = data / "am.h5"
    if not m.exists():
        pytest.skip("needs the audio model")
    x = audio_signal(segments(AUDIO_CLASSES, 1, 0.25, 98), 98).samples
    raw = (np.clip(x, -1, 1) * 32767).astype("<i2").tobytes()
    monkeypatch.setattr(sys, "stdin", types.SimpleNamespace(buffer=io.BytesIO(raw)))
    with socket.socket() as probe:  # a free port for run_stream
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    th = threading.Thread(daemon=True, target=lambda: run_stream(
        m, file=None, stdin=True, stdin_format="s16le", rate=44100, realtime=False,
        host="127.0.0.1", port=port, chunk=512, t0_ns=None))
    th.start()
    time.sleep(0.5)  # the server waits in accept(); the old t0 was taken before this
    before = time.time_ns()
    for _ in range(100):
        try:
            c = socket.create_connection(("127.0.0.1", port), timeout=10)
            break
        except ConnectionRefusedError:
            time.sleep(0.05)
    with c:
        data_in = b""
        while chunk := c.recv(65536):
            data_in += chunk
    after = time.time_ns()
    th.join(10)
    lines = [json.loads(s) for s in data_in.decode().splitlines()]
    assert len(lines) == (x.size - 512) // 512 + 1
    half_frame = 256 * 1_000_000_000 // 44100  # the first result is stamped at its frame centre
    t0 = lines[0]["t_ns"] - half_frame
    assert before <= t0 <= after
    # later frames follow at the sample clock from that t0
    assert lines[-1]["t_ns"] == t0 + ((2 * (len(lines) - 1) * 512 + 512) * 500_000_000) // 44100


def test_eval_cv_excludes_the_held_out_session_from_its_fold(data: Path, tmp_path: Path) -> None:
    """Session 2 labelled all wrong: the model trained on all three recalls those labels
    (1-NN), but its --cv fold, refitted without it, predicts the true classes and fails."""
    from lmaps.sensing.timeline import Intervals

    iv = read_intervals(data / "truth2.h5", "audio_state")
    wrong = tmp_path / "wrong2.csv"
    write_intervals_csv(wrong, Intervals(iv.t_start_ns, iv.t_end_ns, iv.codes, iv.names[1:] + iv.names[:1]))
    s = [str(data / f"s{i}.h5") for i in range(3)]
    lab = ["--labels", str(data / "truth0.h5"), "--labels", str(data / "truth1.h5"), "--labels", str(wrong)]
    m = tmp_path / "m.h5"
    _ok(["classify", "audio", "train", *s, *lab, "-o", str(m)])
    doc = json.loads(_ok(["classify", "audio", "eval", str(m), *s, *lab, "--cv", "--json"]))
    assert doc["recordings"][2]["accuracy"] > 0.99
    folds = doc["cross_validation"]["folds"]
    assert [f["held_out"] for f in folds] == s
    assert folds[2]["accuracy"] < 0.1


def test_force_apply_reject_sigma_marks_outliers_unknown(data: Path, tmp_path: Path) -> None:
    m = data / "fm.h5"
    if not m.exists():
        pytest.skip("needs the force model of the first test")
    s2 = str(data / "s2.h5")
    plain = json.loads(_ok(["classify", "force", "apply", str(m), s2, "-o", str(tmp_path / "a.h5"), "--json"]))
    tight = json.loads(_ok(["classify", "force", "apply", str(m), s2, "-o", str(tmp_path / "b.h5"),
                            "--reject-sigma", "0.05", "--json"]))
    assert plain["counts"]["unknown"] == 0  # the posterior reject never fires by default
    assert tight["counts"]["unknown"] > 0.9 * tight["results"]  # 0.05 sigma: nearly all outside


def test_csv_seconds_keep_nanoseconds_of_epoch_times(tmp_path: Path) -> None:
    p = tmp_path / "epoch.csv"
    p.write_text("t_start,t_end,label\n1700000000.123456789,1700000000.5,air\n"
                 "1700000000.5,1700000001.000000001,bone\n")
    iv = read_intervals(p)
    assert iv.t_start_ns.tolist() == [1700000000 * 10**9 + 123456789, 1700000000 * 10**9 + 500_000_000]
    assert iv.t_end_ns.tolist() == [1700000000 * 10**9 + 500_000_000, 1700000001 * 10**9 + 1]
    assert round(float("1700000000.123456789") * 1e9) != iv.t_start_ns[0]  # what a float gave
    # written as integer ns and read back unchanged
    write_intervals_csv(tmp_path / "back.csv", iv)
    back = read_intervals(tmp_path / "back.csv")
    assert back.t_start_ns.tolist() == iv.t_start_ns.tolist() and back.names == iv.names
    p.write_text("t_start,t_end,label\n0,nan,air\n")
    with pytest.raises(FormatError, match="line 2"):
        read_intervals(p)


def test_intervals_csv_is_written_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import csv

    target = tmp_path / "iv.csv"
    target.write_text("old\n")
    iv = segments(FORCE_CLASSES, 4, 0.5, 0)
    real = csv.writer

    def failing_writer(fh: object, *a: object, **k: object) -> object:
        w = real(fh, *a, **k)  # type: ignore[call-overload]

        class W:
            rows = 0

            def writerow(self, row: list[object]) -> None:
                W.rows += 1
                if W.rows == 3:
                    raise OSError("disk full")
                w.writerow(row)
        return W()

    monkeypatch.setattr(csv, "writer", failing_writer)
    with pytest.raises(OSError, match="disk full"):
        write_intervals_csv(target, iv)
    assert target.read_text() == "old\n"  # the old file is intact, not half-written
    assert sorted(x.name for x in tmp_path.iterdir()) == ["iv.csv"]  # no temporary left


def test_saved_reports_are_atomic_and_equal_the_json(data: Path, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    m = data / "am.h5"
    if not m.exists():
        pytest.skip("needs the audio model")
    s2, lab = str(data / "s2.h5"), ["--labels", str(data / "truth2.h5")]
    rep = tmp_path / "r.json"
    out = json.loads(_ok(["classify", "audio", "eval", str(m), s2, *lab, "--save", str(rep), "--json"]))
    assert json.loads(rep.read_text()) == out
    _ok(["classify", "audio", "apply", str(m), s2, "-o", str(tmp_path / "t.h5")])
    sc = tmp_path / "s.json"
    out = json.loads(_ok(["classify", "score", str(tmp_path / "t.h5"), *lab, "--channel", "audio_state",
                          "--save", str(sc), "--json"]))
    assert json.loads(sc.read_text()) == out
    # a write that fails half-way leaves the previous report whole
    real = Path.write_text

    def half(self: Path, text: str, *a: object, **k: object) -> int:
        real(self, text[: len(text) // 2])
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_text", half)
    for args, target in (
            (["classify", "audio", "eval", str(m), s2, *lab, "--save", str(rep)], rep),
            (["classify", "score", str(tmp_path / "t.h5"), *lab, "--channel", "audio_state", "--save", str(sc)],
             sc)):
        before = target.read_text()
        res = runner.invoke(app, args)
        assert res.exit_code == 3 and "disk full" in res.output
        assert target.read_text() == before
    assert not [x for x in tmp_path.iterdir() if x.name.endswith(".tmp")]
