"""Session figures: |F|, |torque|, the audio level and label timelines against time.

Stacked panels share one time axis, in seconds from ``t0_ns`` (the session's first sample;
the axis label gives that origin on the recordings' clock). Label timelines (a session's
label topic, classifier outputs, a truth channel) are rows of coloured bands, one colour per
label name in every row, with one legend naming each colour shown.

The audio may be an :class:`~lmaps.types.AudioLog` or a track read in blocks (a session's
:class:`~lmaps.formats.session.AudioTrack`): its level is computed block by block, the same
numbers as over the whole track. Likewise the force: a ForceLog or any :class:`ForceBlocks`
(its length and its samples as ForceLog blocks), drawn as the same min/max envelope.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeAlias

import numpy as np
from numpy.typing import NDArray

from lmaps.formats.figures import name_colours, pyplot, save_png
from lmaps.sensing.features import AudioSource, audio_blocks, audio_length
from lmaps.sensing.timeline import Intervals, Timeline
from lmaps.types import AudioLog, ForceLog

__all__ = [
    "AUDIO_WINDOW_S",
    "Band",
    "audio_level_db",
    "session_figure",
    "session_png",
    "time_origin_text",
    "timeline_intervals",
]

AUDIO_WINDOW_S = 0.1
_FLOOR_DB = -120.0  # the level of digital silence (RMS 1e-6 of full scale)
_MAX_POINTS = 20_000  # per curve; longer ones are drawn as a min/max envelope


@dataclass(frozen=True)
class Band:
    """One row of coloured bands: ``intervals`` (ns on the recordings' clock) named ``name``."""

    name: str
    intervals: Intervals


def timeline_intervals(tl: Timeline, end_ns: int | None = None) -> Intervals:
    """A classifier timeline as intervals: each result holds until the next one, the last
    until ``end_ns`` (default: one median spacing after it); equal neighbours merged."""
    t = tl.t_ns
    if end_ns is None:
        step = int(np.median(np.diff(t))) if t.size > 1 else 0
        end_ns = int(t[-1]) + step if t.size else 0
    end = max(int(end_ns), int(t[-1])) if t.size else int(end_ns)
    return Intervals.from_runs(t, tl.codes, end, tl.names)


def _window_power(x: NDArray[np.floating], n: int) -> NDArray[np.float64]:
    k = x.size // n
    w = x[: k * n].reshape(k, n)
    power: NDArray[np.float64] = np.einsum("ij,ij->i", w, w, dtype=np.float64) / n
    return power


def audio_level_db(audio: AudioSource, window_s: float = AUDIO_WINDOW_S,
                   block: int = 1 << 18) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The RMS level of consecutive windows of ``window_s`` seconds, in dB relative to full
    scale (floor -120 dB): (K,) window centres (ns) and (K,) levels. The tail shorter than a
    window is left out. A track read in blocks (``block`` samples at a time for an AudioLog)
    is carried over block edges: the same windows and numbers as over the whole track."""
    n = max(1, round(window_s * audio.sample_rate))
    if isinstance(audio, AudioLog) and audio.samples.size <= block:
        power = _window_power(audio.samples, n)
    else:
        parts: list[NDArray[np.float64]] = []
        rest: NDArray[np.floating] = np.zeros(0, np.float32)
        for b in audio_blocks(audio, block):
            x = np.concatenate([rest, b]) if rest.size else b
            k = x.size // n
            if k:
                parts.append(_window_power(x[: k * n], n))
            rest = x[k * n:].copy()
        power = np.concatenate(parts) if parts else np.zeros(0)
    k = power.size
    db = 10.0 * np.log10(np.maximum(power, 10.0 ** (_FLOOR_DB / 10.0)))
    centre_ns = audio.t0_ns + ((np.arange(k, dtype=np.int64) * n + n // 2) * 1_000_000_000) // audio.sample_rate
    return centre_ns.astype(np.int64), db


class ForceBlocks(Protocol):
    """A force stream read block by block."""

    @property
    def length(self) -> int: ...

    def blocks(self) -> Iterable[ForceLog]:
        """The samples in order, as ForceLog blocks of any sizes."""
        ...


ForceSource: TypeAlias = ForceLog | ForceBlocks


def _force_length(force: ForceSource) -> int:
    return int(force.t_ns.size) if isinstance(force, ForceLog) else int(force.length)


def force_curves(force: ForceSource, t0_ns: int) -> tuple[tuple[NDArray[np.float64], NDArray[np.float64]],
                                                          tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """The |F| and |torque| curves drawn (s from ``t0_ns``, N and N·m): every sample, or for
    more than ``_MAX_POINTS`` the min/max envelope of bins of equal count; a stream read in
    blocks gives the same bins and numbers (each bin's mean time, min and max depend on its
    own samples only)."""
    if isinstance(force, ForceLog):
        t = _seconds(force.t_ns, t0_ns)
        return (_envelope(t, np.linalg.norm(force.force, axis=1)),
                _envelope(t, np.linalg.norm(force.torque, axis=1)))
    n = force.length
    per = 1 if n <= _MAX_POINTS else int(np.ceil(n / (_MAX_POINTS // 2)))
    whole = n // per * per  # the tail shorter than a bin is left out, as by _envelope
    bins = max(1, (1 << 16) // per)
    parts: list[tuple[NDArray[np.float64], ...]] = []
    held: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]] = []
    n_held = done = 0

    def flush(rows: int) -> None:
        nonlocal held, n_held, done
        t = np.concatenate([h[0] for h in held])
        f = np.concatenate([h[1] for h in held])
        tq = np.concatenate([h[2] for h in held])
        rows = min(rows, whole - done)
        if rows > 0:
            if per == 1:
                parts.append((t[:rows], f[:rows], tq[:rows]))
            else:
                tt, ff = _envelope_bins(t[:rows], f[:rows], per)
                parts.append((tt, ff, _envelope_bins(t[:rows], tq[:rows], per)[1]))
        done += max(rows, 0)
        rest = max(rows, 0)
        held = [(t[rest:], f[rest:], tq[rest:])] if t.size > rest else []
        n_held = t.size - rest

    for b in force.blocks():
        held.append((_seconds(b.t_ns, t0_ns), np.linalg.norm(b.force, axis=1), np.linalg.norm(b.torque, axis=1)))
        n_held += b.t_ns.size
        if n_held >= bins * per:
            flush(n_held // per * per)
    if held:
        flush(n_held // per * per)
    if not parts:
        z = np.zeros(0)
        return (z, z), (z, z)
    t_all = np.concatenate([p[0] for p in parts])
    return (t_all, np.concatenate([p[1] for p in parts])), (t_all, np.concatenate([p[2] for p in parts]))


def _envelope_bins(t: NDArray[np.float64], y: NDArray[np.float64], per: int
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    k = t.size // per
    tb = t[: k * per].reshape(k, per)
    yb = y[: k * per].reshape(k, per)
    tt = np.repeat(tb.mean(axis=1), 2)
    yy = np.column_stack((yb.min(axis=1), yb.max(axis=1))).ravel()
    return tt, yy


def time_origin_text(t0_ns: int) -> str:
    """``t0_ns`` for an axis label: seconds on the recordings' clock, and UTC when it is an
    epoch time (after 1973)."""
    text = f"{t0_ns // 1_000_000_000}.{(t0_ns % 1_000_000_000) // 1_000_000:03d} s"
    if t0_ns > 10**17:
        utc = dt.datetime.fromtimestamp(t0_ns // 1_000_000_000, dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
        text += f" ({utc})"
    return text


def _envelope(t: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """At most ``_MAX_POINTS`` points: per bin of equal count its minimum and maximum, so
    that peaks survive (plain decimation would drop them)."""
    if t.size <= _MAX_POINTS:
        return t, y
    return _envelope_bins(t, y, int(np.ceil(t.size / (_MAX_POINTS // 2))))


def _seconds(t_ns: NDArray[np.int64], t0_ns: int) -> NDArray[np.float64]:
    return (np.asarray(t_ns, dtype=np.int64) - np.int64(t0_ns)).astype(np.float64) / 1e9


def _bands(ax: Any, bands: Sequence[Band], t0_ns: int) -> list[str]:
    """Draw each band row (top to bottom in the given order); the names shown, in order."""
    colours = name_colours(n for b in bands for n in b.intervals.names)
    shown: list[str] = []
    for row, band in enumerate(bands):
        y = len(bands) - 1 - row
        iv = band.intervals
        start = _seconds(iv.t_start_ns, t0_ns)
        width = _seconds(iv.t_end_ns, t0_ns) - start
        for code in np.unique(iv.codes).tolist():
            sel = iv.codes == code
            name = iv.names[code]
            ax.broken_barh(np.column_stack((start[sel], width[sel])), (y - 0.4, 0.8),
                           facecolors=colours[name], edgecolors="none")
            if name not in shown:
                shown.append(name)
    ax.set_yticks(range(len(bands)), [b.name for b in reversed(bands)], fontsize=8)
    ax.set_ylim(-0.6, len(bands) - 0.4)
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=colours[n], label=n) for n in shown]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False,
              title="labels", title_fontsize=8, borderaxespad=0.0)
    return shown


def session_figure(
    *,
    t0_ns: int,
    force: ForceSource | None = None,
    audio: AudioSource | None = None,
    bands: Sequence[Band] = (),
    title: str = "",
) -> Any:
    """Stacked panels sharing the time axis (s from ``t0_ns``): |F| (N) and |torque| (N·m)
    when ``force`` is given, the audio level (dB RMS over 0.1 s windows) when ``audio`` is,
    and one panel of band rows when ``bands`` are. Raises ValueError when there is nothing
    to draw."""
    plt = pyplot()
    kinds = (["force", "torque"] if force is not None and _force_length(force) else []) + (
        ["audio"] if audio is not None and audio_length(audio) else []) + (["bands"] if bands else [])
    if not kinds:
        raise ValueError("nothing to plot: no force, audio or label timeline")
    ratios = [1.0 if k != "bands" else 0.35 + 0.3 * len(bands) for k in kinds]
    fig, axes = plt.subplots(len(kinds), 1, sharex=True, figsize=(10, 1.7 * sum(ratios) + 1.0),
                             height_ratios=ratios, layout="constrained", squeeze=False)
    curves = None
    for ax, kind in zip(axes[:, 0], kinds, strict=True):
        if kind in ("force", "torque"):
            assert force is not None
            if curves is None:
                curves = force_curves(force, t0_ns)
            t, y = curves[0] if kind == "force" else curves[1]
            ax.plot(t, y, lw=0.6, color="tab:blue" if kind == "force" else "tab:purple",
                    label="|F|" if kind == "force" else "|torque|")
            ax.set_ylabel("|F| (N)" if kind == "force" else "|torque| (N·m)", fontsize=9)
        elif kind == "audio":
            assert audio is not None
            t_ns, db = audio_level_db(audio)
            t, y = _envelope(_seconds(t_ns, t0_ns), db)
            ax.plot(t, y, lw=0.6, color="tab:green", label=f"RMS over {AUDIO_WINDOW_S:g} s")
            ax.set_ylabel("audio level\n(dB re full scale)", fontsize=9)
        else:
            _bands(ax, bands, t0_ns)
        if kind != "bands":
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False, borderaxespad=0.0)
            ax.grid(True, lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=8)
    axes[-1, 0].set_xlabel(f"time (s from the session's first sample, t0 = {time_origin_text(t0_ns)} "
                           "on the recordings' clock)", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def session_png(path: str | Path, *, t0_ns: int, force: ForceSource | None = None, audio: AudioSource | None = None,
                bands: Sequence[Band] = (), title: str = "", description: str = "") -> Path:
    """Write :func:`session_figure` as a PNG."""
    fig = session_figure(t0_ns=t0_ns, force=force, audio=audio, bands=bands, title=title)
    return save_png(fig, path, description)
