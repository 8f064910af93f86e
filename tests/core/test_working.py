"""The working resolution (``imaging.working``) and the camera it implies (``PinholeCamera.cropped_scaled``)."""

import cv2
import numpy as np
import pytest

from sportreg.core.body.model import mannequin
from sportreg.core.body.skeleton import forward_kinematics
from sportreg.core.camera.pinhole import PinholeCamera, look_at_camera
from sportreg.core.errors import ParameterError
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.imaging.working import working_view
from sportreg.core.segmentation.tracks import mask_iou
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.temporal.alignment import AlignmentParams, align_time


@pytest.fixture(scope="module")
def clip():
    """A procedural swing's masks at 160x120 (the person ~70 px tall, as in the benchmarks) and 4x that size."""
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 60)
    truth = np.round(np.linspace(0, 59, 24) ** 1.1 / 59 ** 0.1).astype(int)
    fk = forward_kinematics(sk, ref.select(truth))
    cam = look_at_camera([1.0, -5.5, 1.2], [0.0, 0.0, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    big = cam.cropped_scaled(0, 0, 4.0, 4.0, 640, 480)
    verts = body.posed_vertices(fk)
    small = np.stack([rasterize_mask(v, body.triangles, cam) for v in verts])
    large = np.stack([rasterize_mask(v, body.triangles, big) for v in verts])
    return sk, body, ref, truth, cam, small, big, large, verts


def test_cropped_scaled_camera_round_trip(clip):
    """A point's pixel in the working view is (u - x0) * scale, and maps back; a render through the working camera
    is the video's render cropped and resized."""
    sk, body, ref, truth, cam, small, big, large, verts = clip
    distorted = PinholeCamera(300.0, 310.0, 161.3, 118.7, cam.rotation, cam.translation_m, 320, 240,
                              (-0.12, 0.03, 0.001, -0.002))
    view = working_view(large, np.ones(len(large), bool), 80)
    assert not view.identity and view.height_px < 480
    pts = verts[5][::40]
    for camera in (big, distorted):
        uv, depth = camera.project(pts)
        wc = view.camera(camera)
        wuv, wdepth = wc.project(pts)
        np.testing.assert_allclose(wuv[:, 0], (uv[:, 0] - view.x0_px) * view.scale_x, atol=1e-9)
        np.testing.assert_allclose(wuv[:, 1], (uv[:, 1] - view.y0_px) * view.scale_y, atol=1e-9)
        np.testing.assert_allclose(view.to_video_px(wuv), uv, atol=1e-9)
        np.testing.assert_allclose(wdepth, depth)
        origin, rays = wc.rays(wuv)
        _, rays_video = camera.rays(uv)
        np.testing.assert_allclose(rays, rays_video, atol=1e-7)
    render = rasterize_mask(verts[5], body.triangles, view.camera(big))
    assert render.shape == (view.height_px, view.width_px)
    assert mask_iou(render, view.masks(large[5:6])[0]) > 0.95
    with pytest.raises(ParameterError, match="scale_x"):
        cam.cropped_scaled(0, 0, 0.0, 1.0, 10, 10)


def test_working_view_keeps_the_benchmark_clips_and_never_upscales(clip):
    sk, body, ref, truth, cam, small, big, large, verts = clip
    valid = np.ones(len(small), bool)
    view = working_view(small, valid, 80)
    assert view.identity and 55 < view.person_height_px < 100  # as the benchmarks' clips: unchanged
    assert working_view(small, valid, 30).height_px < 120  # a lower target crops and scales it
    assert working_view(large, valid, 0).identity  # off
    big_view = working_view(large, valid, 80)
    person = np.percentile([np.ptp(np.nonzero(m.any(1))[0]) + 1 for m in big_view.masks(large)], 90)
    assert person == pytest.approx(80, abs=2)
    # One box over the clip holds every frame's person whole.
    assert big_view.masks(large).sum() / large.sum() == pytest.approx(big_view.scale_x * big_view.scale_y, rel=0.05)
    with pytest.raises(ParameterError, match="working_person_height_px"):
        working_view(small, valid, -1)


def test_a_4x_upscaled_clip_gives_the_same_stage2(clip):
    sk, body, ref, truth, cam, small, big, large, verts = clip
    params = AlignmentParams(yaw_offsets_deg=(0, 20))
    valid = np.ones(len(small), bool)
    base = align_time(sk, body, ref, small, cam, params)
    view = working_view(large, valid, 80)
    assert not view.identity and view.height_px < 200
    up = align_time(sk, body, ref, view.masks(large), view.camera(big), params)
    assert base.status == up.status == "ok"
    assert np.abs(base.correspondence - truth).mean() <= 1.5
    assert np.abs(up.correspondence - base.correspondence).mean() <= 0.5
    np.testing.assert_allclose(np.median(up.translation_m, 0), np.median(base.translation_m, 0), atol=0.05)
    assert np.median(up.yaw_deg) == pytest.approx(np.median(base.yaw_deg), abs=5.0)


def test_a_handheld_view_is_a_pinhole_camera(clip):
    """The simulated phone's first view (zoom and shift) films what its camera projects."""
    from sportreg.core.synthetic.handheld import film, handheld_views, view_camera
    sk, body, ref, truth, cam, small, big, large, verts = clip
    view = handheld_views(3, (640, 480))[0]
    filmed = film(large[5].astype(np.uint8) * 255, view) > 127
    render = rasterize_mask(verts[5], body.triangles, view_camera(big, view))
    assert mask_iou(filmed, render) > 0.97


def test_the_job_setting_is_checked():
    from sportreg.core.job import RegistrationJob
    assert RegistrationJob("ref.bvh", "out").working_person_height_px == 80
    assert RegistrationJob("ref.bvh", "out", working_person_height_px=0).working_person_height_px == 0
    with pytest.raises(ParameterError, match="working_person_height_px"):
        RegistrationJob("ref.bvh", "out", working_person_height_px=8)
