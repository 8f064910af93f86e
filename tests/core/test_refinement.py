import itertools

import numpy as np
import pytest

from sportreg.core.errors import ParameterError
from sportreg.core.refinement.dp import (_min_envelope, _min_naive, default_band_half_width, lower_envelopes,
                                      refinement_dp)
from sportreg.core.temporal.dp import window_size


def brute_force(eps, lam, k, open_begin=False, open_end=False, repeats=False, c2=None, half_width=0, mu=0.0):
    """Every admissible (path, candidate sequence) by enumeration, ties as documented.

    Returns (path, candidates, total) or None when every sequence has infinite cost.
    """
    n_video, n_ref, n_cand = eps.shape
    w = window_size(n_ref, n_video, k)
    steps = range(0 if repeats else 1, w + 2)
    best = None
    for start in range(n_ref) if open_begin else [0]:
        for deltas in itertools.product(steps, repeat=n_video - 1):
            path = np.concatenate([[start], start + np.cumsum(deltas)]).astype(int)
            if path[-1] >= n_ref or (not open_end and path[-1] != n_ref - 1):
                continue
            if c2 is not None and np.any(np.abs(path - c2) > half_width):
                continue
            for cands in itertools.product(range(n_cand), repeat=n_video):
                e = eps[np.arange(n_video), path, list(cands)]
                if not np.isfinite(e).all():
                    continue
                total = e.sum() + lam * (np.diff(e) ** 2).sum() + (mu * np.abs(path - c2).sum() if mu else 0.0)
                # Least cost first, then the largest from the last frame backwards, states ordered by (t, -l).
                key = (-total, tuple(zip(path[::-1], -np.array(cands[::-1]))))
                if best is None or key > best[0]:
                    best = (key, path, np.array(cands))
    return None if best is None else (best[1], best[2], -best[0][0])


def random_eps(rng, shape, integer, missing):
    eps = rng.integers(0, 4, shape).astype(float) if integer else rng.random(shape) * 5.0
    if missing:
        eps[rng.random(shape) < 0.15] = np.inf
    return eps


def assert_matches_oracle(res, oracle, lam):
    if oracle is None:
        assert res.status in ("no_path", "no_candidate") and res.correspondence.tolist() == [-1] * len(res.candidate)
        return
    path, cands, total = oracle
    assert res.status == "ok", res.message
    np.testing.assert_array_equal(res.correspondence, path)
    np.testing.assert_array_equal(res.candidate, cands)
    assert res.total_cost_deg == pytest.approx(total)
    assert res.total_cost_deg == pytest.approx(res.posture_cost_deg + lam * res.smoothness_deg2 + res.stage2_pull_deg)


@pytest.mark.parametrize("method", ["naive", "envelope"])
@pytest.mark.parametrize("n_video,n_ref,k", [(3, 4, 1.0), (3, 6, 1.0), (4, 7, 1.0), (4, 8, 1.5), (3, 8, 2.0),
                                             (2, 5, 1.0), (4, 4, 1.0)])
def test_exact_mode_equals_exhaustive_enumeration(n_video, n_ref, k, method):
    rng = np.random.default_rng(n_video * 100 + n_ref)
    for trial in range(12):
        n_cand = 1 + trial % 3
        eps = random_eps(rng, (n_video, n_ref, n_cand), integer=trial % 2 == 0, missing=trial % 4 == 3)
        lam = (0.0, 0.5, 1.0)[trial % 3]
        for ob, oe in ((False, False), (True, False), (False, True), (True, True)):
            res = refinement_dp(eps, lam, k, ob, oe, method=method)
            assert_matches_oracle(res, brute_force(eps, lam, k, ob, oe), lam)


@pytest.mark.parametrize("method", ["naive", "envelope"])
def test_banded_mode_equals_enumeration_inside_the_band(method):
    rng = np.random.default_rng(7)
    for n_video, n_ref, k in ((3, 7, 1.0), (4, 8, 1.5), (4, 6, 2.0)):
        for trial in range(10):
            eps = random_eps(rng, (n_video, n_ref, 2 + trial % 2), integer=trial % 2 == 0, missing=False)
            c2 = np.round(np.linspace(0, n_ref - 1, n_video) + rng.integers(-1, 2, n_video)).clip(0, n_ref - 1)
            c2[0], c2[-1] = 0, n_ref - 1
            for half_width in (0, 1, 2):
                for ob, oe in ((False, False), (True, True)):
                    res = refinement_dp(eps, 0.5, k, ob, oe, stage2_correspondence=c2, band_half_width=half_width,
                                        method=method)
                    assert_matches_oracle(res, brute_force(eps, 0.5, k, ob, oe, c2=c2, half_width=half_width), 0.5)
                    assert np.all(np.abs(res.correspondence - c2)[res.correspondence >= 0] <= half_width)


@pytest.mark.parametrize("method", ["naive", "envelope"])
def test_stage2_pull_equals_enumeration(method):
    rng = np.random.default_rng(21)
    for n_video, n_ref, k in ((3, 6, 1.0), (4, 8, 1.5), (4, 7, 1.0)):
        w = window_size(n_ref, n_video, k)
        for trial in range(6):
            eps = random_eps(rng, (n_video, n_ref, 2), integer=trial % 2 == 0, missing=trial % 3 == 0)
            c2 = np.round(np.linspace(0, n_ref - 1, n_video) + rng.integers(-1, 2, n_video)).clip(0, n_ref - 1)
            c2[0], c2[-1] = 0, n_ref - 1
            for mu in (0.3, 2.0):
                res = refinement_dp(eps, 0.5, k, stage2_correspondence=c2, band_half_width=2 * w, method=method,
                                    stage2_pull_deg_per_frame=mu)
                oracle = brute_force(eps, 0.5, k, c2=c2.astype(int), half_width=2 * w, mu=mu)
                if oracle is None:
                    assert res.status in ("no_path", "no_candidate")
                    continue
                np.testing.assert_array_equal(res.correspondence, oracle[0])
                np.testing.assert_array_equal(res.candidate, oracle[1])
                assert res.total_cost_deg == pytest.approx(oracle[2])
                assert res.stage2_pull_deg == pytest.approx(mu * np.abs(oracle[0] - c2).sum())
    # A flat posture error (a reference holding still): without the pull C takes the later frames (the tie
    # rule), with it C stays on stage 2's path.
    flat = np.ones((4, 9, 2))
    c2 = np.array([0, 2, 5, 8])
    assert refinement_dp(flat, 0.5, 1.0, stage2_correspondence=c2).correspondence.tolist() != c2.tolist()
    assert refinement_dp(flat, 0.5, 1.0, stage2_correspondence=c2,
                         stage2_pull_deg_per_frame=0.1).correspondence.tolist() == c2.tolist()
    with pytest.raises(ParameterError, match="stage2_pull_deg_per_frame"):
        refinement_dp(flat, 0.5, 1.0, stage2_pull_deg_per_frame=0.1)


def test_repeats_equal_enumeration():
    rng = np.random.default_rng(3)
    for trial in range(8):
        eps = random_eps(rng, (5, 3, 2), integer=trial % 2 == 0, missing=False)
        res = refinement_dp(eps, 1.0, 1.0)  # L' > L: repeats switch on
        assert_matches_oracle(res, brute_force(eps, 1.0, 1.0, repeats=True), 1.0)
        assert np.all(np.diff(res.correspondence) >= 0)


def test_band_covering_everything_equals_exact_mode():
    rng = np.random.default_rng(11)
    for n_video, n_ref, n_cand in ((12, 30, 3), (20, 60, 9)):
        eps = rng.random((n_video, n_ref, n_cand)) * 30
        c2 = np.round(np.linspace(0, n_ref - 1, n_video)).astype(int)
        for ob, oe in ((False, False), (True, True)):
            exact = refinement_dp(eps, 0.1, 2.0, ob, oe)
            banded = refinement_dp(eps, 0.1, 2.0, ob, oe, stage2_correspondence=c2, band_half_width=n_ref)
            np.testing.assert_array_equal(banded.correspondence, exact.correspondence)
            np.testing.assert_array_equal(banded.candidate, exact.candidate)
            assert banded.total_cost_deg == exact.total_cost_deg


def test_hand_computed_3x3x2():
    # 3 video frames, 3 reference frames, 2 candidates; k = 1: w = ceil(2 / 2) = 1, closed ends, lambda = 1.
    eps = np.array([[[1, 4], [9, 9], [9, 9]],
                    [[9, 9], [5, 2], [3, 8]],
                    [[9, 9], [9, 9], [6, 1]]], dtype=float)
    # Steps of 1 to w + 1 = 2 frames from C(0) = 0 to C(2) = 2: only C = (0, 1, 2) (C(1) = 2 leaves no step).
    # D(0, 0, .) = (1, 4)
    # D(1, 1, 0) = 5 + min(1 + (5-1)^2, 4 + (5-4)^2) = 5 + min(17, 5) = 10   (from l = 1)
    # D(1, 1, 1) = 2 + min(1 + (2-1)^2, 4 + (2-4)^2) = 2 + min(2, 8) = 4     (from l = 0)
    # D(2, 2, 0) = 6 + min(10 + (6-5)^2, 4 + (6-2)^2) = 6 + min(11, 20) = 17
    # D(2, 2, 1) = 1 + min(10 + (1-5)^2, 4 + (1-2)^2) = 1 + min(26, 5) = 6    <- the least cost
    # Backtrack: l = (0, 1, 1), eps along it (1, 2, 1): d_c sum 4, d_s sum 1 + 1 = 2, total 6.
    for method in ("naive", "envelope"):
        res = refinement_dp(eps, 1.0, k=1.0, method=method)
        np.testing.assert_array_equal(res.correspondence, [0, 1, 2])
        np.testing.assert_array_equal(res.candidate, [0, 1, 1])
        np.testing.assert_array_equal(res.frame_error_deg, [1, 2, 1])
        assert (res.total_cost_deg, res.posture_cost_deg, res.smoothness_deg2) == (6.0, 4.0, 2.0)
        assert res.e_f_deg == 3.0 and res.e_d_deg == pytest.approx(4.0 / 3)  # E_F = 6 / L', E_D = 4 / (L' + 1)
    # lambda = 0: the per-frame minima 1, 2, 1 along the same path.
    calls = []
    res = refinement_dp(eps, 0.0, k=1.0, progress=lambda done, total: calls.append((done, total)))
    np.testing.assert_array_equal(res.candidate, [0, 1, 1])
    assert res.total_cost_deg == 4.0 and calls == [(1, 2), (2, 2)]


def test_smoothness_changes_the_chosen_candidates():
    # Candidate 0 is the right depth reading: its error drifts smoothly 10 -> 14 deg. Candidate 1 (a flipped
    # forearm) happens to score lower on two frames and far higher elsewhere. Per frame (lambda = 0) the flip
    # wins on those two frames (d_c 57 against 72 deg); with lambda = 0.5/deg its jumps of 6.8 and 8.2 deg
    # cost 0.5 (115.8 - 3.2) = 56.3 deg more than the smooth sequence's steps of 0.8 deg, so that one wins.
    n_video, n_ref = 6, 6
    eps = np.full((n_video, n_ref, 2), 50.0)
    right = np.linspace(10.0, 14.0, n_video)
    flip = np.array([30.0, 30.0, 4.0, 5.0, 30.0, 30.0])
    diag = np.arange(n_video)
    eps[diag, diag, 0], eps[diag, diag, 1] = right, flip
    plain = refinement_dp(eps, 0.0, k=1.0)
    smooth = refinement_dp(eps, 0.5, k=1.0)
    np.testing.assert_array_equal(plain.correspondence, diag)
    np.testing.assert_array_equal(plain.candidate, [0, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(smooth.candidate, [0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(smooth.frame_error_deg, right)
    assert smooth.posture_cost_deg > plain.posture_cost_deg  # it pays d_c to avoid the jumps
    switch_cost = plain.posture_cost_deg + 0.5 * plain.smoothness_deg2
    assert smooth.total_cost_deg < switch_cost


def structured_eps(rng, n_video, n_ref, n_cand, stage2_error_video_frames=1.5):
    """eps like d_B: sqrt(candidate deviation^2 + reference change since C_true(t')^2) + noise, with a still
    phase; a stage-2 path off by a smooth error of up to ``stage2_error_video_frames``."""
    big_l, small_l = n_ref - 1, n_video - 1
    u = np.linspace(0.0, 1.0, n_video)
    c_true = np.round(big_l * (u + rng.uniform(-0.5, 0.5) * np.sin(2 * np.pi * u) / (2 * np.pi))).astype(int)
    speed = 0.3 + np.abs(np.interp(np.linspace(0, 7, n_ref), np.arange(8), rng.normal(0, 1, 8)))
    still = rng.integers(0, n_ref // 2)
    speed[still:still + n_ref // 5] = 0.01
    progress_deg = np.cumsum(speed) * 400.0 / speed.sum()
    deviation = 8 + np.abs(np.interp(np.linspace(0, 4, n_video), np.arange(5), rng.normal(0, 6, 5)))
    offset = np.zeros((n_video, n_cand))
    offset[:, 1:] = rng.uniform(-5, 25, (1, n_cand - 1)) + rng.normal(0, 2, (n_video, n_cand - 1))
    dev = np.maximum(deviation[:, None] + offset, 0.5)
    change = progress_deg[None, :] - progress_deg[c_true][:, None]
    eps = np.sqrt(dev[:, None, :] ** 2 + change[:, :, None] ** 2) + rng.normal(0, 0.5, (n_video, n_ref, n_cand))
    shift = np.interp(np.linspace(0, 4, n_video), np.arange(5), rng.uniform(-1, 1, 5)) * stage2_error_video_frames
    c2 = np.clip(np.round(c_true + shift * big_l / small_l), 0, big_l).astype(int)
    c2[0], c2[-1] = 0, big_l
    return np.maximum(eps, 0.0), c2


def test_default_band_reproduces_exact_mode_on_structured_inputs():
    rng = np.random.default_rng(2)
    for trial in range(10):
        eps, c2 = structured_eps(rng, 30, 85, 4)
        exact = refinement_dp(eps, 0.05, 2.0)
        banded = refinement_dp(eps, 0.05, 2.0, stage2_correspondence=c2)
        assert banded.status == "ok" and f"band +-{default_band_half_width(exact.window)}" in banded.message
        np.testing.assert_array_equal(banded.correspondence, exact.correspondence)
        np.testing.assert_array_equal(banded.candidate, exact.candidate)


def test_envelope_equals_naive_minimum():
    rng = np.random.default_rng(4)
    for trial in range(60):
        n_rows, n_cand, size = 25, 1 + trial % 16, 1 + trial % 7
        integer = trial % 3 == 0  # equal centres and heights: duplicate and tied parabolas
        heights = rng.integers(0, 5, (n_rows, n_cand)).astype(float) if integer else rng.random((n_rows, n_cand)) * 20
        centres = rng.integers(0, 5, (n_rows, n_cand)).astype(float) if integer else rng.random((n_rows, n_cand)) * 30
        heights[rng.random(heights.shape) < 0.2] = np.inf
        queries = rng.integers(0, 5, (n_rows - size + 1, n_cand)).astype(float) if integer else \
            rng.random((n_rows - size + 1, n_cand)) * 30
        lam = (0.05, 0.5, 2.0)[trial % 3]
        naive = _min_naive(heights, centres, queries, lam, size)
        fast = _min_envelope(heights, centres, queries, lam, size)
        if integer:
            np.testing.assert_array_equal(fast, naive)
        else:
            np.testing.assert_allclose(fast, naive, rtol=1e-12)
    # The envelope's segments are ordered and each row keeps only parabolas that are lowest somewhere.
    env_h, env_c, starts, n_seg = lower_envelopes(np.array([[0.0, 0.0, 30.0, np.inf]]),
                                                  np.array([[0.0, 10.0, 5.0, 3.0]]), 1.0)
    assert n_seg.tolist() == [2] and env_c[0, :2].tolist() == [0.0, 10.0]
    assert starts[0, :3].tolist() == [-np.inf, 5.0, np.inf]  # the parabolas at 0 and 10 cross at 5


def test_envelope_and_naive_agree_on_a_large_input():
    rng = np.random.default_rng(5)
    eps, c2 = structured_eps(rng, 40, 112, 16)
    naive = refinement_dp(eps, 0.05, 2.0, method="naive")
    fast = refinement_dp(eps, 0.05, 2.0, method="envelope")
    np.testing.assert_array_equal(fast.correspondence, naive.correspondence)
    np.testing.assert_array_equal(fast.candidate, naive.candidate)
    assert fast.total_cost_deg == pytest.approx(naive.total_cost_deg, rel=1e-12)


def test_bad_inputs_name_the_parameter():
    eps = np.ones((4, 8, 2))
    with pytest.raises(ParameterError, match="`eps_deg` must be a non-empty"):
        refinement_dp(np.ones((4, 8)))
    with pytest.raises(ParameterError, match="`eps_deg` contains NaN"):
        refinement_dp(np.where(eps > 0, np.nan, 0))
    with pytest.raises(ParameterError, match="`smoothness_per_deg`"):
        refinement_dp(eps, -0.1)
    with pytest.raises(ParameterError, match=r"`stage2_correspondence` must have shape \(4,\)"):
        refinement_dp(eps, stage2_correspondence=[0, 7])
    with pytest.raises(ParameterError, match=r"`stage2_correspondence` must lie in \[0, 7\]"):
        refinement_dp(eps, stage2_correspondence=[0, 3, 5, 9])
    with pytest.raises(ParameterError, match="`band_half_width` must be an integer >= 0"):
        refinement_dp(eps, stage2_correspondence=[0, 3, 5, 7], band_half_width=-1)
    with pytest.raises(ParameterError, match="`band_half_width` needs `stage2_correspondence`"):
        refinement_dp(eps, band_half_width=3)
    with pytest.raises(ParameterError, match=r"the band excludes C\(L'\) = 7"):
        refinement_dp(eps, stage2_correspondence=[0, 2, 3, 4], band_half_width=1)
    with pytest.raises(ParameterError, match="`method`"):
        refinement_dp(eps, method="fast")
    with pytest.raises(ParameterError, match="`k` = 0.2 gives a window w = 1"):
        refinement_dp(np.ones((3, 9, 2)), k=0.2)


def test_degenerate_inputs_have_defined_answers():
    eps = np.ones((4, 8, 2))
    eps[2] = np.inf  # video frame 2 has no candidate at all
    res = refinement_dp(eps)
    assert res.status == "no_candidate" and "[2]" in res.message
    assert res.candidate.tolist() == [-1] * 4 and res.e_f_deg == np.inf and not np.isnan(res.total_cost_deg)
    res = refinement_dp(np.array([[[3.0, 2.0], [1.0, 5.0]]]), open_end=True)  # one video frame
    assert res.status == "degenerate" and (res.correspondence.tolist(), res.candidate.tolist()) == ([1], [0])
    res = refinement_dp(np.array([[[3.0, 2.0], [1.0, 5.0]]]))
    assert res.status == "degenerate" and (res.correspondence.tolist(), res.candidate.tolist()) == ([0], [1])
    sparse = np.full((3, 6, 2), np.inf)
    sparse[0, 3, 0] = sparse[1, 2, 1] = sparse[2, 5, 0] = 1.0  # every frame has a candidate, no path joins them
    res = refinement_dp(sparse, k=1.0, open_begin=True)
    assert res.status == "no_path" and not np.isnan(res.e_f_deg)
    res = refinement_dp(np.ones((3, 9, 1)), stage2_correspondence=[0, 8, 8], band_half_width=1, k=1.0)
    assert res.status == "no_path" and "[1]" in res.message  # band and reach do not meet at frame 1


def test_holds_and_open_ends_with_fewer_video_frames_equal_enumeration():
    """Stage 4 with stage 2's default rules: holds although L' < L, open ends, a band and the pull."""
    rng = np.random.default_rng(17)
    for trial in range(6):
        eps = random_eps(rng, (4, 6, 2), integer=trial % 2 == 0, missing=trial % 3 == 0)
        c2 = np.array([0, 1, 1, 3])
        for kwargs, oracle_kw in (({}, {}),
                                  ({"stage2_correspondence": c2, "band_half_width": 2, "stage2_pull_deg_per_frame": 0.3},
                                   {"c2": c2, "half_width": 2, "mu": 0.3})):
            res = refinement_dp(eps, 0.5, 1.0, True, True, True, **kwargs)
            assert_matches_oracle(res, brute_force(eps, 0.5, 1.0, True, True, True, **oracle_kw), 0.5)
