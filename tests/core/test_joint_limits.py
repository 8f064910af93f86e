import numpy as np
import pytest

from sportreg.core.body import rotations as rot
from sportreg.core.body.joint_limits import build_limits, mirror_name
from sportreg.core.body.skeleton import PostureSequence, forward_kinematics, skeleton_from_rest_points

# A tiny T-posed body, Z up, facing -Y (its left at +X).
NAMES = ("Hips", "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg", "Spine", "LeftArm", "RightArm")
PARENTS = (-1, 0, 1, 0, 3, 0, 5, 5)
HEADS = [[0, 0, 1.0], [0.1, 0, 1.0], [0.1, 0, 0.55], [-0.1, 0, 1.0], [-0.1, 0, 0.55], [0, 0, 1.05],
         [0.2, 0, 1.5], [-0.2, 0, 1.5]]
TAILS = [[0, 0, 1.05], [0.1, 0, 0.55], [0.1, 0, 0.1], [-0.1, 0, 0.55], [-0.1, 0, 0.1], [0, 0, 1.5],
         [0.5, 0, 1.5], [-0.5, 0, 1.5]]
TABLE = {
    "LeftLeg": ((-5, 150), (-20, 35), (-10, 25)),
    "LeftArm": ((-100, 90), (-90, 90), (-45, 135)),
}
LEFT = np.array([1.0, 0, 0])
FORWARD = np.array([0, -1.0, 0])
UP = np.array([0, 0, 1.0])


@pytest.fixture
def body():
    sk = skeleton_from_rest_points(NAMES, PARENTS, HEADS, TAILS)
    return sk, build_limits(sk, TABLE)


def pose_with_world_rotation(sk, joint, axis_world, angle_deg):
    """Local rotation of `joint` that turns its bone by `angle_deg` about a world axis (parents at rest)."""
    fk = forward_kinematics(sk, sk.rest_posture(1))
    r_rest = fk.rotation_matrices[0, sk.index(joint)]
    axis_local = r_rest.T @ np.asarray(axis_world, dtype=float)
    q = np.tile([1.0, 0, 0, 0], (sk.n_joints, 1))
    q[sk.index(joint)] = rot.axis_angle_to_quat(axis_local, np.radians(angle_deg))
    return q


def bone_direction(sk, q, joint):
    fk = forward_kinematics(sk, PostureSequence(np.zeros((1, 3)), q[None]))
    return fk.bone_directions[0, sk.index(joint)]


def test_knee_flexes_backwards_only(body):
    sk, lim = body
    flexed = pose_with_world_rotation(sk, "LeftLeg", LEFT, 60)
    assert bone_direction(sk, flexed, "LeftLeg") @ FORWARD < -0.8  # shank goes back
    c = lim.components_deg(flexed)[sk.index("LeftLeg")]
    np.testing.assert_allclose(c, [60, 0, 0], atol=1e-9)
    assert lim.within(flexed)[sk.index("LeftLeg")]
    hyper = pose_with_world_rotation(sk, "LeftLeg", LEFT, -40)
    assert lim.violation_deg(hyper)[sk.index("LeftLeg")] == pytest.approx(35.0)


def test_right_side_is_the_mirror_of_the_left(body):
    sk, lim = body
    violations = []
    for axis, angle in ((LEFT, 60), (LEFT, -40), (FORWARD, 40), (FORWARD, -40), (UP, 50), (UP, -50)):
        # Mirroring by the sagittal plane: an axial vector (x, y, z) becomes (x, -y, -z).
        ql = pose_with_world_rotation(sk, "LeftLeg", axis, angle)
        qr = pose_with_world_rotation(sk, "RightLeg", axis * [1, -1, -1], angle)
        vl = lim.violation_deg(ql)[sk.index("LeftLeg")]
        vr = lim.violation_deg(qr)[sk.index("RightLeg")]
        assert vl == pytest.approx(vr, abs=1e-9)
        violations.append(vl)
    # Left knee: flexion 60 in range; -40 is 35 past -5; abduction (about forward) 40 is 15 past 25,
    # adduction 40 is 30 past -10; twist about up (= -bone axis) 50 is twist -50 (30 past -20), -50 is 15 past 35.
    np.testing.assert_allclose(violations, [0, 35, 15, 30, 30, 15], atol=1e-9)
    raise_left = pose_with_world_rotation(sk, "LeftArm", FORWARD, 120)
    raise_right = pose_with_world_rotation(sk, "RightArm", FORWARD * [1, -1, -1], 120)
    assert bone_direction(sk, raise_left, "LeftArm")[2] > 0.8 and bone_direction(sk, raise_right, "RightArm")[2] > 0.8
    assert lim.violation_deg(raise_left)[sk.index("LeftArm")] == pytest.approx(30.0)
    assert lim.violation_deg(raise_right)[sk.index("RightArm")] == pytest.approx(30.0)


def test_projection_clips_onto_the_limits_and_keeps_valid_rotations(body):
    sk, lim = body
    rng = np.random.default_rng(5)
    q = rot.rotvec_to_quat(rng.normal(scale=1.2, size=(200, sk.n_joints, 3)))
    proj = lim.project(q)
    np.testing.assert_allclose(lim.violation_deg(proj), 0.0, atol=1e-6)
    inside = lim.within(q)
    np.testing.assert_allclose(proj[inside], q[inside])
    np.testing.assert_allclose(lim.project(proj), proj, atol=1e-9)
    # Clipped components equal the clipped originals.
    np.testing.assert_allclose(lim.components_deg(proj),
                               np.clip(lim.components_deg(q), lim.lower_deg, lim.upper_deg), atol=1e-6)
    assert not inside.all() and inside.any()


def test_unlisted_joints_are_free(body):
    sk, lim = body
    j = sk.index("Spine")
    np.testing.assert_allclose(lim.lower_deg[j], -180)
    np.testing.assert_allclose(lim.upper_deg[j], 180)


def test_mirror_names():
    assert mirror_name("LeftUpLeg") == "RightUpLeg"
    assert mirror_name("RThumb") == "LThumb"
    assert mirror_name("LowerBack") is None
    assert mirror_name("Hips") is None


def test_violation_of_matrices_and_of_several_joints(body):
    sk, limits = body
    rng = np.random.default_rng(3)
    q = rot.rotvec_to_quat(rng.normal(scale=1.2, size=(60, 3)))
    joints = rng.integers(0, sk.n_joints, size=60)
    # One joint per rotation equals the one-joint calls, and the matrix path the quaternion path.
    each = np.array([limits.joint_violation_deg(q[i], joints[i]) for i in range(60)])
    np.testing.assert_allclose(limits.joint_violation_deg(q, joints), each, atol=1e-9)
    np.testing.assert_allclose(limits.matrix_violation_deg(rot.quat_to_matrix(q), joints), each, atol=1e-9)
    assert (each > 0).any() and (each == 0).any()
