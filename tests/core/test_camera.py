import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sportreg.core.camera.pinhole import PinholeCamera, look_at_camera
from sportreg.core.errors import ParameterError


def test_projection_by_hand():
    cam = PinholeCamera(100.0, 100.0, 160.0, 120.0, np.eye(3), [0, 0, 0], 320, 240)
    uv, depth = cam.project([[0.0, 0.0, 2.0], [1.0, -0.5, 2.0], [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(uv[:2], [[160, 120], [210, 95]])
    np.testing.assert_allclose(depth, [2, 2, -1])
    assert np.all(np.isnan(uv[2]))


def test_look_at_puts_target_at_image_centre():
    cam = look_at_camera([0, -5, 1.5], [0, 0, 1.0], fov_x_deg=40, width_px=640, height_px=480)
    uv, depth = cam.project([0, 0, 1.0])
    np.testing.assert_allclose(uv, [320, 240], atol=1e-9)
    assert depth == pytest.approx(np.sqrt(25 + 0.25))
    # World up appears upwards in the image (smaller row).
    uv_up, _ = cam.project([0, 0, 1.5])
    assert uv_up[1] < 240
    # World +X appears to the right when looking along +Y.
    uv_right, _ = cam.project([0.5, 0, 1.0])
    assert uv_right[0] > 320


def test_rays_invert_projection_with_and_without_distortion():
    rng = np.random.default_rng(3)
    rot = Rotation.from_euler("xyz", [10, -20, 5], degrees=True).as_matrix()
    for dist in ((), (-0.2, 0.05, 0.001, -0.002, 0.01)):
        cam = PinholeCamera(800.0, 790.0, 330.0, 250.0, rot, [0.1, -0.2, 4.0], 640, 480, dist)
        pts = rng.uniform(-1, 1, size=(50, 3))
        uv, depth = cam.project(pts)
        origin, d = cam.rays(uv)
        rebuilt = origin + d * (np.linalg.norm(pts - origin, axis=1))[:, None]
        np.testing.assert_allclose(rebuilt, pts, atol=1e-5)


def test_opencv_agreement_including_half_pixel_and_distortion():
    rng = np.random.default_rng(4)
    k = np.array([[900.0, 0, 319.5], [0, 905.0, 239.5], [0, 0, 1]])
    rvec = np.array([0.1, -0.3, 0.05])
    tvec = np.array([0.2, 0.1, 5.0])
    dist = np.array([-0.25, 0.08, 0.001, 0.002, -0.01])
    cam = PinholeCamera.from_opencv(k, rvec, tvec, 640, 480, dist)
    pts = rng.uniform(-1, 1, size=(40, 3))
    cv_uv, _ = cv2.projectPoints(pts, rvec, tvec, k, dist)
    uv, _ = cam.project(pts)
    # Our pixel centres are at i + 0.5, OpenCV's at i.
    np.testing.assert_allclose(uv, cv_uv.reshape(-1, 2) + 0.5, rtol=0, atol=1e-9)


def test_bad_camera_parameters_are_named():
    with pytest.raises(ParameterError, match="rotation"):
        PinholeCamera(1, 1, 0, 0, np.diag([1, 1, -1.0]), [0, 0, 0], 10, 10)
    with pytest.raises(ParameterError, match="focal"):
        PinholeCamera(0, 1, 0, 0, np.eye(3), [0, 0, 0], 10, 10)
    with pytest.raises(ParameterError, match="distortion"):
        PinholeCamera(1, 1, 0, 0, np.eye(3), [0, 0, 0], 10, 10, (0.1, 0.2))
