"""bench_faults' split of a fault's change along the viewing ray (depth) and across it (the image plane)."""
import numpy as np
import pytest

from sportreg.core.body.rotations import axis_angle_to_quat, quat_multiply
from sportreg.core.body.skeleton import PostureSequence, forward_kinematics


def turned(sk, posture, joint, axis_world, angle_deg):
    """``posture`` with ``joint``'s bone turned by ``angle_deg`` about a world axis (its children along)."""
    fk = forward_kinematics(sk, posture)
    j = sk.index(joint)
    world = fk.rotation_matrices[0, j]
    local = np.array(posture.local_rotations_wxyz)
    axis_local = world.T @ (np.asarray(axis_world) / np.linalg.norm(axis_world))
    local[0, j] = quat_multiply(local[0, j], axis_angle_to_quat(axis_local, np.radians(angle_deg)))
    return PostureSequence(posture.root_translation_m, local, posture.fps, 0)


@pytest.mark.parametrize("about", ["ray", "across"])
def test_split_follows_the_viewing_ray(swing_frame, about):
    from bench_faults import shown_share, shown_share_split
    sk, _, truth, cam, _ = swing_frame
    fk = forward_kinematics(sk, truth)
    j = sk.index("LeftForeArm")
    joint, bone = fk.joint_xyz_m[0, j], fk.bone_directions[0, j]
    ray = joint - cam.center_world_m
    ray /= np.linalg.norm(ray)
    across = np.cross(bone, ray)
    # About the ray the bone swings in the image; about the axis across bone and ray it turns in depth.
    faulty = turned(sk, truth, "LeftForeArm", ray if about == "ray" else across, 6.0)
    frac, in_image, in_depth = shown_share_split(sk, truth, faulty, truth, faulty, ["LeftForeArm"], (0, 0), cam)
    assert in_image == pytest.approx(1.0) and in_depth == pytest.approx(1.0)  # the truth shows all of both
    assert frac > 0.98 if about == "ray" else frac < 0.3
    assert shown_share(sk, truth, faulty, truth, faulty, ["LeftForeArm"], (0, 0)) == pytest.approx(1.0)
    # A result that does not move shows none of it.
    assert shown_share_split(sk, truth, faulty, truth, truth, ["LeftForeArm"], (0, 0), cam)[1:] == (0.0, 0.0)
