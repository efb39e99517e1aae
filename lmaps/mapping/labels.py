"""Label tables: codes, names and ranks of the hierarchy.

Code 0 is always *unknown* (C?) and code 1 always *empty* (C0); every further code is a
subtype of occupied space C+. The rank orders the hierarchy used by the simulated sensor and
by fusion (higher dominates). The default table is the paper's: CB > CD > C0 > C?.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lmaps.errors import LabelError

UNKNOWN = 0
EMPTY = 1


@dataclass(frozen=True)
class LabelTable:
    """names[code] and ranks[code]; codes are 0..n-1, stored as uint8 in maps."""

    names: tuple[str, ...]
    ranks: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.ranks):
            raise LabelError(f"{len(self.names)} label names but {len(self.ranks)} ranks")
        if len(self.names) < 2 or len(self.names) > 255:
            raise LabelError(f"a label table needs 2..255 labels, got {len(self.names)}")
        if len(set(self.names)) != len(self.names):
            raise LabelError(f"label names must be unique, got {self.names}")
        r = self.ranks
        if not r[UNKNOWN] < r[EMPTY] < min(r[2:], default=r[EMPTY] + 1):
            raise LabelError(
                "ranks must order unknown < empty < every occupied label, got "
                + ", ".join(f"{n}={k}" for n, k in zip(self.names, self.ranks, strict=True))
            )
        if len(set(r)) != len(r):
            raise LabelError(f"ranks must be distinct so that dominance is defined, got {r}")

    @classmethod
    def default(cls) -> LabelTable:
        """unknown C?, empty C0, bone CB, dura CD with CB > CD > C0 > C?."""
        return cls(("unknown", "empty", "bone", "dura"), (0, 1, 3, 2))

    @classmethod
    def from_occupied(cls, occupied: list[str]) -> LabelTable:
        """unknown, empty, then the occupied subtypes from most to least dominant."""
        n = len(occupied)
        return cls(("unknown", "empty", *occupied), (0, 1, *range(n + 1, 1, -1)))

    def __len__(self) -> int:
        return len(self.names)

    def code(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise LabelError(f"label {name!r} is not in the table {list(self.names)}") from None

    def rank_array(self) -> NDArray[np.int64]:
        return np.asarray(self.ranks, dtype=np.int64)

    def check_codes(self, codes: ArrayLike, what: str = "labels") -> NDArray[np.uint8]:
        """Validate label codes against the table; returns them as uint8."""
        c = np.asarray(codes)
        if c.size and (not np.issubdtype(c.dtype, np.integer) or c.min() < 0 or c.max() >= len(self)):
            bad = c[(c < 0) | (c >= len(self))] if np.issubdtype(c.dtype, np.integer) else c
            raise LabelError(f"{what}: code {bad.flat[0]} is not in the label table {list(self.names)}")
        return c.astype(np.uint8)

    def dominant(self, codes: ArrayLike) -> int:
        """The highest-ranked code among ``codes`` (unknown for none)."""
        c = np.asarray(codes, dtype=np.int64)
        if c.size == 0:
            return UNKNOWN
        ranks = self.rank_array()
        return int(c[np.argmax(ranks[c])])

    def by_rank(self) -> NDArray[np.int64]:
        """Codes ordered by rank: lookup table ``rank position -> code``."""
        return np.argsort(self.rank_array(), kind="stable")
