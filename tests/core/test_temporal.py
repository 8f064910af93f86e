import itertools

import numpy as np
import pytest

from sportreg.core.errors import ParameterError
from sportreg.core.temporal.dp import correspondence_dp, window_size


def brute_force(cost, k, open_begin=False, open_end=False, repeats=False, step_penalty=0.0, curvature_penalty=0.0,
                end_penalty=0.0):
    """Every admissible path, by enumeration; ties as documented (largest from the last frame backwards)."""
    n_video, n_ref = cost.shape
    w = window_size(n_ref, n_video, k)
    mean_step = (n_ref - 1) / (n_video - 1)
    steps = range(0 if repeats else 1, w + 2)
    best = None
    starts = range(n_ref) if open_begin else [0]
    for start in starts:
        for deltas in itertools.product(steps, repeat=n_video - 1):
            path = np.concatenate([[start], start + np.cumsum(deltas)]).astype(int)
            if path[-1] >= n_ref or (not open_end and path[-1] != n_ref - 1):
                continue
            total = cost[np.arange(n_video), path].sum()
            total += step_penalty * np.abs(np.diff(path) - mean_step).sum() / mean_step
            total += curvature_penalty * ((np.diff(path, n=2) / mean_step) ** 2).sum()
            total += end_penalty * ((path[0] if open_begin else 0) + (n_ref - 1 - path[-1] if open_end else 0)) / mean_step
            key = (-total, tuple(path[::-1]))
            if best is None or key > best[0]:
                best = (key, path)
    return best[1], -best[0][0]


@pytest.mark.parametrize("n_video,n_ref,k", [(3, 5, 1.0), (4, 7, 1.0), (4, 9, 1.5), (5, 8, 2.0), (3, 9, 1.0),
                                             (2, 6, 1.0), (5, 5, 1.0)])
def test_dp_equals_exhaustive_enumeration(n_video, n_ref, k):
    rng = np.random.default_rng(n_video * 100 + n_ref)
    for trial in range(15):
        cost = rng.random((n_video, n_ref))
        if trial % 3 == 0:
            cost = np.round(cost * 3)  # integer costs: many ties
        for ob, oe in ((False, False), (True, False), (False, True), (True, True)):
            res = correspondence_dp(cost, k, open_begin=ob, open_end=oe)
            path, total = brute_force(cost, k, ob, oe)
            assert res.total_cost == pytest.approx(total)
            np.testing.assert_array_equal(res.correspondence, path)


def test_dp_with_step_penalty_equals_enumeration():
    rng = np.random.default_rng(5)
    for n_video, n_ref, k in ((4, 9, 1.0), (5, 8, 2.0), (3, 7, 1.5)):
        for trial in range(10):
            cost = rng.random((n_video, n_ref)) * (0.1 if trial % 2 else 1.0)
            for ob, oe in ((False, False), (True, True)):
                res = correspondence_dp(cost, k, ob, oe, step_penalty=0.05)
                path, total = brute_force(cost, k, ob, oe, step_penalty=0.05)
                np.testing.assert_array_equal(res.correspondence, path)
                assert res.total_cost == pytest.approx(cost[np.arange(n_video), path].sum())
    # On a flat cost (a reference that holds still) the penalty makes the path even.
    res = correspondence_dp(np.zeros((5, 13)), 2.0, step_penalty=0.01)
    np.testing.assert_array_equal(res.correspondence, [0, 3, 6, 9, 12])


def test_dp_with_curvature_penalty_equals_enumeration():
    rng = np.random.default_rng(8)
    for n_video, n_ref, k in ((4, 9, 1.0), (5, 8, 2.0), (3, 7, 1.5), (5, 12, 1.0), (2, 6, 1.0)):
        for trial in range(8):
            cost = rng.random((n_video, n_ref)) * (0.1 if trial % 2 else 1.0)
            cost[rng.random(cost.shape) < 0.1] = np.inf
            for ob, oe in ((False, False), (True, False), (False, True), (True, True)):
                for step in (0.0, 0.05):
                    res = correspondence_dp(cost, k, ob, oe, step_penalty=step, curvature_penalty=0.3)
                    path, total = brute_force(cost, k, ob, oe, step_penalty=step, curvature_penalty=0.3)
                    if not np.isfinite(total):
                        assert res.status == "no_path"
                        continue
                    np.testing.assert_array_equal(res.correspondence, path)
    with_repeats = rng.random((6, 4))
    res = correspondence_dp(with_repeats, 1.0, curvature_penalty=0.3)
    np.testing.assert_array_equal(res.correspondence,
                                  brute_force(with_repeats, 1.0, repeats=True, curvature_penalty=0.3)[0])
    # A reference still at its start (frames 0-8 look the same) and observed from video frame 4 on, at 6
    # frames per video frame: the L1 step penalty takes mean steps, then short ones, then jumps to 6 (steps 3 3
    # 1 1 6 6); the curvature term eases into the motion (1 1 2 4 6 6), as a smooth time warp does.
    cost = np.ones((7, 21))
    cost[np.arange(4, 7), [8, 14, 20]] = 0.0
    cost[:4, :9] = 0.5
    plain = correspondence_dp(cost, 2.0, step_penalty=0.02)
    smooth = correspondence_dp(cost, 2.0, step_penalty=0.02, curvature_penalty=0.3)
    np.testing.assert_array_equal(plain.correspondence, [0, 3, 6, 7, 8, 14, 20])
    np.testing.assert_array_equal(smooth.correspondence, [0, 1, 2, 4, 8, 14, 20])
    with pytest.raises(ParameterError, match="curvature_penalty"):
        correspondence_dp(cost, 2.0, curvature_penalty=-1.0)


def test_dp_with_repeats_equals_enumeration():
    rng = np.random.default_rng(1)
    for _ in range(10):
        cost = rng.random((6, 4))
        res = correspondence_dp(cost, 1.0)  # L' > L: repeats switch on
        path, total = brute_force(cost, 1.0, repeats=True)
        assert res.total_cost == pytest.approx(total)
        np.testing.assert_array_equal(res.correspondence, path)
        assert np.all(np.diff(res.correspondence) >= 0)


def test_hand_computed_4x3():
    # 3 video frames (L' = 2) against 4 reference frames (L = 3), k = 1: w = ceil(3 / 2) = 2.
    cost = np.array([[1.0, 5.0, 5.0, 5.0],
                     [9.0, 2.0, 1.0, 7.0],
                     [5.0, 5.0, 5.0, 3.0]])
    # Closed ends: C(0) = 0, C(2) = 3; C(1) can be 1 or 2 (both reach 3 in one step, 0 -> 2 is i = 1 <= w).
    # Accumulated: D(0,0) = 1; D(1,1) = 3, D(1,2) = 2, D(1,3) = 8; D(2,3) = 3 + min(D(1,0..2)) = 3 + 2 = 5.
    res = correspondence_dp(cost, k=1.0)
    np.testing.assert_array_equal(res.correspondence, [0, 2, 3])
    assert res.total_cost == 5.0 and res.mean_cost == pytest.approx(5.0 / 3)
    np.testing.assert_array_equal(res.frame_cost, [1, 1, 3])
    assert res.window == 2 and res.status == "ok"


def test_monotone_and_endpoints_on_a_diagonal_cost():
    n_video, n_ref = 30, 200
    truth = np.round(np.linspace(0, n_ref - 1, n_video) ** 1.0).astype(int)
    cost = np.abs(np.arange(n_ref)[None] - truth[:, None]).astype(float)
    res = correspondence_dp(cost, k=2.0)
    np.testing.assert_array_equal(res.correspondence, truth)
    assert res.total_cost == 0.0


def test_bad_inputs():
    with pytest.raises(ParameterError, match="non-empty"):
        correspondence_dp(np.zeros((0, 5)))
    with pytest.raises(ParameterError, match="NaN"):
        correspondence_dp(np.array([[0.0, np.nan], [1.0, 0.0]]))
    with pytest.raises(ParameterError, match="no strictly increasing"):
        correspondence_dp(np.zeros((6, 4)), allow_repeats=False)
    with pytest.raises(ParameterError, match=r"`k` = 0.2 gives a window w = 2.*raise `k` to at least 0.9 "):
        correspondence_dp(np.zeros((4, 31)), k=0.2)
    with pytest.raises(ParameterError, match="`k` must be positive"):
        correspondence_dp(np.zeros((4, 31)), k=0)


def test_one_video_frame_and_infinite_costs_are_defined():
    res = correspondence_dp(np.array([[3.0, 1.0, 2.0]]), open_end=True)
    assert res.status == "degenerate" and res.correspondence.tolist() == [1]
    res = correspondence_dp(np.array([[3.0, 1.0, 2.0]]))
    assert res.status == "degenerate" and res.correspondence.tolist() == [0]
    inf = np.full((3, 5), np.inf)
    res = correspondence_dp(inf)
    assert res.status == "no_path" and not np.isnan(res.total_cost)


@pytest.mark.parametrize("n_video,n_ref,k", [(4, 7, 1.0), (5, 8, 1.5), (4, 9, 1.5)])
def test_holds_with_fewer_video_frames_equal_enumeration(n_video, n_ref, k):
    """Stage 2's defaults: holds admitted although L' < L, open ends, both penalties."""
    rng = np.random.default_rng(n_video * 10 + n_ref)
    n_holding = 0
    for trial in range(8):
        cost = rng.random((n_video, n_ref))
        # Integer costs (many exact ties) only without penalties: with them, ties are float noise.
        rules = [(True, True, 0.02, 0.3, 0.05), (True, False, 0.1, 0.0, 0.2)] if trial % 2 else [
            (False, False, 0.0, 0.0, 0.0), (True, True, 0.0, 0.0, 0.0)]
        if not trial % 2:
            cost = np.round(cost * 2)
        for ob, oe, sp, cp, ep in rules:
            res = correspondence_dp(cost, k, ob, oe, allow_repeats=True, step_penalty=sp, curvature_penalty=cp,
                                    end_penalty=ep)
            path, _ = brute_force(cost, k, ob, oe, repeats=True, step_penalty=sp, curvature_penalty=cp,
                                  end_penalty=ep)
            np.testing.assert_array_equal(res.correspondence, path)
            n_holding += bool(np.any(np.diff(path) == 0))
    assert n_holding > 0  # the enumeration did exercise holds


def test_a_hold_is_followed_only_when_admitted():
    """A performer holding reference frame 2 for three video frames: the hold is the zero-cost path."""
    truth = np.array([0, 2, 4, 4, 4, 6, 8])  # fewer video frames (7) than reference frames (9)
    cost = np.ones((7, 9))
    cost[np.arange(7), truth] = 0.0
    held = correspondence_dp(cost, 1.0, allow_repeats=True)
    np.testing.assert_array_equal(held.correspondence, truth)
    assert held.total_cost == 0.0
    strict = correspondence_dp(cost, 1.0, allow_repeats=False)
    assert strict.status == "ok" and np.all(np.diff(strict.correspondence) >= 1) and strict.total_cost >= 2.0


def test_end_penalty_keeps_the_ends_unless_leaving_frames_out_pays():
    """Open ends with a penalty: flat costs keep C(0) = 0 and C(L') = L; a clip that starts late still starts late."""
    flat = np.full((5, 9), 0.3)
    res = correspondence_dp(flat, 1.0, True, True, allow_repeats=True, end_penalty=0.05)
    assert res.correspondence[0] == 0 and res.correspondence[-1] == 8
    late = np.ones((5, 9))
    late[np.arange(5), [4, 5, 6, 7, 8]] = 0.0  # the clip shows reference frames 4..8
    res = correspondence_dp(late, 1.0, True, True, allow_repeats=True, end_penalty=0.05)
    np.testing.assert_array_equal(res.correspondence, [4, 5, 6, 7, 8])
    with pytest.raises(ParameterError, match="end_penalty"):
        correspondence_dp(flat, 1.0, True, True, end_penalty=-1.0)
