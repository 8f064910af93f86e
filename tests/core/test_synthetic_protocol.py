import numpy as np
import pytest

from sportreg.core.body.model import mannequin
from sportreg.core.camera.pinhole import look_at_camera
from sportreg.core.body.joint_limits import cmu_default_limits
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.body.skeleton import forward_kinematics
from sportreg.core.synthetic.protocol import ProtocolParams, make_protocol_set, perturb_postures


def test_perturbation_is_bounded_seeded_and_within_limits():
    sk = cmu_like_skeleton()
    ps = procedural_swing(sk, 30)
    limits = cmu_default_limits(sk)
    a = perturb_postures(sk, ps, 20.0, np.random.default_rng(1))
    b = perturb_postures(sk, ps, 20.0, np.random.default_rng(1))
    np.testing.assert_array_equal(a.local_rotations_wxyz, b.local_rotations_wxyz)
    assert limits.within(a.local_rotations_wxyz, tolerance_deg=1e-6).all()
    change = limits.components_deg(a.local_rotations_wxyz) - limits.components_deg(ps.local_rotations_wxyz)
    assert np.abs(change[:, 1:]).max() <= 20.0 + 1e-6 and np.abs(change[:, 1:]).max() > 15.0
    np.testing.assert_allclose(change[:, 0], 0.0, atol=1e-9)  # the root keeps its orientation


def test_flags_depth_ambiguity_and_self_occlusion():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    rest = sk.rest_posture(2)
    # Viewed from the side (+X), the T-posed arms point at the camera: foreshortened, and the near
    # arm hides the far one.
    side = look_at_camera([5.0, 0.0, 1.0], [0.0, 0.0, 1.0], fov_x_deg=40, width_px=160, height_px=120)
    front = look_at_camera([0.0, -5.0, 1.0], [0.0, 0.0, 1.0], fov_x_deg=40, width_px=160, height_px=120)
    s = make_protocol_set(sk, rest, body, side, ProtocolParams(n_postures=2, perturbation_deg=0.0))
    f = make_protocol_set(sk, rest, body, front, ProtocolParams(n_postures=2, perturbation_deg=0.0))
    assert s.depth_ambiguous.all() and s.self_occluded.all()
    assert s.min_bone_to_ray_deg.max() < 3.0  # the arms lie along the view rays
    # From the front only the feet (pointing forwards, at the camera) come near a view ray.
    assert 5.0 < f.min_bone_to_ray_deg.min() < 15.0
    assert s.masks.shape == (2, 120, 160) and (s.labels >= 0).sum() == s.masks.sum()


def test_protocol_camera_is_placed_from_the_motions_front():
    from sportreg.core.body.skeleton import facing_azimuth_rad, transform_postures, yaw_matrix
    from sportreg.core.synthetic.protocol import protocol_camera
    sk = cmu_like_skeleton()
    rest = sk.rest_posture(2)  # at rest the body faces -Y
    assert np.degrees(facing_azimuth_rad(sk, rest)) == pytest.approx(-90.0, abs=1e-6)
    for yaw_deg in (0.0, 90.0, 200.0):
        turned = transform_postures(sk, rest, yaw_matrix(np.radians(yaw_deg)), (0.0, 0.0, 0.0))
        front = np.radians(yaw_deg - 90.0)
        assert np.cos(facing_azimuth_rad(sk, turned) - front) == pytest.approx(1.0, abs=1e-9)
        for azimuth_deg in (0.0, 30.0):
            cam = protocol_camera(sk, turned, 160, 120, azimuth_deg=azimuth_deg)
            to_camera = cam.center_world_m[:2] - forward_kinematics(sk, turned).joint_xyz_m[0, 0, :2]
            expected = front + np.radians(azimuth_deg)
            assert np.degrees(np.arccos(np.dot(to_camera / np.linalg.norm(to_camera),
                                               [np.cos(expected), np.sin(expected)]))) < 1.0


def test_facing_needs_the_hip_joints():
    from sportreg.core.errors import ParameterError
    from sportreg.core.body.skeleton import facing_azimuth_rad
    sk = cmu_like_skeleton()
    with pytest.raises(ParameterError, match="NoSuchHip"):
        facing_azimuth_rad(sk, sk.rest_posture(1), left_joint="NoSuchHip")
