"""`lmaps classify audio train|eval --clips DIR`: a folder of labelled WAV/FLAC clips (one
sub-folder per class) at several sample rates, resampled to the model's; refusals in one line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import soundfile as sf
from typer.testing import CliRunner

from lmaps.cli.main import app
from lmaps.errors import InputError
from lmaps.formats.audio_clips import read_clips, resample_clip
from lmaps.formats.model_file import read_model
from lmaps.formats.provenance import sha256_file
from lmaps.sensing.features import resampled_length
from lmaps.workflow.classify_clips import ClipEvalOptions, ClipTrainOptions, evaluate_on_clips, train_from_clips

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)

runner = CliRunner()

TONES = {"low": 500.0, "mid": 2000.0, "high": 6000.0}  # three classes of tones
RATES = (44100, 48000, 22050)


def tone(freq: float, rate: int, seconds: float, seed: int, amplitude: float = 0.3) -> np.ndarray:
    """A sine of ``freq`` Hz with a random phase and a little white noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds * rate)) / rate
    return amplitude * np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi)) + 0.01 * rng.standard_normal(t.size)


def write_clips(root: Path, per_class: int, seed: int, classes: dict[str, float] = TONES) -> list[Path]:
    """``per_class`` clips of each class, cycling through the rates and through WAV, FLAC and
    an upper-case .FLAC suffix."""
    out = []
    for c, (name, freq) in enumerate(classes.items()):
        (root / name).mkdir(parents=True, exist_ok=True)
        for i in range(per_class):
            rate = RATES[(i + c) % len(RATES)]
            suffix = (".wav", ".flac", ".FLAC")[(i + c) % 3]
            path = root / name / f"{name}{i}{suffix}"
            sf.write(path, tone(freq, rate, 0.4, seed + 10 * c + i), rate)
            out.append(path)
    return out


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("clips")
    write_clips(d / "train", 4, 0)
    write_clips(d / "test", 3, 100, {**TONES, "extra": 9000.0})  # a class the model does not know
    (d / "train" / "README.txt").write_text("three classes of tones\n")  # not a clip: ignored
    (d / "train" / "low" / "notes.csv").write_text("clip,comment\n")  # ignored, counted
    (d / "train" / "low" / ".hidden.wav").write_bytes(b"not audio")  # hidden: ignored silently
    (d / "train" / ".cache").mkdir()  # a hidden folder is not a class
    return d


def _ok(args: list[str]) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.stdout


def _fails(args: list[str], code: int, *needles: str) -> str:
    """One ``error:`` line on stderr with the exit code, no traceback, nothing on stdout."""
    res = runner.invoke(app, args)
    assert res.exit_code == code, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    assert res.stdout == ""
    return lines[0]


def _json(text: str) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(text)
    doc.pop("peak_rss_mb", None)
    return doc


def test_train_and_eval_on_clips_at_three_rates(data: Path, tmp_path: Path) -> None:
    m = tmp_path / "m.h5"
    doc = _json(_ok(["classify", "audio", "train", "--clips", str(data / "train"), "-o", str(m), "--json"]))
    assert doc["classes"] == ["high", "low", "mid"]  # the folders, sorted
    assert doc["clip_counts"] == {"high": 4, "low": 4, "mid": 4}
    assert doc["resampled"] == 8 and doc["mixed"] == 0 and doc["ignored"] == 2  # README.txt, notes.csv
    assert doc["stats"]["unlabelled"] == 0 and doc["stats"]["used"] == doc["stats"]["total"]
    # the same model file as from sessions: readable, its fit parameters stored for --cv
    mf = read_model(m, "audio")
    assert mf.classifier.model.names == ("high", "low", "mid")
    assert mf.training["fit"]["frame"] == 512 and mf.training["clips"] == str(data / "train")
    clips = [
        p for p in (data / "train").glob("*/*") if p.suffix.lower() in (".wav", ".flac") and not p.name.startswith(".")
    ]
    assert len(clips) == 12 and {p for p, _ in mf.provenance.inputs} == {str(p) for p in clips}
    assert all(h == sha256_file(p) for p, h in mf.provenance.inputs)
    assert mf.provenance.parameters["clips"] == str(data / "train")
    assert mf.provenance.command_line.startswith("lmaps classify audio train --clips ")

    ev = _json(_ok(["classify", "audio", "eval", str(m), "--clips", str(data / "test"), "--json"]))
    assert ev["labels"] == ["high", "low", "mid"]
    conf = np.array(ev["confusion"])
    assert conf.shape == (3, 3) and conf.sum() == ev["samples"]
    assert ev["accuracy"] == pytest.approx(np.trace(conf) / conf.sum())
    assert ev["accuracy"] > 0.98
    assert all(pc["recall"] > 0.95 for pc in ev["per_class"].values())
    assert ev["label_stats"]["unmodelled_names"] == ["extra"] and ev["label_stats"]["unmodelled"] > 0
    assert len(ev["recordings"]) == 12 and ev["clips"] == str(data / "test")
    extra = [r for r in ev["recordings"] if r["label"] == "extra"]
    assert len(extra) == 3 and all(r["accuracy"] is None for r in extra)
    text = _ok(["classify", "audio", "eval", str(m), "--clips", str(data / "test")])
    assert text.startswith(f"accuracy {ev['accuracy']:.4f} over {ev['samples']} labelled results")


def test_the_recorded_command_lines_give_the_same_results(data: Path, tmp_path: Path) -> None:
    train = ClipTrainOptions(
        clips=data / "train", output=tmp_path / "a.h5", log=False, bands=16, k=3, weights="uniform"
    )
    argv = train.to_argv()
    assert argv[:6] == ("lmaps", "classify", "audio", "train", "--clips", str(data / "train"))
    assert "--linear" in argv and "--mix-stereo" not in argv
    direct = train_from_clips(train).to_json()
    assert _json(_ok([*argv[1:], "--json"])) == direct
    ev = ClipEvalOptions(train.output, data / "test", save=tmp_path / "ev.json")
    assert ev.to_argv()[:5] == ("lmaps", "classify", "audio", "eval", str(train.output))
    direct_ev = evaluate_on_clips(ev).to_json()
    assert json.loads((tmp_path / "ev.json").read_text()) == direct_ev
    assert _json(_ok([*ev.to_argv()[1:], "--json"])) == direct_ev


def test_resampling_a_known_tone(tmp_path: Path) -> None:
    """A 1 kHz sine at 48 kHz resampled to 44.1 kHz: 44100/48000 of the samples, the peak of
    the spectrum still at 1 kHz, the amplitude kept; read_clips gives the same samples."""
    x = 0.5 * np.sin(2 * np.pi * 1000.0 * np.arange(48000) / 48000)
    y = resample_clip(x, 48000, 44100)
    assert y.size == 44100 == resampled_length(48000, 48000, 44100)
    spectrum = np.abs(np.fft.rfft(y * np.hanning(y.size)))
    freqs = np.fft.rfftfreq(y.size, 1 / 44100)
    assert freqs[np.argmax(spectrum)] == pytest.approx(1000.0, abs=1.0)
    assert np.abs(y[1000:-1000]).max() == pytest.approx(0.5, rel=0.01)
    for n in (1001, 12345):  # the length of any clip: ceil(n * 147 / 160)
        assert resample_clip(x[:n], 48000, 44100).size == resampled_length(n, 48000, 44100) == -(-n * 147 // 160)
    assert np.array_equal(resample_clip(x, 44100, 44100), x)
    (tmp_path / "a").mkdir()
    sf.write(tmp_path / "a" / "k.wav", x, 48000, subtype="FLOAT")
    clip = read_clips(tmp_path, 44100).clips[0]
    assert clip.sample_rate == 44100 and clip.source_rate == 48000 and clip.resampled
    assert clip.samples.dtype == np.float32
    np.testing.assert_allclose(clip.samples, y, atol=1e-6)


def test_stereo_is_refused_naming_the_clip_or_mixed_with_the_option(data: Path, tmp_path: Path) -> None:
    d = tmp_path / "clips"
    write_clips(d, 2, 7)
    left = tone(2000.0, 44100, 0.4, 1)
    stereo = d / "mid" / "stereo.wav"
    sf.write(stereo, np.stack([left, -0.5 * left], axis=1), 44100, subtype="FLOAT")
    m = tmp_path / "m.h5"
    _fails(["classify", "audio", "train", "--clips", str(d), "-o", str(m)], 2, str(stereo), "--mix-stereo")
    assert not m.exists()
    doc = _json(_ok(["classify", "audio", "train", "--clips", str(d), "-o", str(m), "--mix-stereo", "--json"]))
    assert doc["mixed"] == 1 and doc["clip_counts"]["mid"] == 3 and m.exists()
    mixed = next(c for c in read_clips(d, 44100, mix_stereo=True).clips if c.path == stereo)
    np.testing.assert_allclose(mixed.samples, 0.25 * left, atol=1e-6)  # the mean of the channels
    _fails(["classify", "audio", "eval", str(m), "--clips", str(d)], 2, str(stereo))
    _ok(["classify", "audio", "eval", str(m), "--clips", str(d), "--mix-stereo"])


def test_clips_shorter_than_a_frame_are_refused_by_name(tmp_path: Path) -> None:
    d = tmp_path / "clips"
    write_clips(d, 2, 3)
    short = d / "low" / "short.wav"
    sf.write(short, tone(500.0, 48000, 0.01, 0), 48000)  # 480 samples: 441 at 44.1 kHz, < 512
    m = tmp_path / "m.h5"
    _fails(["classify", "audio", "train", "--clips", str(d), "-o", str(m)], 2, str(short), "shorter than one frame")
    assert not m.exists()
    _ok(["classify", "audio", "train", "--clips", str(d), "-o", str(m), "--frame", "256"])  # fits a frame of 256
    for i in range(6):
        sf.write(d / "high" / f"s{i}.flac", np.zeros(100), 22050)
    with pytest.raises(InputError, match=r"^7 clips shorter than one frame .* and 2 more"):
        read_clips(d, 44100, min_samples=512)


def test_bad_folders_are_refused_and_nothing_written(data: Path, tmp_path: Path) -> None:
    m = tmp_path / "m.h5"
    train = ["classify", "audio", "train", "-o", str(m), "--clips"]
    _fails([*train, str(tmp_path / "nowhere")], 3, "no such folder")
    (tmp_path / "file.wav").write_bytes(b"")
    _fails([*train, str(tmp_path / "file.wav")], 3, "not a folder")
    flat = tmp_path / "flat"
    flat.mkdir()
    sf.write(flat / "a.wav", np.zeros(1000), 44100)
    _fails([*train, str(flat)], 2, "no class folders")
    d = tmp_path / "clips"
    write_clips(d, 2, 5)
    (d / "silence").mkdir()
    (d / "silence" / "list.txt").write_text("")
    _fails([*train, str(d)], 2, str(d / "silence"), "has no clips")
    (d / "silence" / "list.txt").unlink()
    (d / "silence").rmdir()
    (d / "unknown").mkdir()
    _fails([*train, str(d)], 2, str(d / "unknown"), "rejected results")
    (d / "unknown").rmdir()
    # a truncated FLAC: a file error (exit 3) naming it
    whole = d / "mid" / "mid0.flac"
    sf.write(whole, tone(2000.0, 44100, 0.4, 9), 44100)
    cut = d / "mid" / "cut.flac"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    _fails([*train, str(d)], 3, str(cut))
    cut.write_bytes(whole.read_bytes()[:30])  # the header itself cut
    _fails([*train, str(d)], 3, str(cut))
    cut.unlink()
    nan = d / "high" / "nan.wav"
    sf.write(nan, np.full(2000, np.nan), 44100, subtype="FLOAT")
    _fails([*train, str(d)], 2, str(nan), "NaN")
    assert not m.exists()
    nan.unlink()
    _fails([*train, str(d), "--no-resample"], 2, "not sampled at 44100 Hz")
    assert not m.exists()


def test_sessions_or_clips_one_or_the_other(data: Path, tmp_path: Path) -> None:
    m = tmp_path / "m.h5"
    clips = str(data / "train")
    some_file = data / "train" / "README.txt"
    _fails(["classify", "audio", "train", "-o", str(m)], 2, "SESSION", "--clips")
    _fails(["classify", "audio", "train", str(some_file), "--clips", clips, "-o", str(m)], 2, "not both")
    for flag, value in (
        ("--labels", str(some_file)),
        ("--channel", "audio_state"),
        ("--exclude", "low"),
        ("--relabel", "low=bass"),
    ):
        _fails(["classify", "audio", "train", "--clips", clips, "-o", str(m), flag, value], 2, flag, "--clips")
    _fails(["classify", "audio", "train", str(some_file), "-o", str(m), "--mix-stereo"], 2, "--mix-stereo")
    assert not m.exists()
    _ok(["classify", "audio", "train", "--clips", clips, "-o", str(m)])
    _fails(["classify", "audio", "eval", str(m)], 2, "SESSION", "--clips")
    _fails(["classify", "audio", "eval", str(m), "--clips", clips, "--cv"], 2, "--cv")
    _fails(["classify", "audio", "eval", str(m), str(some_file), "--clips", clips], 2, "not both")
    report = tmp_path / "r.json"
    _fails(["classify", "audio", "eval", str(m), "--clips", str(tmp_path / "nowhere"), "--save", str(report)], 3)
    assert not report.exists()
