import numpy as np
import pytest

from sportreg.core.body.posture_error import posture_error_deg
from sportreg.core.body.rotations import quat_to_matrix, rotvec_to_quat
from sportreg.core.errors import ParameterError
from sportreg.core.postures.bp import BPParams, BodyTree, posture_energy, run_bp
from sportreg.core.postures.sweep import LimbSweepParams, limb_sweep


def in_image_turn(tree, joint, angle_deg, camera, r, x):
    """Node arrays with ``joint``'s subtree turned by ``angle_deg`` about the viewing ray through its joint."""
    r, x = np.array(r), np.array(x)
    k = [tree.skeleton.joint_names[j] for j in tree.nodes].index(joint)
    ray = x[k] - camera.center_world_m
    turn = quat_to_matrix(rotvec_to_quat(np.radians(angle_deg) * ray / np.linalg.norm(ray)))
    for j in [k] + tree.descendants[k]:
        x[j] = x[k] + turn @ (x[j] - x[k])
        r[j] = turn @ r[j]
    return r, x


@pytest.fixture(scope="module")
def turned_arm(swing_frame):
    """The swing frame's left arm turned 30 deg and its forearm another 15 deg in the image plane: the start, around
    which the prior is centred (as stage 3's prior is centred on the expert)."""
    sk, body, truth, cam, obs = swing_frame
    exact = BodyTree(sk, body, truth)
    r, x = in_image_turn(exact, "LeftArm", 30.0, cam, exact.r0, exact.x0)
    r, x = in_image_turn(exact, "LeftForeArm", 15.0, cam, r, x)
    start = exact.posture(r, x)
    return sk, body, truth, cam, obs, start


def arm_errors(sk, truth, posture):
    err = posture_error_deg(sk, truth, posture).per_bone_deg[0]
    return err[sk.index("LeftArm")], err[sk.index("LeftForeArm")]


def test_the_sweep_finds_a_limb_turned_in_the_image(turned_arm):
    sk, body, truth, cam, obs, start = turned_arm
    tree = BodyTree(sk, body, start)
    assert min(arm_errors(sk, truth, start)) > 15.0
    out = limb_sweep(tree, tree.r0, tree.x0, obs, cam, BPParams(), None, LimbSweepParams(step_deg=5.0))
    swept = tree.posture(out.rotations, out.positions)
    upper, fore = arm_errors(sk, truth, swept)
    assert upper < 3.0 and fore < 3.0
    assert out.turns_deg["LeftArm"] == pytest.approx((-30.0, -15.0), abs=5.0)
    assert out.turns_deg["RightArm"] == (0.0, 0.0)  # the limbs that fit stay
    e_start = posture_energy(tree, start, obs, cam)[0]
    e_out = posture_energy(tree, swept, obs, cam)[0]
    assert e_out == pytest.approx(e_start - out.energy_gain, abs=1e-6)
    # The input arrays are not changed.
    np.testing.assert_array_equal(tree.r0, BodyTree(sk, body, start).r0)


def test_the_sweep_in_run_bp_keeps_what_bp_cannot_reach(turned_arm):
    sk, body, truth, cam, obs, start = turned_arm
    small = dict(n_particles=8, n_iterations=3, seed=1, polish=None)
    plain, _ = run_bp(sk, body, start, obs, cam, BPParams(**small))
    for when in ("after_bp", "before_bp"):
        swept, _ = run_bp(sk, body, start, obs, cam, BPParams(**small, sweep=LimbSweepParams(when=when)))
        assert "sweep" in swept.message
        assert max(arm_errors(sk, truth, swept.estimate)) < 6.0
        assert swept.final_distance < 0.7 * plain.final_distance
    assert min(arm_errors(sk, truth, plain.estimate)) > 10.0  # without it BP stays near the start


def test_bad_sweep_parameters_are_named(swing_frame):
    sk, body, truth, cam, obs = swing_frame
    with pytest.raises(ParameterError, match="step_deg"):
        LimbSweepParams(step_deg=0.0)
    with pytest.raises(ParameterError, match="when"):
        LimbSweepParams(when="later")
    tree = BodyTree(sk, body, truth)
    with pytest.raises(ParameterError, match="chains"):
        limb_sweep(tree, tree.r0, tree.x0, obs, cam, BPParams(), None, LimbSweepParams(chains=(("Nose", None),)))


def test_a_settings_table_turns_the_sweep_on():
    from sportreg.core.io.settings import apply_settings
    from sportreg.core.refinement.registration import RegistrationParams
    params = apply_settings(RegistrationParams(), {"bp": {"sweep": {"when": "before_bp", "step_deg": 5.0}}}, "s.toml")
    assert params.bp.sweep == LimbSweepParams(when="before_bp", step_deg=5.0)
    assert RegistrationParams().bp.sweep is None
    with pytest.raises(ParameterError, match="s.toml.*bp.sweep.steps"):
        apply_settings(RegistrationParams(), {"bp": {"sweep": {"steps": 5.0}}}, "s.toml")


def test_a_limb_that_fits_is_not_pulled_back_to_the_prior(turned_arm):
    sk, body, truth, cam, obs, start = turned_arm
    tree = BodyTree(sk, body, start)  # the prior's centre is the turned arm, the estimate the truth
    exact = BodyTree(sk, body, truth)
    out = limb_sweep(tree, exact.r0, exact.x0, obs, cam, BPParams(), None, LimbSweepParams())
    assert all(v == (0.0, 0.0) for v in out.turns_deg.values()) and out.energy_gain == 0.0
    np.testing.assert_array_equal(out.rotations, exact.r0)
