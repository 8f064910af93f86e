import numpy as np
import pytest

from sportreg.core.postures.bp import BPParams, BodyTree, run_bp
from sportreg.core.postures.contour_fit import ContourFitParams, _Fitter, contour_fit, mask_outline
from sportreg.core.errors import ParameterError
from sportreg.core.body.joint_limits import cmu_default_limits
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.body.rotations import axis_angle_to_quat, quat_multiply
from sportreg.core.imaging.silhouette import silhouette_distance
from sportreg.core.body.skeleton import PostureSequence, forward_kinematics


@pytest.fixture(scope="module")
def scene(swing_frame):
    return (*swing_frame, cmu_default_limits(swing_frame[0]))


def moved(sk, posture, joint=None, angle_deg=0.0, shift_m=(0.0, 0.0, 0.0)):
    local = np.array(posture.local_rotations_wxyz)
    if joint is not None:
        j = sk.index(joint)
        local[0, j] = quat_multiply(local[0, j], axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), np.radians(angle_deg)))
    return PostureSequence(posture.root_translation_m + np.asarray(shift_m), local, posture.fps, 0)


def distance(sk, body, posture, cam, obs):
    return silhouette_distance(rasterize_mask(body.posed_vertices(forward_kinematics(sk, posture), 0),
                                             body.triangles, cam), obs)


def test_outline_midpoints_and_outward_normals():
    mask = np.zeros((6, 8), dtype=bool)
    mask[2:4, 4:7] = True  # rows 2-3, columns 4-6
    pts, normals = mask_outline(mask)
    assert len(pts) == 2 * (3 + 2)
    got = {(float(c), float(r)): tuple(n) for (c, r), n in zip(pts, normals)}
    assert got[(5.5, 2.0)] == (0.0, -1.0)  # top edge, between rows 1 and 2 at column 5's centre
    assert got[(5.5, 4.0)] == (0.0, 1.0)
    assert got[(4.0, 2.5)] == (-1.0, 0.0)
    assert got[(7.0, 3.5)] == (1.0, 0.0)
    # The image border counts as outside.
    full = np.ones((2, 2), dtype=bool)
    assert len(mask_outline(full)[0]) == 8


def test_point_jacobian_matches_finite_differences(scene):
    sk, body, truth, cam, obs, _ = scene
    tree = BodyTree(sk, body, truth)
    fitter = _Fitter(tree, obs, cam, ContourFitParams())
    r, x = np.array(tree.r0), np.array(tree.x0)
    nodes = np.concatenate([np.full(len(tree.meshes[k][0]), k) for k in range(len(tree.nodes))])
    points = np.concatenate([tree.world_vertices(k, r[k], x[k]) for k in range(len(tree.nodes))])
    jac = fitter.point_jacobian(points, nodes, x)
    rng = np.random.default_rng(0)
    delta = rng.normal(scale=1e-5, size=jac.shape[2])
    new_r, new_x = fitter.apply(r, x, delta)
    moved_pts = np.concatenate([tree.world_vertices(k, new_r[k], new_x[k]) for k in range(len(tree.nodes))])
    predicted = points + jac @ delta
    change = np.abs(moved_pts - points).max()
    assert change > 1e-6
    assert np.abs(moved_pts - predicted).max() < 1e-3 * change


def joint_px_error(sk, cam, posture, truth):
    uv = cam.project(forward_kinematics(sk, posture).joint_xyz_m[0])[0]
    uv0 = cam.project(forward_kinematics(sk, truth).joint_xyz_m[0])[0]
    return np.linalg.norm(uv - uv0, axis=1)


def test_fit_brings_the_joints_back_to_sub_pixel(scene):
    sk, body, truth, cam, obs, limits = scene
    start = moved(sk, truth, "LeftArm", 12.0, (0.03, 0.0, 0.02))
    tree = BodyTree(sk, body, truth)  # the prior's centre is the truth here
    res = contour_fit(tree, start, obs, cam, BPParams(), limits)
    assert res.status == "ok"
    assert res.start_distance == pytest.approx(distance(sk, body, start, cam, obs))
    assert res.final_distance == pytest.approx(distance(sk, body, res.posture, cam, obs))
    assert res.final_distance < 0.2 * res.start_distance
    # The joints' projections: ~2 px off at the start, sub-pixel after (depth is what a silhouette cannot see).
    assert np.median(joint_px_error(sk, cam, start, truth)) > 1.5
    assert np.median(joint_px_error(sk, cam, res.posture, truth)) < 0.3
    again = contour_fit(tree, start, obs, cam, BPParams(), limits)
    np.testing.assert_array_equal(again.posture.local_rotations_wxyz, res.posture.local_rotations_wxyz)
    # No joint is left outside limits the start kept.
    v_start = limits.violation_deg(start.local_rotations_wxyz)[0]
    assert np.all(limits.violation_deg(res.posture.local_rotations_wxyz)[0] <= v_start + 1e-3)


def test_a_fitting_posture_is_kept(scene):
    sk, body, truth, cam, obs, limits = scene
    res = contour_fit(BodyTree(sk, body, truth), truth, obs, cam, BPParams(), limits)
    assert res.start_distance == pytest.approx(0.0, abs=1e-12)
    assert res.status == "not_better" and res.posture is truth


def test_bad_parameters_are_named():
    with pytest.raises(ParameterError, match="accept_on"):
        ContourFitParams(accept_on="pixels")
    with pytest.raises(ParameterError, match="n_iterations"):
        ContourFitParams(n_iterations=0)
    with pytest.raises(ParameterError, match="depth_stay_deg"):
        ContourFitParams(depth_stay_deg=-1.0)


def test_run_bp_fits_contours_before_the_descent(scene):
    from sportreg.core.synthetic.protocol import perturb_postures
    sk, body, truth, cam, obs, _ = scene
    init = perturb_postures(sk, truth, 10.0, np.random.default_rng(3))
    base = BPParams(n_particles=8, n_iterations=3, seed=2, polish=None)
    plain, _ = run_bp(sk, body, init, obs, cam, BPParams(n_particles=8, n_iterations=3, seed=2, polish=None,
                                                       contour_fit=None))
    fitted, _ = run_bp(sk, body, init, obs, cam, base)
    assert plain.history == fitted.history  # the same BP before the fit
    assert fitted.final_distance == pytest.approx(distance(sk, body, fitted.estimate, cam, obs))
    assert fitted.final_distance < min(fitted.history)
    assert "contour fit ok" in fitted.message


@pytest.mark.parametrize("shape,image_factor", [("gaussian", 1.0), ("cauchy", 1.0), ("gaussian", 3.0),
                                                ("cauchy", 3.0)])
def test_prior_residuals_carry_the_prior(scene, shape, image_factor):
    """The fit's prior residuals have half their squared norm equal to BP's -log prior, for either shape, with
    and without the image-swing weighting."""
    from sportreg.core.postures.body_tree import image_swing, turn_log_prior
    sk, body, truth, cam, obs, _ = scene
    tree = BodyTree(sk, body, truth)
    fk = forward_kinematics(sk, moved(sk, moved(sk, truth, "LeftArm", 50.0), "RightLeg", 8.0))
    r = np.array(fk.rotation_matrices[0, list(tree.nodes)])
    x = np.array(fk.joint_xyz_m[0, list(tree.nodes)])
    fitter = _Fitter(tree, np.zeros_like(obs), cam, ContourFitParams())  # no outline: the prior rows alone
    prior_rad = np.radians(10.0)
    image = image_swing(BPParams(prior_image_factor=image_factor), x, cam)
    res, _ = fitter.residuals(r, x, prior_rad, shape, False, image)
    expected = -sum(float(turn_log_prior(tree, k, r, r[k][None], prior_rad, shape, image)[0])
                    for k in range(len(tree.nodes)))
    assert expected > 1.0
    assert 0.5 * float(res @ res) == pytest.approx(expected, rel=1e-9)


def test_image_swing_weighs_the_turn_about_the_viewing_ray(scene):
    """With factor f, turning a forearm by a about the viewing ray through its elbow costs what a/f costs without
    the weighting; the same turn about the segment itself (a twist) costs as much as without it."""
    from sportreg.core.postures.body_tree import ImageSwing, segment_axes, turn_log_prior
    from sportreg.core.body.rotations import quat_to_matrix, rotvec_to_quat
    sk, body, truth, cam, _, _ = scene
    tree = BodyTree(sk, body, truth)
    r, x = np.array(tree.r0), np.array(tree.x0)
    k = tree.nodes.index(sk.index("LeftForeArm"))
    ray, _, seg = segment_axes(tree, k, r, x, cam.center_world_m)
    image = ImageSwing(est_x=x, camera_centre_m=cam.center_world_m, factor=3.0)
    prior_rad, a = np.radians(10.0), np.radians(24.0)

    def cost(axis, angle, img):
        new_r = quat_to_matrix(rotvec_to_quat(angle * axis))[None] @ r[k]
        return float(turn_log_prior(tree, k, r, new_r, prior_rad, "gaussian", img)[0])
    assert cost(ray, a, image) == pytest.approx(cost(ray, a / 3.0, None), rel=1e-6)
    assert cost(seg, a, image) == pytest.approx(cost(seg, a, None), rel=1e-6)
    assert cost(ray, a, None) < -2.0  # the turn is far enough for the weighting to matter


def test_weighted_prior_rows_jacobian_matches_finite_differences(scene):
    from sportreg.core.postures.body_tree import image_swing
    sk, body, truth, cam, obs, _ = scene
    tree = BodyTree(sk, body, truth)
    fk = forward_kinematics(sk, moved(sk, moved(sk, truth, "LeftForeArm", 20.0), "RightLeg", 8.0))
    r = np.array(fk.rotation_matrices[0, list(tree.nodes)])
    x = np.array(fk.joint_xyz_m[0, list(tree.nodes)])
    fitter = _Fitter(tree, np.zeros_like(obs), cam, ContourFitParams())
    prior_rad = np.radians(10.0)
    image = image_swing(BPParams(prior_image_factor=3.0), x, cam)
    res, jac = fitter.residuals(r, x, prior_rad, "gaussian", True, image)
    delta = np.random.default_rng(1).normal(scale=1e-5, size=jac.shape[1])
    new_r, new_x = fitter.apply(r, x, delta)
    res_new, _ = fitter.residuals(new_r, new_x, prior_rad, "gaussian", False, image)
    change = np.abs(res_new - res).max()
    assert change > 1e-6
    # First order: the weighting axes are held over the step, and the turns are not small (20 deg).
    assert np.abs(res_new - (res + jac @ delta)).max() < 0.1 * change


def test_posture_energy_is_the_silhouette_term_plus_the_prior(scene):
    """At the initial posture the prior term is 0 and the energy is d_S / scale; two turns away from it (50 deg at
    one joint, 8 at another) the prior term is their two -log priors and d_S is that of the rendered body."""
    from sportreg.core.postures.bp import posture_energy
    sk, body, truth, cam, obs, _ = scene
    tree = BodyTree(sk, body, truth)
    params = BPParams()
    energy, d, prior = posture_energy(tree, truth, obs, cam, params)
    assert prior == pytest.approx(0.0, abs=1e-9)
    assert d == pytest.approx(distance(sk, body, truth, cam, obs), abs=1e-12)
    assert energy == pytest.approx(d / params.similarity_scale)
    turned = moved(sk, moved(sk, truth, "LeftArm", 50.0), "RightLeg", 8.0)
    energy, d, prior = posture_energy(tree, turned, obs, cam, params)
    u2 = (np.array([50.0, 8.0]) / params.prior_deg) ** 2
    assert prior == pytest.approx(float(np.log1p(0.5 * u2).sum()), rel=1e-6)
    assert d == pytest.approx(distance(sk, body, turned, cam, obs), abs=1e-12)
    assert d > 0.02 and energy == pytest.approx(d / params.similarity_scale + prior)
