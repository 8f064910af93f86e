import numpy as np
import pytest

from sportreg.core.postures.bp import BPParams, BodyTree
from sportreg.core.errors import ParameterError
from sportreg.core.postures.polish import PolishParams, polish
from sportreg.core.body.posture_error import posture_error_deg
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.body.rotations import axis_angle_to_quat, quat_multiply
from sportreg.core.imaging.silhouette import silhouette_distance
from sportreg.core.body.skeleton import PostureSequence, forward_kinematics


@pytest.fixture(scope="module")
def scene(swing_frame):
    return swing_frame


def turned(sk, posture, joint, axis, angle_deg):
    local = np.array(posture.local_rotations_wxyz)
    j = sk.index(joint)
    local[0, j] = quat_multiply(local[0, j], axis_angle_to_quat(np.asarray(axis, float), np.radians(angle_deg)))
    return PostureSequence(posture.root_translation_m, local, posture.fps, 0)


def distance(sk, body, posture, cam, obs):
    return silhouette_distance(rasterize_mask(body.posed_vertices(forward_kinematics(sk, posture), 0),
                                             body.triangles, cam), obs)


def test_descent_brings_a_turned_arm_back(scene):
    sk, body, truth, cam, obs = scene
    start = turned(sk, truth, "LeftArm", [1.0, 0.0, 0.0], 12.0)
    tree = BodyTree(sk, body, truth)  # the prior's centre is the truth here
    out, before, after = polish(tree, start, obs, cam, BPParams())
    arm = sk.index("LeftArm")
    err_start = posture_error_deg(sk, truth, start).per_bone_deg[0, arm]
    err_out = posture_error_deg(sk, truth, out).per_bone_deg[0, arm]
    assert err_start > 8.0
    assert err_out < 0.3 * err_start
    assert before == pytest.approx(distance(sk, body, start, cam, obs))
    assert after == pytest.approx(distance(sk, body, out, cam, obs))
    assert after < 0.5 * before
    again = polish(tree, start, obs, cam, BPParams())[0]
    np.testing.assert_array_equal(again.local_rotations_wxyz, out.local_rotations_wxyz)


def test_descent_keeps_a_fitting_posture(scene):
    sk, body, truth, cam, obs = scene
    out, before, after = polish(BodyTree(sk, body, truth), truth, obs, cam, BPParams())
    assert before == pytest.approx(0.0, abs=1e-12) and after == pytest.approx(0.0, abs=1e-12)
    assert posture_error_deg(sk, truth, out).mean_deg[0] < 1e-6


def test_bad_parameters_are_named():
    with pytest.raises(ParameterError, match="steps_deg"):
        PolishParams(steps_deg=(4.0, 2.0), root_steps_m=(0.01,))
    with pytest.raises(ParameterError, match="sweeps_per_step"):
        PolishParams(sweeps_per_step=0)


def test_run_bp_ends_with_the_descent(scene):
    from sportreg.core.postures.bp import run_bp
    from sportreg.core.synthetic.protocol import perturb_postures
    sk, body, truth, cam, obs = scene
    init = perturb_postures(sk, truth, 10.0, np.random.default_rng(3))
    plain, _ = run_bp(sk, body, init, obs, cam, BPParams(n_particles=8, n_iterations=3, seed=2, polish=None,
                                                       contour_fit=None))
    fitted, _ = run_bp(sk, body, init, obs, cam, BPParams(n_particles=8, n_iterations=3, seed=2))
    assert plain.history == fitted.history  # the same BP before the descent
    assert plain.final_distance == pytest.approx(min(plain.history))
    assert fitted.final_distance == pytest.approx(distance(sk, body, fitted.estimate, cam, obs))
    assert fitted.final_distance < min(fitted.history)
    assert "descent" in fitted.message and "contour fit" in fitted.message
