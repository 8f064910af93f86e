import numpy as np

from sportreg.core.body.joint_limits import cmu_default_limits
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.body.skeleton import BLENDER_TO_BVH, forward_kinematics, rotate_skeleton


def test_sample_skeleton_is_cmu_shaped():
    sk = cmu_like_skeleton()
    assert sk.n_joints == 31
    assert sk.joint_names[:3] == ("Hips", "LHipJoint", "LeftUpLeg")
    rest = forward_kinematics(sk, sk.rest_posture(1))
    left, right = rest.joint_xyz_m[0, sk.index("LeftHand")], rest.joint_xyz_m[0, sk.index("RightHand")]
    np.testing.assert_allclose(left * [-1, 1, 1], right, atol=1e-12)  # symmetric T-pose, left at +X


def test_sample_swing_is_within_limits_and_moves():
    sk = cmu_like_skeleton()
    ps = procedural_swing(sk, 60)
    assert cmu_default_limits(sk).within(ps.local_rotations_wxyz, tolerance_deg=1e-6).all()
    fk = forward_kinematics(sk, ps)
    hands = fk.joint_xyz_m[:, sk.index("LeftHand")]
    # Hands low in front at address, high at the top of the backswing.
    assert hands[0, 2] < 1.0 and hands[:, 2].max() > 1.35
    assert hands[0, 1] < 0  # in front of the body (it faces -Y)


def test_rotate_skeleton_rotates_every_joint():
    sk = cmu_like_skeleton()
    ps = procedural_swing(sk, 10)
    sk2, ps2 = rotate_skeleton(sk, ps, BLENDER_TO_BVH, [0.5, 0, 0])
    a = forward_kinematics(sk, ps).joint_xyz_m
    b = forward_kinematics(sk2, ps2).joint_xyz_m
    np.testing.assert_allclose(b, a @ BLENDER_TO_BVH.T + [0.5, 0, 0], atol=1e-12)
