from dataclasses import replace

import numpy as np
import pytest

from sportreg.core.body.model import mannequin
from sportreg.core.postures.bp import BPParams, run_bp
from sportreg.core.camera.pinhole import look_at_camera
from sportreg.core.postures.candidates import make_candidates, segment_ends
from sportreg.core.errors import ParameterError
from sportreg.core.body.joint_limits import cmu_default_limits
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.imaging.silhouette import silhouette_distance
from sportreg.core.body.skeleton import forward_kinematics
from sportreg.core.synthetic.protocol import perturb_postures


@pytest.fixture(scope="module")
def frame():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 40)
    truth = ref.select([25])
    cam = look_at_camera([2.0, -4.0, 1.2], [0, 0, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    obs = rasterize_mask(body.posed_vertices(forward_kinematics(sk, truth), 0), body.triangles, cam)
    init = perturb_postures(sk, truth, 10.0, np.random.default_rng(3))
    params = BPParams(n_particles=16, n_iterations=3, seed=7)
    res, tree = run_bp(sk, body, init, obs, cam, params)
    return sk, body, cam, obs, init, params, res, tree


def node_points(tree, posture):
    fk = forward_kinematics(tree.skeleton, posture)
    joints = fk.joint_xyz_m[0, list(tree.nodes)]
    ends = segment_ends(tree)
    leaf_tails = [fk.tail_xyz_m[0, j] for k, j in enumerate(tree.nodes) if len(tree.children[k]) == 0]
    return np.vstack([joints, leaf_tails]), ends


def test_flips_keep_projections_and_bone_lengths(frame):
    sk, body, cam, obs, init, params, res, tree = frame
    cs = make_candidates(tree, res, obs, cam, cmu_default_limits(sk), n_candidates=12)
    assert len(cs.postures) >= 3 and cs.flipped[0] == ()
    first, _ = node_points(tree, cs.postures[0])
    uv0, _ = cam.project(first)
    for posture, combo in zip(cs.postures[1:], cs.flipped[1:]):
        pts, _ = node_points(tree, posture)
        uv, _ = cam.project(pts)
        np.testing.assert_allclose(uv, uv0, atol=0.01)
        fk = forward_kinematics(sk, posture).joint_xyz_m[0]
        lengths = np.linalg.norm(fk[1:] - fk[sk.parent_indices[1:]], axis=-1)
        np.testing.assert_allclose(lengths, np.linalg.norm(sk.rest_offsets_m[1:], axis=1), atol=1e-6)
        assert not np.allclose(pts, first, atol=1e-4)  # a flip really moves something in depth


def test_candidates_respect_limits_and_are_deterministic(frame):
    sk, body, cam, obs, init, params, res, tree = frame
    limits = cmu_default_limits(sk)
    cs = make_candidates(tree, res, obs, cam, limits, n_candidates=12)
    first_violation = limits.violation_deg(cs.postures[0].local_rotations_wxyz)[0]
    for p in cs.postures[1:]:
        assert np.all(limits.violation_deg(p.local_rotations_wxyz)[0] <= first_violation + 1e-3)
    again, _ = run_bp(sk, body, init, obs, cam, params)
    for a, b in zip(again.weights, res.weights):
        np.testing.assert_array_equal(a, b)
    cs2 = make_candidates(tree, again, obs, cam, limits, n_candidates=12)
    assert cs2.flipped == cs.flipped
    np.testing.assert_allclose(cs2.distances, cs.distances)
    assert np.all(np.isfinite(cs.distances)) and len(res.history) == params.n_iterations


def test_result_reports_status_spread_and_iterations(frame):
    sk, body, cam, obs, init, params, res, tree = frame
    cs = make_candidates(tree, res, obs, cam, cmu_default_limits(sk), n_candidates=4)
    # The perturbed start fits worse than what BP finds: d_S must go down and the status say so.
    assert res.status == "ok" and min(res.history) < res.start_distance
    assert cs.status == "ok" and cs.n_iterations == params.n_iterations
    assert cs.spread_deg.shape == (len(tree.nodes),) and np.all(cs.spread_deg >= 0)


def test_empty_observation_keeps_the_initial_posture(frame):
    sk, body, cam, obs, init, params, res, tree = frame
    empty = np.zeros_like(obs)
    bp, tree2 = run_bp(sk, body, init, empty, cam, params)
    assert bp.status == "empty_observation"
    np.testing.assert_allclose(bp.estimate.local_rotations_wxyz, init.local_rotations_wxyz)
    cs = make_candidates(tree2, bp, empty, cam, cmu_default_limits(sk), n_candidates=4)
    assert cs.status == "empty_observation" and cs.n_iterations == 0 and len(cs.postures) >= 1


def test_observation_of_the_wrong_size_is_refused(frame):
    sk, body, cam, obs, init, params, res, tree = frame
    with pytest.raises(ParameterError, match="observed"):
        run_bp(sk, body, init, obs[:-1], cam, params)


def test_first_candidate_is_bp_estimate_connected(frame):
    # The first candidate keeps every segment's depth order of BP's estimate, so rebuilding it from its
    # projections must give the estimate back (a wrong near/far convention moves segments seen across the view).
    sk, body, cam, obs, init, params, res, tree = frame
    cs = make_candidates(tree, res, obs, cam, cmu_default_limits(sk), n_candidates=2)
    a = forward_kinematics(sk, res.estimate).joint_xyz_m[0]
    b = forward_kinematics(sk, cs.postures[0]).joint_xyz_m[0]
    np.testing.assert_allclose(b, a, atol=1e-6)
    ref_first = make_candidates(tree, res, obs, cam, cmu_default_limits(sk), n_candidates=2, depth_order="reference")
    assert ref_first.flipped[0] == ()
    with pytest.raises(ParameterError, match="depth_order"):
        make_candidates(tree, res, obs, cam, cmu_default_limits(sk), depth_order="sideways")


def test_flips_change_a_segment_by_at_least_min_flip_deg(frame):
    sk, body, cam, obs, init, params, res, tree = frame
    ends = segment_ends(tree)
    cs = make_candidates(tree, res, obs, cam, cmu_default_limits(sk), n_candidates=12, min_flip_deg=10.0)

    def seg_dirs(p):
        fk = forward_kinematics(sk, p)
        r = fk.rotation_matrices[0, list(tree.nodes)]
        return {k: r[k] @ ends[k] / np.linalg.norm(ends[k]) for k in cs.segment_nodes}
    first = seg_dirs(cs.postures[0])
    assert len(cs.postures) > 1
    for p, combo in zip(cs.postures[1:], cs.flipped[1:]):
        d = seg_dirs(p)
        turned = max(np.degrees(np.arccos(np.clip(d[k] @ first[k], -1, 1))) for k in combo)
        assert turned >= 10.0 - 1e-6
    few = make_candidates(tree, res, obs, cam, cmu_default_limits(sk), n_candidates=12, min_flip_deg=179.0)
    assert few.flipped == [()]


def test_bp_distance_history_is_that_of_a_full_render(frame):
    # BP keeps each node's pixels and composes masks from them: the d_S it reports for its best iteration must
    # be that of rendering the whole body at that estimate from scratch.
    sk, body, cam, obs, init, params, res, tree = frame
    plain, tree = run_bp(sk, body, init, obs, cam, replace(params, polish=None, contour_fit=None))  # best iteration's
    for r in (plain, res):
        verts, tris = tree.combined_mesh(range(len(tree.nodes)), r.estimate_rotations, r.estimate_positions)
        assert silhouette_distance(rasterize_mask(verts, tris, cam), obs) == pytest.approx(r.final_distance, abs=1e-12)
    assert plain.final_distance == min(plain.history) < plain.start_distance


def test_several_starts_keep_the_run_with_the_lowest_distance(frame):
    from sportreg.core.postures.bp import START_SEED_STEP
    sk, body, cam, obs, init, params, res, tree = frame
    params = replace(params, polish=None, contour_fit=None)
    singles = [run_bp(sk, body, init, obs, cam, replace(params, seed=params.seed + START_SEED_STEP * k))[0]
               for k in range(3)]
    assert len({round(s.final_distance, 12) for s in singles}) > 1  # the seeds do lead to different estimates
    best, _ = run_bp(sk, body, init, obs, cam, replace(params, n_starts=3))
    k = int(np.argmin([s.final_distance for s in singles]))
    assert best.final_distance == singles[k].final_distance
    np.testing.assert_array_equal(best.estimate.local_rotations_wxyz, singles[k].estimate.local_rotations_wxyz)
    assert f"start {k + 1} of 3" in best.message
    with pytest.raises(ParameterError, match="n_starts"):
        BPParams(n_starts=0)
