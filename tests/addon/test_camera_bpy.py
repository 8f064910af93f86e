import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Euler, Vector  # noqa: E402

from sportreg.core.camera.pinhole import PinholeCamera  # noqa: E402
from sportreg.sportreg_addon.adapter import camera_from_blender, camera_to_blender  # noqa: E402


def make_camera(scene, fit, width, height, shift, aspect=(1.0, 1.0)):
    cam_data = bpy.data.cameras.new("cam")
    cam_ob = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam_ob)
    cam_data.lens = 35.0
    cam_data.sensor_width = 36.0
    cam_data.sensor_height = 20.0
    cam_data.sensor_fit = fit
    cam_data.shift_x, cam_data.shift_y = shift
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x, scene.render.pixel_aspect_y = aspect
    cam_ob.location = (1.0, -6.0, 1.7)
    cam_ob.rotation_euler = Euler((np.radians(82), np.radians(3), np.radians(8)), "XYZ")
    scene.camera = cam_ob
    bpy.context.view_layer.update()
    return cam_ob


def random_visible_points(cam, n, seed):
    rng = np.random.default_rng(seed)
    uv = np.column_stack([rng.uniform(0, cam.width_px, n), rng.uniform(0, cam.height_px, n)])
    origin, d = cam.rays(uv)
    return origin + d * rng.uniform(2.0, 12.0, n)[:, None]


def blender_pixels(scene, cam_ob, pts):
    w = scene.render.resolution_x
    h = scene.render.resolution_y
    out = []
    for p in pts:
        ndc = world_to_camera_view(scene, cam_ob, Vector(p))
        out.append((ndc.x * w, (1.0 - ndc.y) * h))
    return np.array(out)


CASES = [(fit, size, shift) for fit in ("AUTO", "HORIZONTAL", "VERTICAL")
         for size in ((320, 240), (240, 320)) for shift in ((0.0, 0.0), (0.07, -0.12))]


@pytest.mark.parametrize("case", range(len(CASES)), ids=[f"{f}-{s[0]}x{s[1]}-shift{sh[0]}" for f, s, sh in CASES])
def test_projection_matches_world_to_camera_view(clean_scene, case):
    fit, size, shift = CASES[case]
    cam_ob = make_camera(clean_scene, fit, *size, shift)
    cam = camera_from_blender(cam_ob, clean_scene)
    pts = random_visible_points(cam, 100, seed=case)
    uv, depth = cam.project(pts)
    assert np.all(depth > 0)
    np.testing.assert_allclose(uv, blender_pixels(clean_scene, cam_ob, pts), atol=0.01)


def test_pixel_aspect_is_honoured(clean_scene):
    cam_ob = make_camera(clean_scene, "AUTO", 320, 240, (0.05, 0.02), aspect=(1.0, 1.3))
    cam = camera_from_blender(cam_ob, clean_scene)
    pts = random_visible_points(cam, 100, seed=3)
    np.testing.assert_allclose(cam.project(pts)[0], blender_pixels(clean_scene, cam_ob, pts), atol=0.01)


def test_core_camera_to_blender_and_back(clean_scene):
    rot = np.array(Euler((np.radians(100), 0.1, -0.4), "XYZ").to_matrix())
    # A portrait video camera with non-square pixels and an off-centre principal point.
    cam = PinholeCamera(1400.0, 1380.0, 530.0, 980.0, rot, [0.3, -0.1, 5.0], 1088, 1920)
    cam_ob = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    clean_scene.collection.objects.link(cam_ob)
    camera_to_blender(cam, cam_ob, clean_scene)
    bpy.context.view_layer.update()
    back = camera_from_blender(cam_ob, clean_scene)
    for field in ("fx_px", "fy_px", "cx_px", "cy_px"):
        assert getattr(back, field) == pytest.approx(getattr(cam, field), abs=1e-3)
    np.testing.assert_allclose(back.rotation, cam.rotation, atol=1e-6)
    np.testing.assert_allclose(back.translation_m, cam.translation_m, atol=1e-5)
    pts = random_visible_points(cam, 100, seed=9)
    np.testing.assert_allclose(cam.project(pts)[0], blender_pixels(clean_scene, cam_ob, pts), atol=0.01)
