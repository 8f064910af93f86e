"""Camera import/export, undistortion, checkerboard calibration and estimation (real OpenCV)."""

import json
import math

import cv2
import numpy as np
import pytest

from conftest import SHARED_DATA
from sportreg.core.camera.pinhole import PinholeCamera, look_at_camera
from sportreg.core.camera.sources import (CameraEstimateParams, CheckerboardParams, calibrate_checkerboard, camera_info,
                                     checkerboard_object_points, estimate_camera, load_camera, load_cameras,
                                     save_cameras, triangulate, undistort_frames)
from sportreg.core.errors import InputFileError, ParameterError

QCA = SHARED_DATA / "pose2sim_single" / "Calib.qca.txt"


def _camera(distortion=()):
    cam = look_at_camera((1.0, -4.0, 1.5), (0.0, 0.0, 1.0), fov_x_deg=55.0, width_px=320, height_px=240)
    return PinholeCamera(cam.fx_px * 1.01, cam.fy_px, 161.3, 118.9, cam.rotation, cam.translation_m, 320, 240,
                         distortion)


def test_qca_values_match_the_file():
    cams = load_cameras(QCA)
    assert list(cams) == ["cam01", "cam02", "cam03", "cam04"]
    c = cams["cam01"]
    # Values of cam01 in Calib.qca.txt: focal length and principal point in 1/64 px, OpenCV centres + 0.5.
    assert c.fx_px == pytest.approx(107599.671875 / 64)
    assert c.fy_px == pytest.approx(107588.828125 / 64)
    assert c.cx_px == pytest.approx(34110.316406 / 64 + 0.5)
    assert c.cy_px == pytest.approx(60680.792969 / 64 + 0.5)
    assert (c.width_px, c.height_px) == (1088, 1920)
    assert np.allclose(c.center_world_m, [1.4602323709212087, -1.9091590482454608, 1.8965058524092062])
    m = np.array([[0.5536380477336265, 0.8046719867383512, 0.2144479094331626],
                  [-0.4345300743838753, 0.05946489349975602, 0.8986921279821063],
                  [0.7104002579937896, -0.5907342212870501, 0.3825762057979294]])
    assert np.allclose(c.rotation, np.diag([1, -1, -1]) @ m)
    assert c.distortion[0] == pytest.approx(-0.046183 / 64)


def test_qca_cameras_see_the_lab_origin():
    # The origin is on the lab floor in front of the cameras: in front of each and inside its image,
    # and the vertical points up the image.
    for cam in load_cameras(QCA).values():
        (uv, up), depth = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
        assert np.all(depth > 1.0)
        assert cam.in_image(uv)
        assert up[1] < uv[1] - 100


def test_qca_triangulation_is_consistent():
    cams = list(load_cameras(QCA).values())
    point = np.array([0.3, -0.2, 1.5])
    uv = np.stack([c.project(point)[0] for c in cams])
    xyz, err = triangulate(cams, uv)
    assert np.allclose(xyz, point, atol=1e-6) and np.nanmax(err) < 1e-4


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_round_trip(tmp_path, suffix):
    cams = {"cam_a": _camera((-0.1, 0.02, 0.001, -0.002, 0.0)), "cam_b": _camera()}
    path = save_cameras(cams, tmp_path / f"calib{suffix}")
    back = load_cameras(path)
    for key, cam in cams.items():
        got = back[key]
        assert np.allclose(got.K, cam.K) and np.allclose(got.rotation, cam.rotation, atol=1e-12)
        assert np.allclose(got.translation_m, cam.translation_m)
        assert (got.width_px, got.height_px) == (cam.width_px, cam.height_px)
        assert np.allclose(got.distortion[:4], (cam.distortion + (0,) * 4)[:4])
    assert load_camera(path, "cam_b").fx_px == pytest.approx(cams["cam_b"].fx_px)


def test_pose2sim_toml_layout(tmp_path):
    text = """[cam_01]
name = "cam01"
size = [ 1088.0, 1920.0]
matrix = [ [ 1681.2, 0.0, 533.0], [ 0.0, 1681.1, 948.1], [ 0.0, 0.0, 1.0]]
distortions = [ -0.0007, 0.0022, 0.0, 0.0]
rotation = [ 1.2, -0.3, 0.4]
translation = [ 0.5, 1.1, 3.2]
fisheye = false

[metadata]
adjusted = false
"""
    path = tmp_path / "Calib.toml"
    path.write_text(text)
    cam = load_camera(path, "cam01")
    assert cam.cx_px == pytest.approx(533.5) and cam.fx_px == pytest.approx(1681.2)
    assert np.allclose(cv2.Rodrigues(cam.rotation)[0].ravel(), [1.2, -0.3, 0.4])
    assert load_camera(path, "cam_01") is not None  # the table key works too
    assert load_camera(path).translation_m.tolist() == [0.5, 1.1, 3.2]  # one camera: no id needed


def test_project_json_and_case_json(tmp_path):
    cam = _camera()
    (tmp_path / "cam.json").write_text(json.dumps(cam.to_dict()))
    (tmp_path / "case.json").write_text(json.dumps({"params": {}, "camera": cam.to_dict()}))
    for name in ("cam.json", "case.json"):
        assert np.allclose(load_camera(tmp_path / name).K, cam.K)


def test_bad_files_name_the_file_and_the_problem(tmp_path):
    with pytest.raises(InputFileError, match="nope.toml"):
        load_camera(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text('[c]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\nrotation = [0,0,0]\nsize = [10, 10]\n')
    with pytest.raises(InputFileError, match=r"bad.toml.*`translation`"):
        load_camera(bad)
    (tmp_path / "broken.toml").write_text("[c\n")
    with pytest.raises(InputFileError, match="not readable TOML"):
        load_camera(tmp_path / "broken.toml")
    qca = tmp_path / "cut.qca.txt"
    qca.write_text(QCA.read_text().replace('focalLengthU="107599.671875" ', "", 1))
    with pytest.raises(InputFileError, match=r"cut.qca.txt: camera cam01.*focalLengthU"):
        load_cameras(qca)
    with pytest.raises(InputFileError, match="give `camera_id`"):
        load_camera(QCA)
    with pytest.raises(InputFileError, match="cam09"):
        load_camera(QCA, "cam09")
    (tmp_path / "x.yaml").write_text("a: 1")
    with pytest.raises(InputFileError, match="unknown camera file type"):
        load_camera(tmp_path / "x.yaml")
    with pytest.raises(InputFileError, match="1088x1920 px but the video is 1080x1920"):
        camera_info(QCA, "cam01", image_size_px=(1080, 1920))


def _dot_image(cam, points_m):
    img = np.zeros((cam.height_px, cam.width_px), np.uint8)
    uv, _ = cam.project(points_m)
    for u, v in uv:
        cv2.circle(img, (int(round((u - 0.5) * 16)), int(round((v - 0.5) * 16))), 2 * 16, 255, -1, cv2.LINE_AA, 4)
    return img


def _centroids(img):
    n, _, stats, cent = cv2.connectedComponentsWithStats((img > 60).astype(np.uint8))
    return cent[1:][stats[1:, cv2.CC_STAT_AREA] >= 5] + 0.5


def test_undistort_moves_dots_to_the_pinhole_positions():
    dist = (-0.25, 0.08, 0.001, -0.001, 0.0)
    cam = _camera(dist)
    gx, gz = np.meshgrid(np.linspace(-1.4, 1.4, 7), np.linspace(0.2, 1.9, 5))
    pts = np.stack([gx.ravel(), np.zeros(gx.size), gz.ravel()], axis=1)
    distorted = _dot_image(cam, pts)
    undist, plain = undistort_frames(distorted, cam)
    assert undist.shape == distorted.shape and not plain.has_distortion
    want, _ = plain.project(pts)
    got = _centroids(undist)
    before = _centroids(distorted)
    err = np.linalg.norm(got[:, None] - want[None], axis=2).min(axis=1)
    err_before = np.linalg.norm(before[:, None] - want[None], axis=2).min(axis=1)
    assert len(got) == len(pts)
    assert err.max() < 0.5 and err_before.max() > 3.0  # distortion moved the corner dots; undistortion undoes it
    batch, _ = undistort_frames(np.stack([distorted] * 2), cam)
    assert batch.shape == (2,) + distorted.shape
    with pytest.raises(ParameterError, match="frames"):
        undistort_frames(distorted[:10], cam)


def _board_views(cam, params, n_views=8, seed=0):
    """Images of a checkerboard seen by ``cam`` from several poses (warped from a flat texture)."""
    rng = np.random.default_rng(seed)
    cols, rows = params.inner_corners
    px = 20  # texture pixels per square
    tex = np.full(((rows + 3) * px, (cols + 3) * px), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                tex[(r + 1) * px:(r + 2) * px, (c + 1) * px:(c + 2) * px] = 0
    s = params.square_size_m
    # Texture pixel (x, y) -> board point ((x / px - 2) * s, (y / px - 2) * s): inner corner (0, 0) at 2 px-squares.
    a = np.array([[s / px, 0, -2 * s], [0, s / px, -2 * s], [0, 0, 1]])
    k = cam.K.copy()
    k[:2, 2] -= 0.5
    images = []
    for _ in range(n_views):
        rvec = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2)])
        r, _ = cv2.Rodrigues(rvec)
        centre = np.array([cols * s / 2, rows * s / 2, 0.0])
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.45, 0.65)]) - r @ centre
        hom = k @ np.column_stack([r[:, 0], r[:, 1], t]) @ a
        images.append(cv2.warpPerspective(tex, hom, (cam.width_px, cam.height_px), flags=cv2.INTER_AREA,
                                          borderValue=200))
    return images


def test_checkerboard_calibration_recovers_the_focal_length():
    cam = _camera()
    params = CheckerboardParams(inner_corners=(7, 5), square_size_m=0.03)
    assert checkerboard_object_points(params).shape == (35, 3)
    res = calibrate_checkerboard(_board_views(cam, params), params)
    assert res.status == "ok", res.message
    # Stated tolerance: 1% of the focal length, 2 px of principal point, RMS under 0.5 px.
    assert res.camera.fx_px == pytest.approx(cam.fx_px, rel=0.01)
    assert res.camera.fy_px == pytest.approx(cam.fy_px, rel=0.01)
    assert abs(res.camera.cx_px - cam.cx_px) < 2 and abs(res.camera.cy_px - cam.cy_px) < 2
    assert res.rms_px < 0.5 and len(res.used_views) >= 6


def test_checkerboard_not_found_is_a_status():
    blank = [np.full((240, 320), 128, np.uint8)] * 3
    res = calibrate_checkerboard(blank, CheckerboardParams(inner_corners=(7, 5)))
    assert res.status == "too_few_views" and res.camera is None and "0 of 3" in res.message
    with pytest.raises(ParameterError, match="square_size_m"):
        CheckerboardParams(square_size_m=0)


def test_estimated_camera_is_flagged():
    info = estimate_camera(1080, 1920, CameraEstimateParams(fov_x_deg=60.0))
    assert info.estimated and "estimated" in info.message and "60 deg" in info.message
    assert info.camera.fx_px == pytest.approx(540 / math.tan(math.radians(30)))
    assert (info.camera.cx_px, info.camera.cy_px) == (540, 960)
    assert camera_info(image_size_px=(320, 240)).estimated
    assert not camera_info(QCA, "cam03", image_size_px=(1088, 1920)).estimated
    with pytest.raises(ParameterError, match="fov_x_deg"):
        CameraEstimateParams(fov_x_deg=0.5)
    with pytest.raises(ParameterError, match="image_size_px"):
        camera_info()


def test_a_slightly_cropped_video_is_accepted_when_allowed():
    info = camera_info(QCA, "cam01", image_size_px=(1080, 1920), crop_tolerance_px=8)
    assert (info.camera.width_px, info.camera.height_px) == (1080, 1920)
    assert info.camera.cx_px == load_camera(QCA, "cam01").cx_px and "cropped" in info.message
    with pytest.raises(InputFileError, match="crop_tolerance_px"):
        camera_info(QCA, "cam01", image_size_px=(1000, 1920), crop_tolerance_px=8)
