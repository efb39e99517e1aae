"""Peak memory of ingest, audio classification and the session plot does not grow with the
recording: a 4 min and an 8 min audio track (42 MB of float32 samples more) through the
commands in fresh processes, peak resident memory compared (slow: about 30 s). Both are
longer than one group of 16,384 audio frames (3.2 min), what the classifier holds at once."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from lmaps.formats.model_file import write_model
from lmaps.formats.provenance import Provenance
from lmaps.sensing.classifiers import AudioClassifier
from lmaps.sensing.timeline import Intervals
from lmaps.types import AudioLog

pytestmark = pytest.mark.slow
RATE = 44100
T0 = 1_700_000_000_000_000_000
PEAK = "import resource, sys; from lmaps.cli.main import run\ntry:\n    run()\nfinally:\n" \
       "    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)"


def wav(path: Path, seconds: int) -> None:
    """Noise with a tone that changes every 5 s, written in 1 s blocks."""
    rng = np.random.default_rng(seconds)
    with sf.SoundFile(path, "w", RATE, 1, "PCM_16") as f:
        for s in range(seconds):
            t = np.arange(RATE) / RATE
            f.write((0.2 * np.sin(2 * np.pi * (400 + 1500 * (s // 5 % 2)) * t)
                     + 0.02 * rng.standard_normal(RATE)).astype(np.float32))
    path.with_name(path.name + ".json").write_text(json.dumps({"t0_ns": T0}))


def peak_kib(*argv: str) -> int:
    done = subprocess.run([sys.executable, "-c", PEAK, *argv], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    return int(done.stderr.strip().splitlines()[-1])


def test_peak_memory_does_not_grow_with_the_audio_track(tmp_path: Path) -> None:
    t = np.arange(5 * RATE) / RATE
    x = np.concatenate([0.2 * np.sin(2 * np.pi * 400 * t), 0.2 * np.sin(2 * np.pi * 1900 * t)]).astype(np.float32)
    mid = T0 + 5 * 10**9
    clf, _ = AudioClassifier.train([AudioLog(x, RATE, T0)], [Intervals(
        np.array([T0, mid]), np.array([mid, mid + 5 * 10**9]), np.array([0, 1], np.int16), ("low", "high"))])
    model = tmp_path / "audio.h5"
    write_model(model, clf, Provenance(command_line="test"))
    peaks: dict[int, list[int]] = {}
    for seconds in (240, 480):
        w, s = tmp_path / f"a{seconds}.wav", tmp_path / f"s{seconds}.h5"
        wav(w, seconds)
        peaks[seconds] = [
            peak_kib("ingest", str(w), "-o", str(s)),
            peak_kib("classify", "audio", "apply", str(model), str(s), "-o", str(tmp_path / f"c{seconds}.h5")),
            peak_kib("session", "plot", str(s), "-o", str(tmp_path / f"p{seconds}.png")),
        ]
    grown = [(b - a) / 1024 for a, b in zip(peaks[240], peaks[480], strict=True)]
    # the whole track would be 85 MB of float32 at 8 min (42 MB more than at 4 min), plus copies
    assert max(grown) < 10, f"peak resident memory grew by {grown} MB from 4 to 8 min"
