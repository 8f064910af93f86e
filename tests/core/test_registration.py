import numpy as np

from sportreg.core.temporal.alignment import AlignmentParams, align_time
from sportreg.core.body.model import mannequin
from sportreg.core.postures.bp import BPParams
from sportreg.core.synthetic.performer_case import PerformerCaseParams, make_performer_case
from sportreg.core.refinement.registration import RegistrationParams, register
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing


def _small_case(n_video_frames, seed):
    """A procedural swing's performer case at 160x120 and its stage 2 (one yaw)."""
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 30)
    case = make_performer_case(sk, ref, PerformerCaseParams(n_video_frames=n_video_frames, width_px=160, height_px=120,
                                                            max_deviation_deg=10.0, seed=seed), body=body)
    stage2 = align_time(sk, body, ref, case.silhouettes, case.camera, AlignmentParams(yaw_offsets_deg=(0.0,)))
    return sk, body, ref, case, stage2


def test_register_runs_stages_3_and_4_consistently():
    sk, body, ref, case, stage2 = _small_case(6, seed=2)
    params = RegistrationParams(bp=BPParams(n_particles=8, n_iterations=2), n_candidates=4)
    res = register(sk, body, ref, case.silhouettes, case.camera, stage2, params)
    assert res.status == "ok"
    assert res.correspondence[0] == 0 and res.correspondence[-1] == 29 and np.all(np.diff(res.correspondence) > 0)
    assert all(0 <= l < len(cs.postures) for l, cs in zip(res.chosen, res.candidates))
    assert res.performer.n_frames == 6 and np.all(np.isfinite(res.frame_error_deg))
    # eps_t' is the chosen candidate's error against the matched reference frame.
    again = register(sk, body, ref, case.silhouettes, case.camera, stage2, params)
    np.testing.assert_array_equal(again.chosen, res.chosen)
    np.testing.assert_allclose(again.frame_error_deg, res.frame_error_deg)


def test_deviation_smoothing_keeps_a_steady_deviation_and_removes_frame_noise():
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.refinement.registration import smooth_deviation
    from sportreg.core.body.rotations import axis_angle_to_quat, quat_multiply
    from sportreg.core.body.skeleton import PostureSequence, transform_postures, yaw_matrix
    sk = cmu_like_skeleton()
    ref = procedural_swing(sk, 40)
    rng = np.random.default_rng(4)
    # A steady deviation: the left arm turned 20 deg, the whole body turned 30 deg and moved.
    local = np.array(ref.local_rotations_wxyz)
    arm = sk.index("LeftArm")
    local[:, arm] = quat_multiply(local[:, arm], axis_angle_to_quat(np.array([[0.0, 1.0, 0.0]]), np.radians(20.0)))
    steady = transform_postures(sk, PostureSequence(ref.root_translation_m, local, ref.fps, 0),
                                yaw_matrix(np.radians(30.0)), np.array([0.5, 0.2, 0.0]), np.zeros(3))
    smoothed = smooth_deviation(ref, steady, 1.5)
    assert posture_error_deg(sk, steady, smoothed).mean_deg.max() < 1e-6
    assert np.abs(smoothed.root_translation_m - steady.root_translation_m).max() < 0.005  # hips move smoothly
    # Per-frame noise on every joint: smoothing brings the posture closer to the steady one.
    noisy_local = np.array(steady.local_rotations_wxyz)
    axes = rng.normal(size=noisy_local.shape[:2] + (3,))
    noise = axis_angle_to_quat(axes / np.linalg.norm(axes, axis=-1, keepdims=True), np.radians(4.0))
    noisy = PostureSequence(steady.root_translation_m, quat_multiply(noisy_local, noise), ref.fps, 0)
    before = posture_error_deg(sk, steady, noisy).mean_deg.mean()
    after = posture_error_deg(sk, steady, smooth_deviation(ref, noisy, 1.5)).mean_deg.mean()
    assert after < 0.6 * before
    assert smooth_deviation(ref, noisy, 0.0) is noisy


def test_deviation_smoothing_equals_the_truncated_renormalised_gaussian():
    """Oracle: the F x F weight matrix (truncated at 3 std, each row renormalised) that scipy's filter replaced.
    Against an identity reference the deviation is the performer's own posture."""
    from sportreg.core.refinement.registration import smooth_deviation
    from sportreg.core.body.rotations import quat_make_continuous, quat_normalize
    from sportreg.core.body.skeleton import PostureSequence
    rng = np.random.default_rng(7)
    for n_frames, sigma in [(2, 1.5), (9, 1 / 3), (9, 0.2), (30, 1.0), (30, 1.5), (30, 2.0), (40, 2.7), (5, 10.0)]:
        q = quat_normalize(np.array([1.0, 0, 0, 0]) + 0.3 * rng.normal(size=(n_frames, 4, 4)))
        perf = PostureSequence(rng.normal(size=(n_frames, 3)), q, 30.0, 0)
        ident = np.zeros((n_frames, 4, 4))
        ident[..., 0] = 1.0
        ref = PostureSequence(np.zeros((n_frames, 3)), ident, 30.0, 0)
        gap = np.abs(np.arange(n_frames)[:, None] - np.arange(n_frames)[None, :])
        weights = np.where(gap <= 3 * sigma, np.exp(-0.5 * (gap / sigma) ** 2), 0.0)
        weights /= weights.sum(axis=1, keepdims=True)
        want_q = quat_normalize(np.einsum("ab,bjk->ajk", weights, quat_make_continuous(q, axis=0)))
        got = smooth_deviation(ref, perf, sigma)
        np.testing.assert_allclose(got.local_rotations_wxyz, want_q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.root_translation_m, weights @ perf.root_translation_m, rtol=0, atol=1e-12)


def test_a_second_pass_starts_from_the_first_passes_performer():
    """n_passes = 2: pass 2's BP starts (and its prior is centred) on pass 1's smoothed performer, each pass has
    its own frame store, and the progress covers both passes."""
    from sportreg.core.refinement import registration as reg
    sk, body, ref, case, stage2 = _small_case(4, seed=3)
    one = RegistrationParams(bp=BPParams(n_particles=6, n_iterations=2), n_candidates=3)
    first = register(sk, body, ref, case.silhouettes, case.camera, stage2, one)
    seen, steps = [], []
    real = reg._stage3_frame

    def spy(skeleton, body_, start, *args):
        seen.append(start)
        return real(skeleton, body_, start, *args)

    class Store:
        def __init__(self):
            self.saved = {}

        def load(self, i):
            return None

        def save(self, i, cs):
            self.saved[i] = cs
    stores = [Store(), Store()]
    reg._stage3_frame = spy
    try:
        two = register(sk, body, ref, case.silhouettes, case.camera, stage2,
                       RegistrationParams(bp=one.bp, n_candidates=3, n_passes=2),
                       progress=lambda stage, i, n: steps.append((i, n)), frame_store=stores.__getitem__)
    finally:
        reg._stage3_frame = real
    assert two.status == "ok" and len(seen) == 8 and all(len(s.saved) == 4 for s in stores)
    assert steps[-1] == (8, 8)
    expected = reg.smooth_deviation(ref.select(first.correspondence), reg._stage4(
        sk, ref, stage2, first.candidates, one)[1], one.pass_smoothing_frames)
    for i in range(4):
        np.testing.assert_allclose(seen[4 + i].local_rotations_wxyz[0], expected.local_rotations_wxyz[i], atol=1e-12)
    assert any(not np.allclose(seen[i].local_rotations_wxyz, seen[4 + i].local_rotations_wxyz) for i in range(4))


def test_retime_finds_the_path_on_which_the_performer_is_the_reference():
    # The performer is the reference at a known C with a hold and faster steps; the C it starts from (stage 2's)
    # is two frames late. The DP over the performer as its one candidate must return the true C exactly: eps is
    # 0 along it and > 0 off it (without the pull towards stage 2's C, which trades a little eps for nearness).
    from sportreg.core.temporal.alignment import AlignmentResult
    from sportreg.core.refinement.registration import retime
    sk = cmu_like_skeleton()
    ref = procedural_swing(sk, 40)
    true_c = np.concatenate([np.arange(3, 12), [12, 12, 12, 12], np.arange(13, 38, 2)])
    n = len(true_c)
    start = np.minimum(true_c + 2, ref.n_frames - 1)
    stage2 = AlignmentResult(status="ok", message="", correspondence=start, yaw_deg=np.zeros(n),
                             translation_m=np.zeros((n, 3)), pivot_m=np.zeros(3), frame_cost=np.zeros(n),
                             mean_cost=0.0, cost=np.zeros((n, ref.n_frames)), k=3.0, allow_repeats=True,
                             open_begin=True, open_end=True)
    params = RegistrationParams(stage2_pull_deg_per_frame=0.0)
    got = retime(sk, ref, stage2, ref.select(true_c), params, fallback=start)
    np.testing.assert_array_equal(got, true_c)
    # One frame: nothing to choose, the fallback comes back.
    one = AlignmentResult(**{**stage2.__dict__, "correspondence": start[:1], "yaw_deg": np.zeros(1),
                             "translation_m": np.zeros((1, 3)), "frame_cost": np.zeros(1), "cost": np.zeros((1, 40))})
    np.testing.assert_array_equal(retime(sk, ref, one, ref.select(true_c[:1]), params,
                                         fallback=start[:1]), start[:1])
