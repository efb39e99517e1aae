"""A folder of labelled audio clips, the common dataset layout: ``DIR/<class>/<clip>.wav|.flac``.

Each sub-folder of ``DIR`` is a class, named by the folder; each WAV or FLAC file directly
inside it (suffixes ``.wav``, ``.wave``, ``.flac`` in any case) is a clip of that class.
Everything else is left out: hidden files and folders (names starting with ``.``) silently,
other files (a README, a ``meta.csv``, companion ``.json`` files) and folders nested in a
class folder (not searched) counted in :attr:`ClipSet.ignored`. Classes are in the sorted
order of their folder names, clips in the sorted order of their file names, so a folder
always reads the same.

Every clip is read whole through soundfile, as float64, then:

- multi-channel clips are refused (the clips named), or with ``mix_stereo`` mixed to mono
  as the mean of their channels;
- clips at another sample rate are resampled to the target rate with
  ``scipy.signal.resample_poly`` (up and down factors from the rates' greatest common
  divisor, as :func:`lmaps.sensing.features.prepare_audio` resamples a session's track), or
  with ``resample=False`` refused (the clips named);
- the samples are kept as float32 (full scale 1.0, the :class:`~lmaps.types.AudioLog`
  convention), all in memory: ten minutes of clips at 44.1 kHz are about 100 MB.

Bad input, one line each: ``DIR`` missing or not a folder, an unreadable, truncated or
non-PCM clip (:class:`~lmaps.errors.FormatError`, exit 3, naming the file); no class
folder, a class folder without clips, a folder named ``unknown`` (the name of rejected
results), multi-channel clips, clips shorter than ``min_samples`` at the target rate (one
frame of the features: nothing to classify) or NaN/inf samples
(:class:`~lmaps.errors.InputError`, exit 2, naming the folder or up to
:data:`MAX_NAMED` clips and how many more). The headers of every clip are checked before any
clip's samples are read.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import FormatError, InputError
from lmaps.formats.audio_file import LINEAR, AudioInfo, audio_info
from lmaps.sensing.features import resample_factors, resampled_length
from lmaps.types import AudioLog

__all__ = [
    "CLIP_SUFFIXES",
    "MAX_NAMED",
    "Clip",
    "ClipSet",
    "list_clips",
    "read_clips",
    "resample_clip",
]

CLIP_SUFFIXES = (".wav", ".wave", ".flac")
#: clips named in one error message (then "and N more")
MAX_NAMED = 5
#: the class name a folder may not have: the label of rejected results in every timeline
RESERVED_CLASS = "unknown"


@dataclass(frozen=True)
class Clip:
    """One clip: its file, class (the folder's name), mono samples at ``sample_rate``.

    samples : (N,) float32, full scale 1.0, mono (mixed when the file had more channels)
    source_rate, channels : the file's sample rate and channel count
    """

    path: Path
    label: str
    samples: NDArray[np.float32]
    sample_rate: int
    source_rate: int
    channels: int

    def audio_log(self) -> AudioLog:
        """The clip as a track starting at t = 0."""
        return AudioLog(self.samples, self.sample_rate, 0)

    @property
    def resampled(self) -> bool:
        return self.source_rate != self.sample_rate

    @property
    def mixed(self) -> bool:
        return self.channels > 1


@dataclass(frozen=True)
class ClipSet:
    """The clips of a folder: ``classes`` in folder-name order, ``clips`` class by class;
    ``ignored``: the files and nested folders inside that are not clips (hidden ones aside)."""

    root: Path
    classes: tuple[str, ...]
    clips: tuple[Clip, ...]
    ignored: tuple[Path, ...]

    def counts(self) -> dict[str, int]:
        """Clips per class, every class listed."""
        out = dict.fromkeys(self.classes, 0)
        for c in self.clips:
            out[c.label] += 1
        return out


def _hidden(p: Path) -> bool:
    return p.name.startswith(".")


def _is_clip(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in CLIP_SUFFIXES


def list_clips(root: str | Path) -> tuple[tuple[tuple[str, tuple[Path, ...]], ...], tuple[Path, ...]]:
    """((class, clip paths) per class folder, in sorted order; the ignored paths), without
    reading any clip. Refuses a missing ``root``, a folder without class folders and a class
    folder without clips."""
    root = Path(root)
    if not root.exists():
        raise FormatError(f"{root}: no such folder of clips")
    if not root.is_dir():
        raise FormatError(f"{root}: not a folder; give a folder of class folders (DIR/<class>/*.wav|*.flac)")
    entries = sorted((p for p in root.iterdir() if not _hidden(p)), key=lambda p: p.name)
    folders = [p for p in entries if p.is_dir()]
    ignored = [p for p in entries if not p.is_dir()]
    if not folders:
        raise InputError(
            f"{root}: no class folders; expected one sub-folder per class holding its "
            "WAV/FLAC clips (DIR/<class>/*.wav|*.flac)"
        )
    out = []
    for folder in folders:
        if folder.name == RESERVED_CLASS:
            raise InputError(
                f"{folder}: '{RESERVED_CLASS}' is the label of rejected results, not a class name; rename the folder"
            )
        inside = sorted((p for p in folder.iterdir() if not _hidden(p)), key=lambda p: p.name)
        clips = tuple(p for p in inside if _is_clip(p))
        ignored += [p for p in inside if not _is_clip(p)]
        if not clips:
            raise InputError(
                f"{folder}: class '{folder.name}' has no clips ({', '.join(CLIP_SUFFIXES)} files directly inside it)"
            )
        out.append((folder.name, clips))
    return tuple(out), tuple(ignored)


def resample_clip(x: NDArray[np.floating], rate: int, target: int) -> NDArray[np.float64]:
    """``x`` (N,) sampled at ``rate`` resampled to ``target`` with ``resample_poly`` (up and
    down from the rates' greatest common divisor); a copy as float64 when the rates agree."""
    y = np.asarray(x, dtype=np.float64)
    if rate == target:
        return y.copy()
    from scipy.signal import resample_poly

    out: NDArray[np.float64] = np.asarray(resample_poly(y, *resample_factors(rate, target)), dtype=np.float64)
    return out


def _named(paths: Sequence[Path], what: str) -> str:
    """``N clips <what>: a, b, c and 2 more`` (at most MAX_NAMED named)."""
    shown = ", ".join(str(p) for p in paths[:MAX_NAMED])
    more = f" and {len(paths) - MAX_NAMED} more" if len(paths) > MAX_NAMED else ""
    return f"{len(paths)} clip{'s' if len(paths) != 1 else ''} {what}: {shown}{more}"


def _check_headers(infos: Sequence[AudioInfo], target: int, min_samples: int, mix_stereo: bool, resample: bool) -> None:
    for i in infos:
        if i.subtype not in LINEAR:
            raise FormatError(
                f"{i.path}: audio subtype {i.subtype} is not linear PCM or float; "
                "convert it (e.g. to PCM_16 WAV or FLAC)"
            )
    multi = [i.path for i in infos if i.channels > 1]
    if multi and not mix_stereo:
        raise InputError(
            _named(multi, "with more than one channel, expected mono")
            + "; give --mix-stereo to mix each to mono (the mean of its channels)"
        )
    other = [i.path for i in infos if i.sample_rate != target]
    if other and not resample:
        raise InputError(
            _named(other, f"not sampled at {target} Hz") + "; resample them, or train with --resample (the default)"
        )
    short = [i.path for i in infos if resampled_length(i.frames, i.sample_rate, target) < min_samples]
    if short:
        raise InputError(
            _named(short, f"shorter than one frame ({min_samples} samples at {target} Hz)")
            + "; remove them (or train with a shorter --frame)"
        )


def _read(info: AudioInfo) -> NDArray[np.float64]:
    """The clip's (frames, channels) samples, every frame its header states."""
    import soundfile as sf

    try:
        x, _ = sf.read(str(info.path), dtype="float64", always_2d=True)
    except (RuntimeError, sf.LibsndfileError) as err:
        raise FormatError(f"{info.path}: truncated or damaged, not readable ({str(err).strip()})") from err
    if x.shape[0] < info.frames:
        raise FormatError(
            f"{info.path}: truncated: {x.shape[0]} of the {info.frames} frames its header gives are readable"
        )
    out: NDArray[np.float64] = x[: info.frames]
    return out


def read_clips(
    root: str | Path, sample_rate: int, *, min_samples: int = 1, mix_stereo: bool = False, resample: bool = True
) -> ClipSet:
    """Every clip of ``root`` (``DIR/<class>/*.wav|*.flac``), mono at ``sample_rate``.

    min_samples : the fewest samples a clip may have at ``sample_rate`` (a frame of the
    features); mix_stereo : mix multi-channel clips to mono (else refuse them); resample :
    resample other rates (else refuse them).
    """
    root = Path(root)
    if sample_rate <= 0:
        raise InputError(f"sample rate must be positive, got {sample_rate}")
    listing, ignored = list_clips(root)
    infos = [(label, audio_info(p)) for label, paths in listing for p in paths]
    _check_headers([i for _, i in infos], sample_rate, min_samples, mix_stereo, resample)
    clips = []
    bad: list[Path] = []
    for label, info in infos:
        x = _read(info)
        if not np.isfinite(x).all():
            bad.append(info.path)
            continue
        mono = x[:, 0] if x.shape[1] == 1 else x.mean(axis=1)
        y = resample_clip(mono, info.sample_rate, sample_rate).astype(np.float32)
        clips.append(Clip(info.path, label, y, sample_rate, info.sample_rate, info.channels))
    if bad:
        raise InputError(_named(bad, "with NaN or inf samples"))
    return ClipSet(root, tuple(label for label, _ in listing), tuple(clips), ignored)
