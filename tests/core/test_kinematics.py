import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sportreg.core.body import rotations as rot
from sportreg.core.errors import ParameterError, SkeletonMismatchError
from sportreg.core.body.skeleton import (PostureSequence, Skeleton, forward_kinematics, local_rotations_from_world,
                                    match_joint_names)

IDENTITY = [1.0, 0.0, 0.0, 0.0]


def three_joint_chain():
    """Root at (1, 2, 3); each bone 1 m long along its joint's +Y; rest frames all identity."""
    return Skeleton(("root", "mid", "tip"), [-1, 0, 1],
                    [[1.0, 2.0, 3.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
                    [IDENTITY] * 3, [[0.0, 1.0, 0.0]] * 3)


def test_fk_three_joint_chain_by_hand():
    sk = three_joint_chain()
    qz90 = rot.axis_angle_to_quat([0, 0, 1], np.pi / 2)
    qx90 = rot.axis_angle_to_quat([1, 0, 0], np.pi / 2)
    postures = PostureSequence(
        root_translation_m=[[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]],
        local_rotations_wxyz=[[IDENTITY, IDENTITY, IDENTITY], [qz90, qx90, IDENTITY]],
    )
    fk = forward_kinematics(sk, postures)
    # Frame 0: straight up the Y axis from the root.
    np.testing.assert_allclose(fk.joint_xyz_m[0], [[1, 2, 3], [1, 3, 3], [1, 4, 3]], atol=1e-12)
    np.testing.assert_allclose(fk.tail_xyz_m[0, 2], [1, 5, 3], atol=1e-12)
    # Frame 1: root turned +90 deg about Z, so its +Y bone points to -X: mid head at (-1, 0, 0).
    # Mid turned +90 deg about its local X: R_mid = Rz90 @ Rx90, R_mid @ (0,1,0) = Rz90 @ (0,0,1) = +Z.
    np.testing.assert_allclose(fk.joint_xyz_m[1], [[0, 0, 0], [-1, 0, 0], [-1, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(fk.tail_xyz_m[1, 2], [-1, 0, 2], atol=1e-12)
    np.testing.assert_allclose(fk.rotation_matrices[1, 1], rot.quat_to_matrix(qz90) @ rot.quat_to_matrix(qx90),
                               atol=1e-12)


def test_fk_uses_rest_rotations_and_offsets():
    # Mid joint's rest frame is turned -90 deg about Z, so its +Y bone points along world +X.
    rest_mid = rot.axis_angle_to_quat([0, 0, 1], -np.pi / 2)
    sk = Skeleton(("root", "mid"), [-1, 0], [[0, 0, 0], [0.0, 2.0, 0.0]], [IDENTITY, rest_mid],
                  [[0, 2.0, 0], [0, 0.5, 0]])
    fk = forward_kinematics(sk, sk.rest_posture(1))
    np.testing.assert_allclose(fk.joint_xyz_m[0, 1], [0, 2, 0], atol=1e-12)
    np.testing.assert_allclose(fk.tail_xyz_m[0, 1], [0.5, 2, 0], atol=1e-12)
    np.testing.assert_allclose(fk.bone_directions[0, 1], [1, 0, 0], atol=1e-12)


def random_skeleton(n_joints, seed):
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)]
    offsets = rng.normal(scale=0.3, size=(n_joints, 3))
    rests = Rotation.random(n_joints, random_state=seed).as_quat(scalar_first=True)
    tails = np.column_stack([np.zeros(n_joints), rng.uniform(0.05, 0.5, n_joints), np.zeros(n_joints)])
    return Skeleton(tuple(f"j{i}" for i in range(n_joints)), parents, offsets, rests, tails)


def test_random_round_trip_world_to_local():
    sk = random_skeleton(12, seed=11)
    n_frames = 25
    q = Rotation.random(n_frames * 12, random_state=12).as_quat(scalar_first=True).reshape(n_frames, 12, 4)
    postures = PostureSequence(np.random.default_rng(13).normal(size=(n_frames, 3)), q)
    fk = forward_kinematics(sk, postures)
    back = local_rotations_from_world(sk, fk.rotation_matrices)
    np.testing.assert_allclose(rot.quat_angle_rad(back, q), 0.0, atol=1e-6)
    fk2 = forward_kinematics(sk, PostureSequence(postures.root_translation_m, back))
    np.testing.assert_allclose(fk2.joint_xyz_m, fk.joint_xyz_m, atol=1e-9)


def test_fk_is_sign_invariant_and_preserves_bone_lengths():
    sk = random_skeleton(8, seed=21)
    q = Rotation.random(10 * 8, random_state=22).as_quat(scalar_first=True).reshape(10, 8, 4)
    root = np.zeros((10, 3))
    a = forward_kinematics(sk, PostureSequence(root, q))
    b = forward_kinematics(sk, PostureSequence(root, -q))
    np.testing.assert_allclose(a.joint_xyz_m, b.joint_xyz_m, atol=1e-12)
    seg = np.linalg.norm(a.joint_xyz_m[:, 1:] - a.joint_xyz_m[:, sk.parent_indices[1:]], axis=-1)
    np.testing.assert_allclose(seg, np.tile(np.linalg.norm(sk.rest_offsets_m[1:], axis=1), (10, 1)), atol=1e-12)


def test_skeleton_validation_names_the_parameter():
    with pytest.raises(ParameterError, match="parent must come before"):
        Skeleton(("a", "b"), [-1, 1], np.zeros((2, 3)), [IDENTITY] * 2, np.zeros((2, 3)))
    with pytest.raises(ParameterError, match="duplicates"):
        Skeleton(("a", "a"), [-1, 0], np.zeros((2, 3)), [IDENTITY] * 2, np.zeros((2, 3)))
    with pytest.raises(ParameterError, match="rest_offsets_m"):
        Skeleton(("a", "b"), [-1, 0], np.zeros((3, 3)), [IDENTITY] * 2, np.zeros((2, 3)))
    with pytest.raises(ParameterError, match="NaN"):
        PostureSequence([[np.nan, 0, 0]], [[IDENTITY]])
    with pytest.raises(SkeletonMismatchError, match="2 joints"):
        forward_kinematics(three_joint_chain(), PostureSequence(np.zeros((1, 3)), [[IDENTITY] * 2]))


def test_match_joint_names_lists_every_missing_joint():
    sk = three_joint_chain()
    assert match_joint_names(sk, ["tip", "root"]) == {"tip": 2, "root": 0}
    assert match_joint_names(sk, ["end"], aliases={"end": ("tip",)}) == {"end": 2}
    with pytest.raises(SkeletonMismatchError, match="lacks 2 joint.*LeftArm, RightArm"):
        match_joint_names(sk, ["root", "LeftArm", "RightArm"])


def test_transform_postures_moves_the_whole_body_rigidly():
    from sportreg.core.body.skeleton import transform_postures, yaw_matrix
    sk = random_skeleton(9, seed=31)
    q = Rotation.random(6 * 9, random_state=32).as_quat(scalar_first=True).reshape(6, 9, 4)
    ps = PostureSequence(np.random.default_rng(33).normal(size=(6, 3)), q)
    rot, shift, pivot = yaw_matrix(0.7), np.array([0.3, -1.0, 0.2]), np.array([1.0, 2.0, 0.0])
    moved = forward_kinematics(sk, transform_postures(sk, ps, rot, shift, pivot))
    orig = forward_kinematics(sk, ps)
    np.testing.assert_allclose(moved.joint_xyz_m, (orig.joint_xyz_m - pivot) @ rot.T + pivot + shift, atol=1e-9)
    np.testing.assert_allclose(moved.rotation_matrices, rot @ orig.rotation_matrices, atol=1e-9)
    np.testing.assert_allclose(yaw_matrix(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_resample_postures_keeps_samples_and_interpolates():
    from sportreg.core.body.skeleton import resample_postures
    q = Rotation.random(4 * 5, random_state=42).as_quat(scalar_first=True).reshape(4, 5, 4)
    ps = PostureSequence(np.arange(12.0).reshape(4, 3), q, fps=30.0)
    up = resample_postures(ps, 7)  # every other sample is an original frame
    np.testing.assert_allclose(rot.quat_angle_rad(up.local_rotations_wxyz[::2], q), 0.0, atol=1e-7)
    np.testing.assert_allclose(up.root_translation_m[1], (ps.root_translation_m[0] + ps.root_translation_m[1]) / 2)
    assert up.fps == pytest.approx(60.0)
    mid = rot.quat_angle_rad(up.local_rotations_wxyz[1], q[0])
    np.testing.assert_allclose(mid, rot.quat_angle_rad(q[0], q[1]) / 2, atol=1e-7)
