"""Corruption cases: which file, which damage, and how to make the damaged copy.

A :class:`Case` is small and picklable (it names a base input and a mutation); the damaged
copy is made at test time in a fresh folder by :func:`materialise`. Base inputs are the
shipped sample recordings (``sample_data``) and small recordings written here with rosbags'
and soundfile's own writers (built once per session by ``conftest.bases``).

Mutations: ``trunc:N`` (keep the first N bytes, as ``head -c N``), ``flip:SEED:K`` (XOR K
bytes at seeded positions with seeded non-zero values), ``empty`` (zero-length file) and
``dir`` (an empty folder where the file should be). For a rosbag2 folder the mutation hits
one member file (``target``): the storage file or ``metadata.yaml``.
"""

from __future__ import annotations

import itertools
import random
import shutil
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_data"
MCAP_SAMPLES = ("pivot", "compliance", "milling-brownian", "milling-raster")


@dataclass(frozen=True)
class Case:
    """kind: file kind (mcap, rosbag2-sqlite, rosbag2-mcap, rosbag1, wav, flac); base: the
    base input's name; target: the member file of a folder input ("" for a file input);
    mutation: as in the module docstring."""

    kind: str
    base: str
    mutation: str
    target: str = ""

    @property
    def checked(self) -> bool:
        """False for a byte flip in a file without checksums (WAV, ROS 1 bag, SQLite rosbag2,
        metadata.yaml, and the MCAP files rosbags writes: no chunk, data or summary CRC, no
        compression): a flip there can make another valid file, which no reader can tell.
        The sample MCAP files have CRCs and FLAC frames have CRC-16s."""
        if not self.mutation.startswith("flip"):
            return True
        return self.kind in ("mcap", "flac")

    @property
    def id(self) -> str:
        where = f"{self.base}/{self.target}" if self.target else self.base
        return f"{self.kind}:{where}:{self.mutation}"


@cache
def mcap_boundaries(path: Path) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(every top-level record start and the end of file, the chunk record starts) of an MCAP
    file, in bytes, found with the mcap library's record reader."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    starts: list[int] = []
    chunks: list[int] = []
    with path.open("rb") as fh:
        reader = StreamReader(fh, emit_chunks=True, skip_magic=False)
        pos = fh.tell()
        for rec in reader.records:
            starts.append(pos)
            if isinstance(rec, Chunk):
                chunks.append(pos)
            pos = fh.tell()
    starts.append(path.stat().st_size)
    return tuple(starts), tuple(chunks)


def mcap_truncations(path: Path, between: int = 1, seed: int = 0) -> list[int]:
    """Offsets to cut at: a few inside the magic and header, every record boundary and one
    inside its 9-byte record header, and ``between`` seeded offsets inside each record
    (chunks included)."""
    starts, _ = mcap_boundaries(path)
    size = starts[-1]
    rng = random.Random(seed)
    out = {0, 1, 4, 7, 9, 12}
    for a, b in itertools.pairwise(starts):
        out.update((a, a + 5))
        if b - a > 2:
            out.update(rng.randrange(a + 1, b - 1) for _ in range(between))
    out.update((size - 1, size - 8, size - 9))
    return sorted(o for o in out if 0 <= o < size)


def fraction_truncations(n: int = 24) -> list[str]:
    """Cuts for files whose records are not enumerated (built at test time, sizes unknown
    when the tests are collected): the header bytes (``trunc:N``), ``n`` evenly spread
    fractions of the size (``trunc@PERMILLE``) and the last bytes (``trunc-N``)."""
    out = [f"trunc:{b}" for b in (1, 4, 8, 12, 16, 24, 32, 44, 64, 128, 512)]
    out += [f"trunc@{1000 * k // n}" for k in range(1, n)]
    return [*out, "trunc-16", "trunc-2", "trunc-1"]


def flip_bytes(data: bytearray, seed: int, k: int, regions: list[tuple[int, int]] | None = None) -> None:
    """XOR ``k`` bytes with non-zero values; positions uniform over ``regions`` (each region
    picked with equal chance, so that small records are hit as often as big chunks)."""
    rng = random.Random(seed)
    spans = regions or [(0, len(data))]
    for _ in range(k):
        a, b = spans[rng.randrange(len(spans))]
        if b <= a:
            continue
        pos = rng.randrange(a, b)
        data[pos] ^= rng.randrange(1, 256)


def _regions(path: Path, kind: str) -> list[tuple[int, int]] | None:
    if kind == "mcap" or path.suffix == ".mcap":
        starts, _ = mcap_boundaries(path)
        return list(itertools.pairwise(starts))
    return None


def mutate(src: Path, dst: Path, case: Case) -> None:
    """Write the damaged copy of file ``src`` at ``dst`` (``src`` is left alone)."""
    m = case.mutation
    if m == "empty":
        dst.write_bytes(b"")
    elif m == "dir":
        dst.mkdir()
    elif m == "missing":
        pass
    elif m.startswith("trunc"):
        size = src.stat().st_size
        n = (int(m[6:]) if m[5] == ":" else size * int(m[6:]) // 1000 if m[5] == "@"
             else size - int(m[6:]))
        with src.open("rb") as fh:
            dst.write_bytes(fh.read(n))
    elif m.startswith("flip:"):
        _, seed, k = m.split(":")
        data = bytearray(src.read_bytes())
        flip_bytes(data, int(seed), int(k), _regions(src, case.kind))
        dst.write_bytes(bytes(data))
    else:
        raise ValueError(f"unknown mutation {m!r}")


def materialise(case: Case, base: Path, folder: Path) -> Path:
    """The damaged input of ``case`` inside ``folder``: a copy of ``base`` (file or rosbag2
    folder, with an audio file's companion ``.json``) with the mutation applied."""
    if base.is_dir():
        dst = folder / base.name
        shutil.copytree(base, dst)
        member = dst / case.target
        if member.is_dir():
            shutil.rmtree(member)
        else:
            member.unlink()
        mutate(base / case.target, member, case)
        return dst
    dst = folder / base.name
    companion = base.with_name(base.name + ".json")
    if companion.is_file():
        shutil.copy(companion, folder / companion.name)
    mutate(base, dst, case)
    return dst


# -- the case lists --------------------------------------------------------------------------

def _common(kind: str, base: str, target: str = "", flips: int = 12) -> list[Case]:
    out = [Case(kind, base, "empty", target), Case(kind, base, "dir", target)]
    out += [Case(kind, base, m, target) for m in fraction_truncations()]
    out += [Case(kind, base, f"flip:{s}:{k}", target) for s in range(flips) for k in (1, 8)]
    return out


#: The built bases: name -> members of a folder ("" for a file input).
BUILT = {"flac": ("",), "wav": ("",), "rosbag1": ("",),
         "rosbag2-sqlite": ("metadata.yaml", "bag.db3"), "rosbag2-mcap": ("metadata.yaml", "bag.mcap")}


def all_cases() -> list[Case]:
    """Every case."""
    out: list[Case] = []
    for name in MCAP_SAMPLES:
        path = SAMPLES / name / "recording.mcap"
        out += [Case("mcap", name, "empty"), Case("mcap", name, "dir")]
        out += [Case("mcap", name, f"trunc:{n}") for n in mcap_truncations(path)]
        out += [Case("mcap", name, f"flip:{s}:{k}") for s in range(16) for k in (1, 3)]
    for kind, base in (("flac", "flac"), ("wav", "wav"), ("rosbag1", "rosbag1")):
        out += _common(kind, base)
    for kind in ("rosbag2-sqlite", "rosbag2-mcap"):
        for member in BUILT[kind]:
            if member == "metadata.yaml":
                out += [Case(kind, kind, m, member) for m in ("empty", "dir", "missing",
                                                              "trunc:40", "trunc:200")]
                out += [Case(kind, kind, f"flip:{s}:1", member) for s in range(8)]
            else:
                out += [*_common(kind, kind, member), Case(kind, kind, "missing", member)]
    return out


def default_sample(cases: list[Case], n: int = 30, seed: int = 12) -> list[Case]:
    """A seeded sample for the default suite: the issue's reported offsets of the biggest
    sample recording, one empty file and one folder per kind, and ``n`` drawn at random
    (smaller inputs preferred: the default suite stays fast)."""
    raster = SAMPLES / "milling-raster" / "recording.mcap"
    starts, chunks = mcap_boundaries(raster)
    picked = [Case("mcap", "milling-raster", f"trunc:{n}") for n in
              (300_000, 700_000, chunks[1], starts[-1] - 1)]
    kinds = sorted({c.kind for c in cases})
    for k in kinds:
        picked += [c for c in cases if c.kind == k and c.mutation in ("empty", "dir")][:2]
    rng = random.Random(seed)
    rest = [c for c in cases if c not in picked and c.base != "milling-raster"]
    picked += rng.sample(rest, min(n, len(rest)))
    return picked


def audio_wav(path: Path, seconds: float = 2.0, rate: int = 16_000) -> None:
    """A mono PCM_16 WAV of a chirp, with a companion ``.json`` start time."""
    import soundfile as sf

    t = np.arange(int(seconds * rate)) / rate
    sf.write(str(path), 0.3 * np.sin(2 * np.pi * (200 + 400 * t) * t), rate, subtype="PCM_16")
    path.with_name(path.name + ".json").write_text('{"t0_ns": 1700000000000000000}')
