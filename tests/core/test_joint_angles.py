"""Joint angles in anatomical terms (core/body/joint_angles.py) on hand-made postures of the CMU-like skeleton.

The sample skeleton stands in a T-pose facing -Y, its left at +X, Z up: the body's anterior is -Y, its right -X.
Postures are made by turning a joint (and everything below it) in the world by a known rotation; each expected
value follows from the sign conventions of docs/joint_angles.md.
"""

import numpy as np
import pytest

from sportreg.core.body.joint_angles import angle_difference_deg, joint_angles_deg
from sportreg.core.body.rotations import axis_angle_to_quat, quat_to_matrix
from sportreg.core.body.skeleton import PostureSequence, forward_kinematics, local_rotations_from_world
from sportreg.core.errors import SkeletonMismatchError
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing

ANTERIOR, RIGHT, UP = np.array([0.0, -1.0, 0.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def skel():
    return cmu_like_skeleton()


def _subtree(skel, j):
    out = [j]
    for k in range(j + 1, skel.n_joints):
        if skel.parent_indices[k] in out:
            out.append(k)
    return out


def turned(skel, turns, base=None):
    """One posture: ``turns`` = [(joint name, world axis, degrees)], each turning the joint's subtree in the world
    about the joint's head, applied in order."""
    base = skel.rest_posture(1) if base is None else base
    fk = forward_kinematics(skel, base)
    world = np.array(fk.rotation_matrices)
    root = np.array(base.root_translation_m)
    for name, axis, deg in turns:
        g = quat_to_matrix(axis_angle_to_quat(np.asarray(axis, float), np.radians(deg)))
        j = skel.index(name)
        for k in _subtree(skel, j):
            world[:, k] = g @ world[:, k]
    return PostureSequence(root, local_rotations_from_world(skel, world))


def angles(skel, posture):
    return {k: float(v[0]) for k, v in joint_angles_deg(skel, posture).items()}


def expect(skel, turns, values, abs_deg=1e-6):
    """The posture made by ``turns`` has the angles ``values`` {key: degrees}."""
    a = angles(skel, turned(skel, turns))
    for key, value in values.items():
        assert a[key] == pytest.approx(value, abs=abs_deg), key
    return a


def test_rest_pose_gives_the_documented_zeros(skel):
    a = angles(skel, skel.rest_posture(1))
    # The sample's rest knee is bent: the ankle 2 cm behind the knee over a 41 cm shank.
    knee_deg = np.degrees(np.arctan2(0.02, 0.41))
    for key, value in a.items():
        expected = 90.0 if key.endswith("shoulder.abduction_deg") else 0.0  # the T-pose's arms are abducted 90 deg
        expected = knee_deg if key.endswith("knee.flexion_deg") else expected
        assert value == pytest.approx(expected, abs=1e-6), key


def test_bending_the_left_elbow_30_deg(skel):
    rest = angles(skel, skel.rest_posture(1))
    # In the T-pose the elbow's hinge is vertical: the forearm comes forward.
    bent = angles(skel, turned(skel, [("LeftForeArm", -UP, 30.0)]))
    assert bent["left_elbow.flexion_deg"] - rest["left_elbow.flexion_deg"] == pytest.approx(30.0, abs=0.5)
    assert bent["right_elbow.flexion_deg"] == pytest.approx(0.0, abs=1e-6)
    assert bent["left_shoulder.abduction_deg"] == pytest.approx(90.0, abs=1e-6)
    for key in ("left_wrist.flexion_deg", "left_hip.flexion_deg", "trunk.tilt_deg"):
        assert bent[key] == pytest.approx(0.0, abs=1e-6), key


@pytest.mark.parametrize("side, axis", [("left", ANTERIOR), ("right", -ANTERIOR)])
def test_hip_abduction_and_left_right_symmetry(skel, side, axis):
    # Turning the left thigh about the anterior axis moves the knee to the body's left: abduction.
    a = angles(skel, turned(skel, [(f"{side.capitalize()}UpLeg", axis, 20.0)]))
    assert a[f"{side}_hip.abduction_deg"] == pytest.approx(20.0, abs=1e-6)
    assert a[f"{side}_hip.flexion_deg"] == pytest.approx(0.0, abs=1e-6)
    assert a[f"{side}_hip.internal_rotation_deg"] == pytest.approx(0.0, abs=1e-6)
    other = "right" if side == "left" else "left"
    assert a[f"{other}_hip.abduction_deg"] == pytest.approx(0.0, abs=1e-6)


def test_mirrored_postures_give_equal_left_and_right_angles(skel):
    # The same flexion, abduction and internal rotation on both sides, mirrored through the body's sagittal plane.
    left = turned(skel, [("LeftUpLeg", RIGHT, 35.0), ("LeftUpLeg", -ANTERIOR, 10.0), ("LeftLeg", -RIGHT, 40.0),
                         ("LeftArm", RIGHT, 25.0), ("LeftForeArm", -UP, 50.0)])
    right = turned(skel, [("RightUpLeg", RIGHT, 35.0), ("RightUpLeg", ANTERIOR, 10.0), ("RightLeg", -RIGHT, 40.0),
                          ("RightArm", RIGHT, 25.0), ("RightForeArm", UP, 50.0)])
    a, b = angles(skel, left), angles(skel, right)
    for key in a:
        if key.startswith("left_"):
            assert a[key] == pytest.approx(b[key.replace("left_", "right_")], abs=1e-6), key
    assert a["left_hip.flexion_deg"] == pytest.approx(35.0, abs=0.5)
    assert a["left_knee.flexion_deg"] == pytest.approx(40.0 + np.degrees(np.arctan2(0.02, 0.41)), abs=1.0)
    assert a["left_elbow.flexion_deg"] == pytest.approx(50.0, abs=1e-6)


def test_an_arm_raised_above_the_head_reads_as_abduction(skel):
    # From the T-pose's 90 deg, 60 deg more about the anterior axis (the left hand going up): 150 deg abduction,
    # not the equivalent 180 deg flexion, 30 deg abduction, -180 deg rotation.
    expect(skel, [("LeftArm", ANTERIOR, 60.0)], {"left_shoulder.abduction_deg": 150.0,
                                                 "left_shoulder.flexion_deg": 0.0,
                                                 "left_shoulder.internal_rotation_deg": 0.0})
    # Brought down to 30 deg from the side.
    expect(skel, [("LeftArm", -ANTERIOR, 60.0)], {"left_shoulder.abduction_deg": 30.0})


def test_knee_flexion_is_positive_and_the_hip_rotation_sign(skel):
    rest = angles(skel, skel.rest_posture(1))
    a = angles(skel, turned(skel, [("LeftLeg", -RIGHT, 60.0)]))  # the shank swings backwards
    assert a["left_knee.flexion_deg"] - rest["left_knee.flexion_deg"] == pytest.approx(60.0, abs=1e-6)
    # Internal rotation turns the thigh's front towards the midline: for the left thigh, towards the right,
    # i.e. clockwise seen from above (about -Z).
    expect(skel, [("LeftUpLeg", -UP, 15.0)], {"left_hip.internal_rotation_deg": 15.0})
    expect(skel, [("RightUpLeg", UP, 15.0)], {"right_hip.internal_rotation_deg": 15.0})


def test_pelvis_rotation_trunk_rotation_and_tilt(skel):
    # The whole body turned 30 deg towards its left (counter-clockwise seen from above): only the pelvis and the
    # trunk in the world change, every joint angle stays.
    expect(skel, [("Hips", UP, 30.0)], {"pelvis.rotation_deg": 30.0, "trunk_world.rotation_deg": 30.0,
                                        "trunk.rotation_deg": 0.0, "left_hip.flexion_deg": 0.0})
    # The trunk bent 25 deg forward at the lower back (about the left axis: the top goes forward).
    expect(skel, [("LowerBack", -RIGHT, 25.0)], {"trunk.tilt_deg": 25.0, "trunk_world.tilt_deg": 25.0,
                                                 "pelvis.tilt_deg": 0.0})
    # Side bend to the right, and the pelvis's obliquity (the left hip up).
    expect(skel, [("LowerBack", ANTERIOR, 12.0)], {"trunk.side_bend_deg": 12.0})
    expect(skel, [("Hips", ANTERIOR, 8.0)], {"pelvis.obliquity_deg": 8.0})
    x = forward_kinematics(skel, turned(skel, [("Hips", ANTERIOR, 8.0)])).joint_xyz_m[0]
    assert x[skel.index("LeftUpLeg"), 2] > x[skel.index("RightUpLeg"), 2]


def test_wrist_flexion_towards_the_palm(skel):
    # The sample's palms face down (its thumbs point forward): flexion takes the hand down.
    # The left hand about the posterior axis: down.
    expect(skel, [("LeftHand", -ANTERIOR, 20.0)], {"left_wrist.flexion_deg": 20.0,
                                                   "left_wrist.ulnar_deviation_deg": 0.0})


def test_a_real_motion_gives_finite_plausible_angles(skel):
    motion = procedural_swing(skel, 30)
    a = joint_angles_deg(skel, motion)
    assert all(v.shape == (30,) and np.isfinite(v).all() for v in a.values())
    assert 0 <= a["left_knee.flexion_deg"].min() and a["left_knee.flexion_deg"].max() < 120


def test_angle_difference_wraps_and_a_skeleton_without_cmu_names_is_refused(skel):
    assert angle_difference_deg(179.0, -179.0) == pytest.approx(-2.0)
    assert angle_difference_deg(-90.0, 90.0) == pytest.approx(180.0)
    from sportreg.core.body.skeleton import Skeleton
    other = Skeleton(("root", "a"), [-1, 0], np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), [[0, 1, 0]] * 2)
    with pytest.raises(SkeletonMismatchError, match="joint-angle"):
        joint_angles_deg(other, other.rest_posture(1))
