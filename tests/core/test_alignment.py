import numpy as np
import pytest

from dataclasses import replace

from sportreg.core.temporal.alignment import (AlignmentParams, _Observed, _pair_costs, _phase_costs, _phase_renders,
                                              align_time)
from sportreg.core.body.model import mannequin
from sportreg.core.camera.pinhole import look_at_camera
from sportreg.core.errors import ParameterError
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.imaging.silhouette import SilhouetteDistanceParams, silhouette_distance
from sportreg.core.body.skeleton import forward_kinematics, resample_postures, transform_postures, yaw_matrix


def shifted(mask, dr, dc):
    out = np.zeros_like(mask)
    h, w = mask.shape
    out[max(dr, 0):h + min(dr, 0), max(dc, 0):w + min(dc, 0)] = mask[max(-dr, 0):h - max(dr, 0),
                                                                     max(-dc, 0):w - max(dc, 0)]
    return out


def test_pair_costs_equal_silhouette_distance_of_the_shifted_render():
    params = SilhouetteDistanceParams()
    render = np.zeros((60, 80), bool)
    render[10:40, 20:30] = True
    render[15:20, 30:45] = True
    obs = np.zeros((4, 60, 80), bool)
    obs[0, 12:44, 35:46] = True
    obs[1, 5:30, 10:25] = True
    obs[2, 20:50, 40:52] = True
    obs[2, 25:29, 52:60] = True
    # frame 3 stays empty
    o = _Observed(obs, params)
    costs, shifts = _pair_costs(render, o, np.arange(4), params)
    for i in range(3):
        expected = silhouette_distance(shifted(render, *shifts[i]), obs[i], params)
        assert costs[i] == pytest.approx(expected, abs=1e-6)  # float32 distance maps
    np.testing.assert_array_equal(shifts[3], [0, 0])
    assert costs[3] == pytest.approx(silhouette_distance(render, obs[3], params))
    # With a search of +-1 px the best of the 9 shifts is kept.
    searched, s_shifts = _pair_costs(render, o, np.arange(3), params, search_px=1)
    for i in range(3):
        candidates = [silhouette_distance(shifted(render, shifts[i][0] + dr, shifts[i][1] + dc), obs[i], params)
                      for dr in (-1, 0, 1) for dc in (-1, 0, 1)]
        assert searched[i] == pytest.approx(min(candidates), abs=1e-6)
    # Given shifts (the camera solve's feet-row anchor) replace the centring onto the centroids.
    given = np.array([[3, -4], [-2, 5], [0, 0]])
    fixed, f_shifts = _pair_costs(render, o, np.arange(3), params, shift_rc=given)
    np.testing.assert_array_equal(f_shifts, given)
    for i in range(3):
        assert fixed[i] == pytest.approx(silhouette_distance(shifted(render, *given[i]), obs[i], params), abs=1e-6)
        assert searched[i] == pytest.approx(
            silhouette_distance(shifted(render, *s_shifts[i]), obs[i], params), abs=1e-6)


def test_phase_renders_are_the_render_moved_by_their_sub_pixel_offsets():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    verts = body.posed_vertices(forward_kinematics(sk, procedural_swing(sk, 3)))[1]
    cam = look_at_camera((0.0, -6.0, 1.0), (0.0, 0.0, 0.9), fov_x_deg=40.0, width_px=64, height_px=48)
    phases = _phase_renders(verts, body.triangles, cam, 4)
    assert len(phases) == 16
    offsets = sorted({float(o) for _, off in phases for o in off})
    np.testing.assert_allclose(offsets, [-0.375, -0.125, 0.125, 0.375])
    for render, (dr, dc) in phases:
        moved = replace(cam, cx_px=cam.cx_px + dc, cy_px=cam.cy_px + dr)
        np.testing.assert_array_equal(render, rasterize_mask(verts, body.triangles, moved))
    # The phases differ: a figure this small changes pixels with a quarter-pixel move.
    assert len({r.tobytes() for r, _ in phases}) > 8
    (whole, off), = _phase_renders(verts, body.triangles, cam, 1)
    np.testing.assert_array_equal(whole, rasterize_mask(verts, body.triangles, cam))
    np.testing.assert_array_equal(off, [0, 0])


def test_sub_pixel_costs_find_a_figure_moved_by_a_fraction_of_a_pixel(swing_case):
    sk, body, ref, _, cam = swing_case[:5]
    verts = body.posed_vertices(forward_kinematics(sk, ref))
    true_r, true_c = 0.3, -0.2
    moved = replace(cam, cx_px=cam.cx_px + true_c, cy_px=cam.cy_px + true_r)
    obs = np.stack([rasterize_mask(v, body.triangles, moved) for v in verts[30:33]])
    params = AlignmentParams(subpixel_steps=4, shift_search_px=0)
    o = _Observed(obs, params.distance)
    cost, shifts = _phase_costs(_phase_renders(verts[31], body.triangles, cam, 4), o, np.arange(3), params)
    whole, _ = _pair_costs(rasterize_mask(verts[31], body.triangles, cam), o, np.arange(3), params.distance, 1)
    assert cost[1] < whole[1]  # the whole-pixel search cannot reach the moved figure
    np.testing.assert_allclose(shifts[1], [true_r, true_c], atol=0.26)


@pytest.fixture(scope="module")
def swing_case():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 90)
    n_video = 30
    u = np.linspace(0, 1, n_video)
    truth = np.round((u + 0.15 * np.sin(np.pi * u)) / 1.0 * 89).astype(int)  # monotone, non-linear warp
    truth[-1] = 89
    yaw_true, shift_true = 10.0, np.array([0.3, 0.5, 0.0])
    fk_ref = forward_kinematics(sk, ref)
    pivot = np.array([*fk_ref.joint_xyz_m[:, 0, :2].mean(axis=0), fk_ref.joint_xyz_m[..., 2].min()])
    perf = transform_postures(sk, ref.select(truth), yaw_matrix(np.radians(yaw_true)), shift_true, pivot)
    cam = look_at_camera([1.5, -5.0, 1.3], [0.3, 0.5, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    verts = body.posed_vertices(forward_kinematics(sk, perf))
    masks = np.stack([rasterize_mask(v, body.triangles, cam) for v in verts])
    return sk, body, ref, masks, cam, truth, yaw_true, shift_true


def test_alignment_recovers_a_known_warp_and_transform(swing_case):
    sk, body, ref, masks, cam, truth, yaw_true, shift_true = swing_case
    res = align_time(sk, body, ref, masks, cam, AlignmentParams(k=2.0, yaw_offsets_deg=(-10, 0, 10, 20)))
    assert res.status == "ok"
    err = np.abs(res.correspondence - truth)
    assert err.mean() <= 1.0 and err.max() <= 4, err
    assert np.all(np.diff(res.correspondence) > 0)
    assert np.median(res.yaw_deg) == pytest.approx(yaw_true, abs=10.0)
    np.testing.assert_allclose(np.median(res.translation_m, axis=0)[:2], shift_true[:2], atol=0.15)
    assert np.isfinite(res.mean_cost) and res.mean_cost < 0.2
    assert set(res.timings_s) >= {"renders", "costs", "dp"}
    # The transformed reference postures re-render close to the observed silhouettes.
    moved = res.transformed_postures(sk, ref)
    verts = body.posed_vertices(forward_kinematics(sk, moved))
    d = [silhouette_distance(rasterize_mask(v, body.triangles, cam), m) for v, m in zip(verts, masks)]
    assert np.median(d) < 0.3


def test_alignment_with_an_empty_video_frame(swing_case):
    sk, body, ref, masks, cam, truth, *_ = swing_case
    masks = masks.copy()
    masks[12] = False
    res = align_time(sk, body, ref, masks, cam, AlignmentParams(yaw_offsets_deg=(0, 10)))
    assert res.status == "ok" and np.all(np.isfinite(res.frame_cost))
    assert np.abs(res.correspondence - truth).mean() <= 1.5


def _render_case(sk, body, ref, truth, yaw_deg=10.0, shift=(0.3, 0.5, 0.0)):
    fk_ref = forward_kinematics(sk, ref)
    pivot = np.array([*fk_ref.joint_xyz_m[:, 0, :2].mean(axis=0), fk_ref.joint_xyz_m[..., 2].min()])
    perf = transform_postures(sk, ref.select(truth), yaw_matrix(np.radians(yaw_deg)), np.array(shift), pivot)
    cam = look_at_camera([1.5, -5.0, 1.3], [0.3, 0.5, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    verts = body.posed_vertices(forward_kinematics(sk, perf))
    return np.stack([rasterize_mask(v, body.triangles, cam) for v in verts]), cam


def test_alignment_finds_a_smaller_performer():
    """A performer 0.9 times the expert's size, standing where the expert stands: stage 2 finds the size, and the
    matched expert, moved along the camera ray by its translation, re-renders onto the masks."""
    sk = cmu_like_skeleton()
    ref = procedural_swing(sk, 60)
    truth = np.round(np.linspace(0, 59, 25)).astype(int)
    fk_ref = forward_kinematics(sk, ref)
    pivot = np.array([*fk_ref.joint_xyz_m[:, 0, :2].mean(axis=0), fk_ref.joint_xyz_m[..., 2].min()])
    small = replace(sk, rest_offsets_m=sk.rest_offsets_m * 0.9, rest_tail_offsets_m=sk.rest_tail_offsets_m * 0.9)
    perf = ref.select(truth)
    perf = replace(perf, root_translation_m=pivot + 0.9 * (perf.root_translation_m - pivot))
    cam = look_at_camera([0.0, -5.0, 1.2], [0.0, 0.0, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    small_body = mannequin(small)
    masks = np.stack([rasterize_mask(v, small_body.triangles, cam)
                      for v in small_body.posed_vertices(forward_kinematics(small, perf))])
    body = mannequin(sk)
    params = AlignmentParams(yaw_offsets_deg=(0.0,), yaw_refine_deg=0.0)
    res = align_time(sk, body, ref, masks, cam, params)
    assert res.size_factor == pytest.approx(0.9)
    assert res.size_mean_cost[0.9] < res.size_mean_cost[1.0]
    assert np.abs(res.correspondence - truth).mean() <= 1.0
    # Moved along the ray: the expert's root ends farther from the camera than the performer's.
    moved = forward_kinematics(sk, res.transformed_postures(sk, ref)).joint_xyz_m[:, 0]
    assert np.median(moved[:, 1]) > np.median(perf.root_translation_m[:, 1]) + 0.3
    # The expert's size alone explains the masks worse.
    fixed = align_time(sk, body, ref, masks, cam, replace(params, size_factors=()))
    assert fixed.size_factor == 1.0 and fixed.mean_cost > res.mean_cost
    # A size is kept only when it explains the masks clearly better than the expert's.
    gain = 1.0 - res.size_mean_cost[0.9] / res.size_mean_cost[1.0]
    assert gain > params.size_min_gain
    strict = align_time(sk, body, ref, masks, cam, replace(params, size_min_gain=min(1.0, gain + 0.01)))
    assert strict.size_factor == 1.0 and strict.mean_cost == pytest.approx(fixed.mean_cost)


@pytest.fixture(scope="module")
def held_case():
    """A performer who holds the top of the swing for 8 frames, in a clip that starts late and ends early."""
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 90)
    truth = np.concatenate([np.arange(6, 40, 2), np.full(8, 40), np.arange(41, 80, 2)])  # 6 .. 79 of 0 .. 89
    masks, cam = _render_case(sk, body, ref, truth)
    return sk, body, ref, masks, cam, truth


def test_alignment_follows_a_hold_and_open_ends(held_case):
    sk, body, ref, masks, cam, truth = held_case
    res = align_time(sk, body, ref, masks, cam, AlignmentParams(yaw_offsets_deg=(0, 10, 20)))
    assert res.status == "ok"
    err = np.abs(res.correspondence - truth)
    assert err.mean() <= 1.0, err
    hold = slice(17, 25)
    assert np.abs(res.correspondence[hold] - 40).max() <= 2, res.correspondence[hold]
    assert res.correspondence[0] >= 3 and res.correspondence[-1] <= 83  # neither end forced onto the reference's
    # One yaw for the clip, the one tried nearest the truth; its translation varies smoothly.
    assert np.unique(res.yaw_deg).size == 1 and abs(res.yaw_deg[0] - 10.0) <= 7.5
    assert set(res.yaw_mean_cost) >= {0.0, 10.0, 20.0}
    assert np.abs(np.diff(res.translation_m, axis=0)).max() < 0.05
    assert (res.k, res.allow_repeats, res.open_begin, res.open_end) == (1.5, True, True, True)


def test_paper_exact_alignment_cannot_hold(held_case):
    """Eq. 6 as written: closed ends and a strictly increasing C, so the hold and the late start are missed."""
    sk, body, ref, masks, cam, truth = held_case
    paper = AlignmentParams.paper(yaw_offsets_deg=(0, 10, 20))
    assert (paper.step_penalty, paper.curvature_penalty, paper.one_yaw, paper.allow_repeats) == (0, 0, False, None)
    res = align_time(sk, body, ref, masks, cam, paper)
    assert res.status == "ok"
    assert res.correspondence[0] == 0 and res.correspondence[-1] == ref.n_frames - 1
    assert np.all(np.diff(res.correspondence) >= 1)
    default = align_time(sk, body, ref, masks, cam, AlignmentParams(yaw_offsets_deg=(0, 10, 20)))
    assert np.abs(res.correspondence - truth).mean() > np.abs(default.correspondence - truth).mean() + 1.0


def test_alignment_params_are_checked_where_they_are_built():
    for bad in ({"k": 0}, {"yaw_offsets_deg": ()}, {"step_penalty": -1}, {"translation_smoothing_frames": np.nan},
                {"yaw_refine_deg": -2}, {"shift_search_px": -1}, {"min_mean_step": -1}, {"size_factors": (0.9, 3.0)},
                {"subpixel_steps": 0}, {"size_min_gain": -0.1}):
        with pytest.raises(ParameterError, match=next(iter(bad))):
            AlignmentParams(**bad)


def test_a_clip_at_twice_the_reference_frame_rate():
    """L' > L: matched against the reference resampled to sub-frames, C mapped back (error <= 0.5)."""
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 45)
    perf = resample_postures(ref, 89)  # the same motion filmed at twice the rate: C(t') = t' / 2
    truth = np.arange(89) / 2
    cam = look_at_camera([1.5, -5.0, 1.3], [0.0, 0.0, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    verts = body.posed_vertices(forward_kinematics(sk, perf))
    masks = np.stack([rasterize_mask(v, body.triangles, cam) for v in verts])
    res = align_time(sk, body, ref, masks, cam, AlignmentParams(yaw_offsets_deg=(0,)))
    assert res.status == "ok" and res.cost.shape == (89, 45)
    assert np.abs(res.correspondence - truth).max() <= 0.5
    assert np.all(np.diff(res.correspondence) >= 0) and res.correspondence.max() <= 44
    # Without the resampling the curvature penalty makes C hold, then lag (integer steps below 1 must alternate).
    plain = align_time(sk, body, ref, masks, cam, AlignmentParams(yaw_offsets_deg=(0,), min_mean_step=0))
    assert np.abs(plain.correspondence - truth).mean() > 1.0
