"""The compiled loops of ``hmm.forward`` and ``hmm.forward_backward`` (numba), in a module of
their own so that importing the classifiers does not import numba."""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def forward_kernel(e: Any, a: Any, idx: Any, p0: Any) -> Any:  # pragma: no cover - compiled
    n, k = e.shape
    out = np.empty((n, k))
    p = p0.copy()
    for i in range(n):
        s = 0.0
        for j in range(k):
            q = 0.0
            for m in range(k):
                q += p[m] * a[idx[i], m, j]
            q *= e[i, j]
            out[i, j] = q
            s += q
        if s > 0.0:
            for j in range(k):
                out[i, j] /= s
        else:  # the evidence rules out every state the chain allows: keep the evidence alone
            t = 0.0
            for j in range(k):
                t += e[i, j]
            for j in range(k):
                out[i, j] = e[i, j] / t if t > 0.0 else 1.0 / k
        for j in range(k):
            p[j] = out[i, j]
    return out


@njit(cache=True, nogil=True)
def backward_kernel(e: Any, a: Any, idx: Any, alpha: Any) -> Any:  # pragma: no cover - compiled
    n, k = e.shape
    out = alpha.copy()
    beta = np.ones(k)
    nxt = np.empty(k)
    for i in range(n - 2, -1, -1):
        # beta_i(m) = sum_j A_{i+1}(m, j) e_{i+1}(j) beta_{i+1}(j), normalised
        s = 0.0
        for m in range(k):
            q = 0.0
            for j in range(k):
                q += a[idx[i + 1], m, j] * e[i + 1, j] * beta[j]
            nxt[m] = q
            s += q
        for m in range(k):
            beta[m] = nxt[m] / s if s > 0.0 else 1.0
        t = 0.0
        for m in range(k):
            out[i, m] = alpha[i, m] * beta[m]
            t += out[i, m]
        if t > 0.0:
            for m in range(k):
                out[i, m] /= t
        else:
            for m in range(k):
                out[i, m] = alpha[i, m]
    return out
