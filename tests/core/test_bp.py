"""The message passing of stage 3's BP against brute-force marginals on tiny discrete trees."""

import itertools

import numpy as np
import pytest

from core.postures.bp import BPParams, sum_product_update, tree_sum_product
from core.errors import ParameterError


def brute_force_marginals(parents, log_unary, pairwise):
    sizes = [len(u) for u in log_unary]
    joint = np.zeros(sizes)
    for states in itertools.product(*(range(s) for s in sizes)):
        p = np.exp(sum(log_unary[k][s] for k, s in enumerate(states)))
        for c, par in enumerate(parents):
            if par >= 0:
                p *= pairwise[c][states[par], states[c]]
        joint[states] = p
    joint /= joint.sum()
    return [joint.sum(axis=tuple(a for a in range(len(sizes)) if a != k)) for k in range(len(sizes))]


@pytest.mark.parametrize("seed", range(6))
def test_tree_sum_product_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = 5
    parents = [-1] + [int(rng.integers(0, k)) for k in range(1, n)]  # parents before children
    sizes = rng.integers(2, 5, size=n)
    log_unary = [rng.normal(scale=1.5, size=s) for s in sizes]
    pairwise = [None] + [rng.uniform(0.05, 1.0, size=(sizes[parents[c]], sizes[c])) for c in range(1, n)]
    expected = brute_force_marginals(parents, log_unary, pairwise)
    got = tree_sum_product(parents, log_unary, pairwise, n_sweeps=n + 1)
    for g, e in zip(got, expected):
        np.testing.assert_allclose(g, e, rtol=1e-9, atol=1e-12)


def test_chain_needs_depth_sweeps():
    # Evidence at the leaf of a 4-chain reaches the root only after enough parent-first sweeps: a schedule
    # bug (a message that double-counts a belief) shows as a wrong root marginal.
    parents = [-1, 0, 1, 2]
    log_unary = [np.zeros(2), np.zeros(2), np.zeros(2), np.log([0.9, 0.1])]
    same = np.array([[0.8, 0.2], [0.2, 0.8]])
    pairwise = [None, same, same, same]
    expected = brute_force_marginals(parents, log_unary, pairwise)
    np.testing.assert_allclose(tree_sum_product(parents, log_unary, pairwise, n_sweeps=5)[0], expected[0],
                               rtol=1e-9)
    assert not np.allclose(tree_sum_product(parents, log_unary, pairwise, n_sweeps=1)[0], expected[0])


def test_update_excludes_the_receivers_own_message():
    # Two nodes: after the pair has exchanged messages, re-updating one must not count its own
    # evidence twice (the cavity divides out the message it sent).
    msgs = {}
    psi = np.array([[1.0, 0.1], [0.1, 1.0]])
    b = {0: np.array([0.5, 0.5]), 1: np.array([0.5, 0.5])}
    for _ in range(4):
        b[0] = sum_product_update(0, np.log([0.7, 0.3]), {1: psi}, b, msgs)
        b[1] = sum_product_update(1, np.zeros(2), {0: psi.T}, b, msgs)
    joint = np.array([[0.7, 0.7], [0.3, 0.3]]) * psi
    joint /= joint.sum()
    np.testing.assert_allclose(b[0], joint.sum(axis=1), rtol=1e-12)
    np.testing.assert_allclose(b[1], joint.sum(axis=0), rtol=1e-12)


def test_similarity_scale_anneals_from_start_to_end():
    p = BPParams(n_iterations=5, similarity_scale=0.02, similarity_scale_end=0.005)
    values = [p.schedule_between(p.similarity_scale, p.similarity_scale_end, it) for it in range(5)]
    assert values[0] == pytest.approx(0.02) and values[-1] == pytest.approx(0.005)
    assert np.all(np.diff(values) < 0) and values[2] == pytest.approx(0.01)  # geometric: the middle is the mean
    with pytest.raises(ParameterError, match="similarity_scale_end"):
        BPParams(similarity_scale_end=0.0)
