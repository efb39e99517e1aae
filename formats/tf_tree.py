"""A tf tree gathered from TFMessage topics (``/tf`` and ``/tf_static``), queried for one pair.

Each edge ``parent -> child`` holds a time series (dynamic) or one transform (static). The
pose of ``child`` in ``parent`` is composed along the tree path through the common ancestor,
inverting the edges walked upwards from ``parent``; dynamic edges are interpolated (linear
translation, slerp rotation) at the union of their stamps within the time range all of them
cover. Translations keep the unit they were added in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lmaps.errors import InputError
from lmaps.transforms import compose, interpolate, invert, normalise_quaternions


@dataclass(frozen=True)
class Edge:
    """One transform of ``child`` in ``parent``; t_ns (N,) sorted unique, p (N,3), q (N,4)."""

    parent: str
    child: str
    t_ns: NDArray[np.int64]
    p: NDArray[np.float64]
    q: NDArray[np.float64]
    static: bool


class TfTree:
    """Collects transforms, then answers ``lookup(parent, child)``."""

    def __init__(self) -> None:
        self._parts: dict[str, list[tuple[str, int, tuple[float, ...], bool]]] = {}
        self.conflicts: list[str] = []
        self._edges: dict[str, Edge] | None = None

    def add(self, parent: str, child: str, t_ns: int, p: tuple[float, float, float],
            q: tuple[float, float, float, float], static: bool) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        rows = self._parts.setdefault(child, [])
        if rows and rows[0][0] != parent:
            msg = f"frame {child!r} has two parents ({rows[0][0]!r}, {parent!r}); kept the first"
            if msg not in self.conflicts:
                self.conflicts.append(msg)
            return
        rows.append((parent, int(t_ns), (*p, *q), static))
        self._edges = None

    @property
    def edges(self) -> dict[str, Edge]:
        """Edges keyed by child frame."""
        if self._edges is None:
            out: dict[str, Edge] = {}
            for child, rows in self._parts.items():
                static = all(r[3] for r in rows)
                t = np.array([r[1] for r in rows], dtype=np.int64)
                v = np.array([r[2] for r in rows], dtype=np.float64).reshape(-1, 7)
                order = np.argsort(t, kind="stable")
                t, v = t[order], v[order]
                keep = np.append(t[1:] != t[:-1], True)  # last value of each stamp wins
                t, v = t[keep], v[keep]
                if static:
                    t, v = t[-1:], v[-1:]
                out[child] = Edge(rows[0][0], child, t, v[:, :3], normalise_quaternions(v[:, 3:]),
                                  static)
            self._edges = out
        return self._edges

    def frames(self) -> set[str]:
        return {e.parent for e in self.edges.values()} | set(self.edges)

    def _up(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self.edges:
            nxt = self.edges[chain[-1]].parent
            if nxt in chain:
                raise InputError(f"tf: the frames around {nxt!r} form a loop")
            chain.append(nxt)
        return chain

    def path(self, parent: str, child: str) -> tuple[list[Edge], list[Edge]]:
        """Edges from ``child`` up to the common ancestor, and from ``parent`` up to it."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        known = self.frames()
        for f in (parent, child):
            if f not in known:
                raise InputError(f"tf: no frame {f!r}; frames: {', '.join(sorted(known))}")
        up_c, up_p = self._up(child), self._up(parent)
        common = next((f for f in up_c if f in up_p), None)
        if common is None:
            raise InputError(f"tf: frames {parent!r} and {child!r} are not connected "
                             f"(roots {up_p[-1]!r} and {up_c[-1]!r})")
        c_edges = [self.edges[f] for f in up_c[: up_c.index(common)]]
        p_edges = [self.edges[f] for f in up_p[: up_p.index(common)]]
        return c_edges, p_edges

    def lookup(self, parent: str, child: str) -> tuple[NDArray[np.int64], NDArray[np.float64],
                                                      NDArray[np.float64]]:
        """Pose of ``child`` in ``parent``: (t_ns, p, q) at the stamps of the dynamic edges."""
        c_edges, p_edges = self.path(parent, child)
        edges = c_edges + p_edges
        if not edges:
            raise InputError(f"tf: {parent!r} and {child!r} are the same frame")
        # A transform published once on /tf is fixed in practice: treat it as static, so that
        # it does not shrink the time overlap of the moving transforms to its one stamp.
        once = [e for e in edges if not e.static and e.t_ns.size == 1]
        for e in once:
            self.conflicts.append(f"tf {e.parent} -> {e.child}: published once on /tf; used as a static transform")
        dynamic = [e for e in edges if not e.static and e.t_ns.size > 1]
        if dynamic:
            lo = max(int(e.t_ns[0]) for e in dynamic)
            hi = min(int(e.t_ns[-1]) for e in dynamic)
            if lo > hi:
                raise InputError(f"tf: the transforms between {parent!r} and {child!r} do not "
                                 "overlap in time")
            t = np.unique(np.concatenate([e.t_ns for e in dynamic]))
            t = t[(t >= lo) & (t <= hi)]
        else:
            t = edges[0].t_ns[-1:].copy()

        def at(e: Edge) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            if e.t_ns.size == 1:
                return np.repeat(e.p[-1:], t.size, axis=0), np.repeat(e.q[-1:], t.size, axis=0)
            return interpolate(e.t_ns, e.p, e.q, t)

        n = t.size
        eye_p, eye_q = np.zeros((n, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        # T_common_child = T_common_k * ... * T_1_child  (c_edges listed bottom-up)
        pc, qc = eye_p, eye_q
        for e in c_edges:
            pe, qe = at(e)
            pc, qc = compose(pe, qe, pc, qc)
        pp, qp = eye_p, eye_q
        for e in p_edges:
            pe, qe = at(e)
            pp, qp = compose(pe, qe, pp, qp)
        pi, qi = invert(pp, qp)
        p, q = compose(pi, qi, pc, qc)
        return t, p, q
