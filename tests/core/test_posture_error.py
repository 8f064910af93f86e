import numpy as np
import pytest

from sportreg.core.body.joint_limits import cmu_default_limits
from sportreg.core.body.posture_error import posture_error_deg
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.body.skeleton import PostureSequence, transform_postures, yaw_matrix


@pytest.fixture
def swing():
    sk = cmu_like_skeleton()
    return sk, procedural_swing(sk, 20)


def test_identical_postures_have_no_error(swing):
    sk, ps = swing
    err = posture_error_deg(sk, ps, ps)
    np.testing.assert_allclose(err.mean_deg, 0.0, atol=1e-6)
    np.testing.assert_allclose(err.facing_diff_deg, 0.0, atol=1e-6)


def test_placement_and_facing_do_not_count_but_are_reported(swing):
    sk, ps = swing
    moved = transform_postures(sk, ps, yaw_matrix(np.radians(35.0)), [1.0, -2.0, 0.0], [0.0, 0.0, 0.0])
    err = posture_error_deg(sk, ps, moved)
    np.testing.assert_allclose(err.mean_deg, 0.0, atol=1e-5)
    np.testing.assert_allclose(np.nanmax(err.rotation_deg), 0.0, atol=1e-5)
    np.testing.assert_allclose(err.facing_diff_deg, 35.0, atol=1e-6)


def test_one_bent_elbow_is_one_bone_off_by_its_angle(swing):
    sk, ps = swing
    limits = cmu_default_limits(sk)
    comps = limits.components_deg(ps.local_rotations_wxyz)
    j = sk.index("LeftForeArm")
    comps[:, j, 2] += 25.0  # swing about b by 25 deg: the forearm direction turns 25 deg
    bent = PostureSequence(ps.root_translation_m, limits.from_components_deg(comps), ps.fps, ps.start_frame)
    err = posture_error_deg(sk, ps, bent)
    np.testing.assert_allclose(err.per_bone_deg[:, j], 25.0, atol=1e-5)
    # Its children move with it (same direction change), everything else is unchanged.
    moved = {sk.joint_names[k] for k in np.nonzero(np.nan_to_num(err.per_bone_deg).max(axis=0) > 1e-3)[0]}
    subtree = {"LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb"}
    assert moved == {n for n in subtree if err.scored[sk.index(n)]} and "LeftForeArm" in moved
    n_scored = err.scored.sum()
    assert err.mean_deg[0] == pytest.approx(np.nansum(err.per_bone_deg[0]) / n_scored)


def test_twist_counts_only_in_the_rotation_figure(swing):
    sk, ps = swing
    limits = cmu_default_limits(sk)
    comps = limits.components_deg(ps.local_rotations_wxyz)
    j = sk.index("LeftUpLeg")
    comps[:, j, 1] += 20.0  # twist about the thigh's own axis
    twisted = PostureSequence(ps.root_translation_m, limits.from_components_deg(comps), ps.fps, ps.start_frame)
    err = posture_error_deg(sk, ps, twisted)
    np.testing.assert_allclose(err.per_bone_deg[:, j], 0.0, atol=1e-5)
    np.testing.assert_allclose(err.rotation_deg[:, j], 20.0, atol=1e-5)


def _turned_locally(sk, ps, joint, axis_local, angle_deg):
    """``ps`` with joint's local rotation followed by a turn about ``axis_local`` (the joint's own frame)."""
    from sportreg.core.body.rotations import axis_angle_to_quat, quat_multiply
    j = sk.index(joint)
    rots = ps.local_rotations_wxyz.copy()
    rots[:, j] = quat_multiply(rots[:, j], axis_angle_to_quat(np.asarray(axis_local, float), np.radians(angle_deg)))
    return PostureSequence(ps.root_translation_m, rots, ps.fps, ps.start_frame)


def test_identical_postures_give_zero_for_every_bone(swing):
    sk, ps = swing
    for postures in (ps, sk.rest_posture(3)):
        err = posture_error_deg(sk, postures, postures)
        np.testing.assert_allclose(err.per_bone_deg[:, err.scored], 0.0, atol=1e-5)
        np.testing.assert_allclose(err.rotation_deg[:, err.scored], 0.0, atol=1e-5)
        np.testing.assert_allclose(err.mean_deg, 0.0, atol=1e-6)


@pytest.mark.parametrize("leaf", ["LeftToeBase", "Head"])
def test_a_leaf_swung_by_30_deg_is_30_deg_on_that_bone_only(swing, leaf):
    sk, ps = swing
    j = sk.index(leaf)
    assert not sk.children(j)  # a leaf: nothing else moves with it
    along = sk.rest_tail_offsets_m[j] / np.linalg.norm(sk.rest_tail_offsets_m[j])
    across = np.cross(along, [1.0, 0.0, 0.0] if abs(along[0]) < 0.9 else [0.0, 1.0, 0.0])
    err = posture_error_deg(sk, ps, _turned_locally(sk, ps, leaf, across / np.linalg.norm(across), 30.0))
    np.testing.assert_allclose(err.per_bone_deg[:, j], 30.0, atol=1e-5)
    others = np.delete(err.per_bone_deg, j, axis=1)
    np.testing.assert_allclose(others[np.isfinite(others)], 0.0, atol=1e-5)
    assert err.scored[j]
    np.testing.assert_allclose(err.mean_deg, 30.0 / err.scored.sum(), atol=1e-6)
    np.testing.assert_allclose(err.rotation_deg[:, j], 30.0, atol=1e-5)


def test_a_leaf_twisted_about_its_own_axis_changes_only_the_rotation_figure(swing):
    sk, ps = swing
    j = sk.index("Head")
    along = sk.rest_tail_offsets_m[j] / np.linalg.norm(sk.rest_tail_offsets_m[j])
    err = posture_error_deg(sk, ps, _turned_locally(sk, ps, "Head", along, 40.0))
    np.testing.assert_allclose(err.per_bone_deg[:, err.scored], 0.0, atol=1e-5)
    np.testing.assert_allclose(err.mean_deg, 0.0, atol=1e-6)
    np.testing.assert_allclose(err.rotation_deg[:, j], 40.0, atol=1e-5)
    others = np.delete(err.rotation_deg, j, axis=1)
    np.testing.assert_allclose(others[np.isfinite(others)], 0.0, atol=1e-5)


def test_translating_the_whole_body_gives_zero(swing):
    sk, ps = swing
    moved = PostureSequence(ps.root_translation_m + [2.5, -1.0, 0.4], ps.local_rotations_wxyz, ps.fps, ps.start_frame)
    err = posture_error_deg(sk, ps, moved)
    np.testing.assert_allclose(err.mean_deg, 0.0, atol=1e-6)
    np.testing.assert_allclose(np.nanmax(err.per_bone_deg), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.nanmax(err.rotation_deg), 0.0, atol=1e-5)
    np.testing.assert_allclose(err.facing_diff_deg, 0.0, atol=1e-6)
