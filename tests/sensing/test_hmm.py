"""The HMM smoother against a two-state case worked out by hand, against enumerating every
state path, and the chain learned from labels against the counts it comes from."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lmaps.errors import InputError
from lmaps.sensing.hmm import ContactChain, forward, forward_backward, scaled_likelihoods
from lmaps.sensing.timeline import Intervals

A = np.array([[0.9, 0.1], [0.2, 0.8]])
E = np.array([[0.7, 0.2], [0.1, 0.6]])  # P(x_i | state), up to a factor per row
P0 = np.array([0.5, 0.5])


def test_forward_on_two_states_by_hand() -> None:
    # step 1: p0 A = (0.55, 0.45); times e1 = (0.385, 0.09); normalised
    a1 = np.array([0.385, 0.09]) / 0.475
    # step 2: a1 A = (0.9 a1[0] + 0.2 a1[1], 0.1 a1[0] + 0.8 a1[1]); times e2
    pred = np.array([0.9 * a1[0] + 0.2 * a1[1], 0.1 * a1[0] + 0.8 * a1[1]])
    a2 = pred * E[1] / (pred * E[1]).sum()
    got = forward(E, np.stack([A, A]), P0)
    np.testing.assert_allclose(got, [a1, a2], rtol=1e-12)
    np.testing.assert_allclose(got[0], [0.8105263157894737, 0.18947368421052632], rtol=1e-12)


def test_forward_backward_on_two_states_by_hand() -> None:
    a = forward(E, np.stack([A, A]), P0)
    # beta_1(m) = sum_j A(m, j) e2(j) = (0.9 * 0.1 + 0.1 * 0.6, 0.2 * 0.1 + 0.8 * 0.6) = (0.15, 0.5)
    g1 = a[0] * np.array([0.15, 0.5])
    got = forward_backward(E, np.stack([A, A]), P0)
    np.testing.assert_allclose(got[0], g1 / g1.sum(), rtol=1e-12)
    np.testing.assert_allclose(got[1], a[1], rtol=1e-12)  # the last result: nothing after it
    assert got[0, 0] == pytest.approx(0.05775 / 0.10275, rel=1e-12)  # (0.385 * 0.15) / (0.385 * 0.15 + 0.09 * 0.5)


def _path_probability(path: tuple[int, ...], p0: np.ndarray, a: np.ndarray, e: np.ndarray) -> float:
    """P(path, x) of the model forward() assumes: step i moves by a[i], then weighs by e[i]."""
    p = float((p0 @ a[0])[path[0]] * e[0, path[0]])
    for i in range(1, len(path)):
        p *= a[i, path[i - 1], path[i]] * e[i, path[i]]
    return p


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_both_match_enumerating_every_state_path(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, k = 5, 3
    e = rng.random((n, k)) + 0.01
    a = rng.random((n, k, k)) + 0.05
    a /= a.sum(axis=2, keepdims=True)
    p0 = rng.random(k)
    p0 /= p0.sum()
    joint = np.zeros([k] * n)
    for path in itertools.product(range(k), repeat=n):
        joint[path] = _path_probability(path, p0, a, e)
    joint /= joint.sum()
    smoothed = np.array([joint.sum(axis=tuple(j for j in range(n) if j != i)) for i in range(n)])
    np.testing.assert_allclose(forward_backward(e, a, p0), smoothed, rtol=1e-10)
    for i in range(n):  # filtered: the joint of the first i + 1 results only
        prefix = np.zeros([k] * (i + 1))
        for path in itertools.product(range(k), repeat=i + 1):
            prefix[path] = _path_probability(path, p0, a, e)
        want = prefix.sum(axis=tuple(range(i)))
        np.testing.assert_allclose(forward(e, a, p0)[i], want / want.sum(), rtol=1e-10)


def _iv(starts: list[float], codes: list[int], end: float) -> Intervals:
    t = np.asarray(starts) * 1e9
    ends = np.r_[t[1:], end * 1e9]
    return Intervals(t.astype(np.int64), ends.astype(np.int64), np.asarray(codes, np.int16), ("a", "b"))


def test_the_chain_from_labels_is_transitions_over_time_spent() -> None:
    # a: 0-2 s, b: 2-3 s, a: 3-7 s, b: 7-8 s; and a second recording, b: 0-2 s, a: 2-3 s
    chain = ContactChain.from_intervals([_iv([0, 2, 3, 7], [0, 1, 0, 1], 8), _iv([0, 2], [1, 0], 3)], ("a", "b"))
    # a -> b twice in 2 + 4 + 1 = 7 s of a; b -> a twice in 1 + 1 + 2 = 4 s of b
    np.testing.assert_allclose(chain.rates, [[-2 / 7, 2 / 7], [2 / 4, -2 / 4]])
    # a two-state chain's stationary shares are the time shares: q_ba / (q_ab + q_ba)
    np.testing.assert_allclose(chain.stationary(), [7 / 11, 4 / 11])
    mats, index = chain.transitions([0.0, 1.0, 1.00001])
    np.testing.assert_array_equal(index, [0, 1, 1])  # steps within the resolution share a matrix
    A0, A1 = mats
    np.testing.assert_allclose(A0, np.eye(2), atol=1e-12)
    lam = 2 / 7 + 2 / 4  # two states: A(t) = stationary + exp(-lam t) (I - stationary)
    pi = np.array([7 / 11, 4 / 11])
    np.testing.assert_allclose(A1, np.outer(np.ones(2), pi) + np.exp(-lam) * (np.eye(2) - np.outer(np.ones(2), pi)))


def test_likelihoods_are_posteriors_over_priors() -> None:
    post = np.array([[0.8, 0.2], [0.5, 0.5], [np.nan, np.nan]])
    np.testing.assert_allclose(scaled_likelihoods(post, [0.5, 0.5])[:2], post[:2])
    np.testing.assert_allclose(scaled_likelihoods(post, [0.8, 0.2])[0], [0.5, 0.5])  # the prior divided out
    assert np.isnan(scaled_likelihoods(post, [0.5, 0.5])[2]).all()  # no evidence, for forward()


def test_bad_input_is_refused() -> None:
    with pytest.raises(InputError, match="rows must sum to 0"):
        ContactChain(("a", "b"), np.array([[-1.0, 0.5], [1.0, -1.0]]))
    with pytest.raises(InputError, match="never show b"):
        ContactChain.from_intervals([_iv([0], [0], 1)], ("a", "b"))
    with pytest.raises(InputError, match=">= 0 s"):
        ContactChain(("a", "b"), np.array([[-1.0, 1.0], [1.0, -1.0]])).transitions([0.1, -0.1])
    with pytest.raises(InputError, match="out of range"):
        forward(E, np.stack([A]), P0)


def test_a_row_without_evidence_lets_the_chain_move_alone() -> None:
    e = np.array([[0.7, 0.2], [np.nan, np.nan]])
    got = forward(e, np.stack([A, A]), P0)
    np.testing.assert_allclose(got[1], got[0] @ A)
    np.testing.assert_allclose(forward(e, np.stack([A]), P0, [0, 0]), got)  # one matrix, indexed


def test_the_classify_steps_do_not_import_numba() -> None:
    # numba costs ~55 MB and half a second at a command's start (docs/long-recordings.md): only a
    # filter that runs imports the compiled loops
    import subprocess
    import sys

    code = ("import sys, lmaps.workflow.classify_apply, lmaps.workflow.classify_fuse, lmaps.sensing.hmm; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
