from dataclasses import replace

import numpy as np
import pytest

from sportreg.core.body.joint_limits import cmu_default_limits
from sportreg.core.body.model import mannequin
from sportreg.core.body.posture_error import posture_error_deg
from sportreg.core.body.rotations import axis_angle_to_quat, quat_multiply
from sportreg.core.body.skeleton import PostureSequence, forward_kinematics
from sportreg.core.camera.pinhole import look_at_camera
from sportreg.core.errors import ParameterError
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.imaging.silhouette import silhouette_distance
from sportreg.core.postures.bp import BPParams
from sportreg.core.refinement.temporal_fit import (TemporalFitParams, _assemble, _Frame, _terms, _windows,
                                                   temporal_fit)
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing


# The fit's mechanics on the capsule mannequin with exact masks: by its own cost (frames outside a deviation start
# at d_S = 0, which any outline fit raises a little; the default acceptance by the clip's mean d_S is tested on its
# own), depth held near the input and BP's prior (the defaults, measured on the MPFB2 body's renders in
# scripts/bench_faults.py, free the depth: the capsules' outlines hardly tell it).
MECHANICS = TemporalFitParams(accept_on="proxy", depth_stay_deg=6.0, prior_deg=None)


@pytest.fixture(scope="module")
def clip():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    expert = procedural_swing(sk, 40).select(list(range(14, 28)))
    cam = look_at_camera([0.5, -4.0, 1.2], [0, 0, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    return sk, body, expert, cam


def turned(sk, postures, joint, axis, deg):
    """``postures`` with ``joint``'s local rotation turned by ``deg`` (one value per frame) about ``axis``."""
    local = np.array(postures.local_rotations_wxyz)
    j = sk.index(joint)
    for t, a in enumerate(np.broadcast_to(deg, (postures.n_frames,))):
        local[t, j] = quat_multiply(local[t, j], axis_angle_to_quat(np.asarray(axis, float), np.radians(a)))
    return PostureSequence(postures.root_translation_m, local, postures.fps, 0)


def masks_of(sk, body, postures, cam):
    return np.array([rasterize_mask(body.posed_vertices(forward_kinematics(sk, postures.select([t])), 0),
                                    body.triangles, cam) for t in range(postures.n_frames)])


def test_the_normal_equations_match_finite_differences_of_the_cost(clip):
    """With nothing observed, the cost is the prior, the depth hold and the temporal terms: smooth, so its
    assembled gradient and Gauss-Newton matrix can be checked numerically."""
    sk, body, expert, cam = clip
    n = 5
    expert = expert.select(list(range(n)))
    rng = np.random.default_rng(3)
    start = turned(sk, expert, "LeftArm", [0.0, 1.0, 0.0], rng.normal(scale=12.0, size=n))
    start = turned(sk, start, "RightUpLeg", [1.0, 0.0, 0.0], rng.normal(scale=8.0, size=n))
    empty = np.zeros((n, cam.height_px, cam.width_px), dtype=bool)
    params = TemporalFitParams()
    bp = BPParams()
    frames = [_Frame(sk, body, start.select([t]), expert.select([t]), empty[t], cam, params, bp.joints)
              for t in range(n)]
    states = [(f.r, f.x) for f in frames]
    cost, grad, h = _assemble(_terms(frames, states, bp, params), params)
    n_par = len(grad) // n
    for i in rng.choice(len(grad), size=12, replace=False):
        step = np.zeros(len(grad))
        step[i] = 1e-6
        moved = [f.fitter.apply(r, x, step[t * n_par:(t + 1) * n_par]) for t, (f, (r, x)) in
                 enumerate(zip(frames, states))]
        up = _assemble(_terms(frames, moved, bp, params), params)[0]
        moved = [f.fitter.apply(r, x, -step[t * n_par:(t + 1) * n_par]) for t, (f, (r, x)) in
                 enumerate(zip(frames, states))]
        down = _assemble(_terms(frames, moved, bp, params), params)[0]
        numeric = (up - down) / 2e-6
        assert numeric == pytest.approx(grad[i], rel=0.02, abs=1e-3 * max(1.0, np.abs(grad).max()))
    # Gauss-Newton: symmetric, positive semi-definite, coupling only neighbours within the difference's reach.
    dense = h.toarray()
    np.testing.assert_allclose(dense, dense.T, atol=1e-9)
    assert np.linalg.eigvalsh(dense).min() > -1e-6
    assert not dense[:n_par, 3 * n_par:].any()  # order 2: frame 0 meets frames 1 and 2, not 3
    # Video frames 0-2 and 7-8 (frames 3-6 left out): nothing couples the two runs, each run's own frames are.
    windows = _windows([0, 1, 2, 7, 8], params.order)
    assert windows == [0]
    gap = _assemble(_terms(frames, states, bp, params), params, windows=windows)[2].toarray()
    assert not gap[:3 * n_par, 3 * n_par:].any() and gap[:n_par, 2 * n_par:3 * n_par].any()
    assert _windows([0, 1, 2, 7, 8], 1) == [0, 1, 3]


def test_it_follows_a_deviation_the_outlines_show_and_leaves_the_rest(clip):
    """Masks of the expert with the left arm swung 12 deg in the image plane over the middle frames, a ramp up and
    down: from the expert itself, the fit brings the arm towards the truth, with the other bones left close."""
    sk, body, expert, cam = clip
    n = expert.n_frames
    ramp = 12.0 * np.clip(np.minimum(np.arange(n) - 2, n - 3 - np.arange(n)) / 4.0, 0.0, 1.0)
    # The arm's swing about the camera's viewing direction (the world's y here) at the shoulder: its local axis.
    fk = forward_kinematics(sk, expert)
    parent = sk.parent_indices[sk.index("LeftArm")]
    local_axes = [fk.rotation_matrices[t, parent].T @ np.array([0.0, 1.0, 0.0]) for t in range(n)]
    local = np.array(expert.local_rotations_wxyz)
    j = sk.index("LeftArm")
    for t in range(n):
        local[t, j] = quat_multiply(axis_angle_to_quat(local_axes[t], np.radians(ramp[t])), local[t, j])
    truth = PostureSequence(expert.root_translation_m, local, expert.fps, 0)
    masks = masks_of(sk, body, truth, cam)
    fit = temporal_fit(sk, body, expert, expert, masks, cam, BPParams(), cmu_default_limits(sk), MECHANICS)
    before = posture_error_deg(sk, truth, expert)
    after = posture_error_deg(sk, truth, fit.performer)
    full = ramp == 12.0
    assert after.per_bone_deg[full, j].mean() < 0.5 * before.per_bone_deg[full, j].mean()
    others = [i for i in range(sk.n_joints) if i != j and np.isfinite(after.per_bone_deg[:, i]).all()
              and sk.joint_names[i] not in ("LeftForeArm", "LeftHand")]
    assert after.per_bone_deg[:, others].mean() < 2.0
    # Kept by the clip's mean d_S with the frame guard (the default acceptance): no frame's match is worse than its
    # start's, the frames outside the swing (exact masks of the start, d_S = 0) come back as they were, and the
    # swing is still followed.
    per_frame = temporal_fit(sk, body, expert, expert, masks, cam, BPParams(), cmu_default_limits(sk),
                             replace(MECHANICS, accept_on="distance"))
    assert np.all(per_frame.final_distance <= per_frame.start_distance + 1e-12)
    still = per_frame.start_distance == 0
    assert still.any() and (~still).any()
    np.testing.assert_array_equal(per_frame.performer.local_rotations_wxyz[still], expert.local_rotations_wxyz[still])
    framed = posture_error_deg(sk, truth, per_frame.performer)
    assert framed.per_bone_deg[full, j].mean() < 0.5 * before.per_bone_deg[full, j].mean()
    assert fit.final_distance[full].mean() < 0.9 * fit.start_distance[full].mean()
    # The result's own silhouettes are what final_distance says.
    redone = [silhouette_distance(m, o) for m, o in zip(masks_of(sk, body, fit.performer, cam), masks)]
    np.testing.assert_allclose(redone, fit.final_distance, atol=0.02)


def test_frame_noise_is_evened_out(clip):
    """Each frame's estimate off by its own turn of the left forearm (the outline showing the truth): the fit,
    holding the deviation smooth over time, ends closer to the truth than its input on average."""
    sk, body, expert, cam = clip
    n = expert.n_frames
    masks = masks_of(sk, body, expert, cam)
    rng = np.random.default_rng(7)
    noisy = turned(sk, expert, "LeftForeArm", [0.0, 0.0, 1.0], rng.normal(scale=8.0, size=n))
    fit = temporal_fit(sk, body, noisy, expert, masks, cam, BPParams(), cmu_default_limits(sk), MECHANICS)
    j = sk.index("LeftForeArm")
    before = posture_error_deg(sk, expert, noisy).per_bone_deg[:, j].mean()
    after = posture_error_deg(sk, expert, fit.performer).per_bone_deg[:, j].mean()
    assert after < 0.7 * before
    again = temporal_fit(sk, body, noisy, expert, masks, cam, BPParams(), cmu_default_limits(sk), MECHANICS)
    np.testing.assert_array_equal(again.performer.local_rotations_wxyz, fit.performer.local_rotations_wxyz)


def test_by_default_a_clip_already_fitted_comes_back_unchanged(clip):
    """Exact masks of the start itself: every frame at d_S = 0. The outline's proxy moves the posture a little
    (contour midpoints are not pixel edges); accepted by the clip's mean d_S, nothing is better than the input."""
    sk, body, expert, cam = clip
    masks = masks_of(sk, body, expert, cam)
    fit = temporal_fit(sk, body, expert, expert, masks, cam, BPParams(), cmu_default_limits(sk))
    assert fit.kept_iteration == 0 and "kept the input" in fit.message
    np.testing.assert_array_equal(fit.performer.local_rotations_wxyz, expert.local_rotations_wxyz)
    proxy = temporal_fit(sk, body, expert, expert, masks, cam, BPParams(), cmu_default_limits(sk),
                         TemporalFitParams(accept_on="proxy"))
    assert proxy.kept_iteration > 0 and proxy.final_distance.mean() > fit.final_distance.mean()


def test_bad_parameters_and_inputs_are_named(clip):
    sk, body, expert, cam = clip
    for bad in (dict(order=3), dict(smooth_deg=0.0), dict(n_iterations=0), dict(depth_stay_deg=-1.0),
                dict(prior_deg=0.0), dict(accept_on="energy")):
        with pytest.raises(ParameterError, match=next(iter(bad))):
            TemporalFitParams(**bad)
    masks = masks_of(sk, body, expert.select([0, 1]), cam)
    with pytest.raises(ParameterError, match="masks"):
        temporal_fit(sk, body, expert, expert, masks, cam, BPParams(), cmu_default_limits(sk))
    # Too few frames for the difference: the input comes back, said so.
    one = expert.select([0])
    res = temporal_fit(sk, body, one, one, masks[:1], cam, BPParams(), cmu_default_limits(sk))
    assert "too few" in res.message
    np.testing.assert_array_equal(res.performer.local_rotations_wxyz, one.local_rotations_wxyz)
    # Three frames, none consecutive with two others: nothing to couple either.
    three = expert.select([0, 1, 2])
    res = temporal_fit(sk, body, three, three, masks_of(sk, body, three, cam), cam, BPParams(),
                       cmu_default_limits(sk), frame_index=[0, 5, 9])
    assert "too few" in res.message
    with pytest.raises(ParameterError, match="frame_index"):
        temporal_fit(sk, body, three, three, masks_of(sk, body, three, cam), cam, BPParams(),
                     cmu_default_limits(sk), frame_index=[0, 2, 2])


def test_a_settings_file_turns_the_fit_on_tunes_it_or_off():
    from sportreg.core.io.settings import apply_settings
    from sportreg.core.refinement.registration import RegistrationParams
    off = RegistrationParams(temporal_fit=None)
    on = apply_settings(off, {"temporal_fit": {"smooth_deg": 3.0}}, "s.toml")
    assert on.temporal_fit == TemporalFitParams(smooth_deg=3.0)
    assert apply_settings(on, {"temporal_fit": False}, "s.toml").temporal_fit is None
    with pytest.raises(ParameterError, match="s.toml.*temporal_fit.smooth"):
        apply_settings(off, {"temporal_fit": {"smooth": 3.0}}, "s.toml")


def test_registration_runs_it_after_stage_4():
    from sportreg.core.refinement.registration import RegistrationParams, register
    from sportreg.core.synthetic.performer_case import PerformerCaseParams, make_performer_case
    from sportreg.core.temporal.alignment import AlignmentParams, align_time
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 30)
    case = make_performer_case(sk, ref, PerformerCaseParams(n_video_frames=6, width_px=160, height_px=120,
                                                            max_deviation_deg=10.0, seed=2), body=body)
    stage2 = align_time(sk, body, ref, case.silhouettes, case.camera, AlignmentParams(yaw_offsets_deg=(0.0,)))
    base = RegistrationParams(bp=BPParams(n_particles=8, n_iterations=2), n_candidates=4, temporal_fit=None)
    off = register(sk, body, ref, case.silhouettes, case.camera, stage2, base)
    on = register(sk, body, ref, case.silhouettes, case.camera, stage2,
                  RegistrationParams(bp=base.bp, n_candidates=4, temporal_fit=TemporalFitParams(),
                                     retime_after_fit=False))
    assert "temporal fit" in on.message and "temporal_fit" in on.timings_s and "temporal_fit" not in off.timings_s
    np.testing.assert_array_equal(on.correspondence, off.correspondence)  # the fit alone leaves C and the candidates
    # Retimed (the default): C is stage 4's DP on the fitted performer (the same path rules).
    from sportreg.core.refinement.registration import retime
    timed = register(sk, body, ref, case.silhouettes, case.camera, stage2,
                     RegistrationParams(bp=base.bp, n_candidates=4, temporal_fit=TemporalFitParams()))
    assert "retimed_frames" in timed.temporal_fit
    np.testing.assert_array_equal(timed.correspondence, retime(sk, ref, stage2, timed.performer, base,
                                                               fallback=off.correspondence))
    assert np.all(np.diff(timed.correspondence) >= 0)
    # Its errors are those of its performer against the matched reference.
    again = posture_error_deg(sk, ref.select(on.correspondence), on.performer)
    np.testing.assert_allclose(on.frame_error_deg, again.mean_deg)
    # It promises a lower mean d_S than its input (stage 4's performer), or the input back.
    fig = on.temporal_fit
    assert off.temporal_fit is None and fig["mean_distance_final"] <= fig["mean_distance_start"]
    assert fig["kept_iteration"] > 0 or np.array_equal(on.performer.local_rotations_wxyz,
                                                       off.performer.local_rotations_wxyz)


def test_the_smoothing_is_per_second_whatever_the_frame_rate(clip):
    """At 60 fps the per-frame std is smooth_deg (30 / 60)^1.5: the same fit as 30 fps with that std."""
    sk, body, expert, cam = clip
    n = 6
    expert = expert.select(list(range(n)))
    rng = np.random.default_rng(5)
    noisy = turned(sk, expert, "LeftForeArm", [0.0, 0.0, 1.0], rng.normal(scale=6.0, size=n))
    masks = masks_of(sk, body, expert, cam)
    args = (sk, body, noisy, expert, masks, cam, BPParams(), cmu_default_limits(sk))
    at60 = temporal_fit(*args, MECHANICS, video_fps=60.0)
    scaled = temporal_fit(*args, replace(MECHANICS, smooth_deg=MECHANICS.smooth_deg * 0.5 ** 1.5,
                                         smooth_m=MECHANICS.smooth_m * 0.5 ** 1.5))
    np.testing.assert_allclose(at60.performer.local_rotations_wxyz, scaled.performer.local_rotations_wxyz, atol=1e-9)
    at30 = temporal_fit(*args, MECHANICS, video_fps=30.0)
    assert np.abs(at30.performer.local_rotations_wxyz - at60.performer.local_rotations_wxyz).max() > 1e-6
    with pytest.raises(ParameterError, match="video_fps"):
        temporal_fit(*args, MECHANICS, video_fps=0.0)
