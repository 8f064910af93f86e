"""Blender camera object <-> core PinholeCamera.

Blender's view plane (source: BKE_camera_params_compute_viewplane): with
``viewfac = W`` for horizontal fit and ``(aspy / aspx) * H`` for vertical fit,
``fx = lens * viewfac / sensor``, ``fy = fx * aspx / aspy``,
``cx = W / 2 - shift_x * viewfac``, ``cy = H / 2 + shift_y * viewfac * aspx / aspy``.
Blender's camera looks down its local -Z with +Y up; OpenCV's looks down +Z
with +Y down, hence the diag(1, -1, -1) between the two.
"""

from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ...core.camera.pinhole import PinholeCamera
from ...core.errors import InputFileError, ParameterError

_FLIP = np.diag([1.0, -1.0, -1.0])


def _fit_and_viewfac(cam_data, width_px, height_px, asp_x, asp_y):
    fit = cam_data.sensor_fit
    sensor_mm = cam_data.sensor_height if fit == "VERTICAL" else cam_data.sensor_width
    if fit == "AUTO":
        fit = "HORIZONTAL" if asp_x * width_px >= asp_y * height_px else "VERTICAL"
    viewfac = width_px if fit == "HORIZONTAL" else (asp_y / asp_x) * height_px
    return sensor_mm, viewfac


def camera_from_blender(cam_ob, scene):
    """PinholeCamera for a perspective camera object and the scene's render settings."""
    if cam_ob is None or cam_ob.type != "CAMERA":
        raise ParameterError(f"`cam_ob` must be a camera object, got {getattr(cam_ob, 'type', None)!r}.")
    cam = cam_ob.data
    if cam.type != "PERSP":
        raise ParameterError(f"camera '{cam_ob.name}' is {cam.type}; only perspective cameras are supported.")
    r = scene.render
    scale = r.resolution_percentage / 100.0
    width_px = int(r.resolution_x * scale)
    height_px = int(r.resolution_y * scale)
    asp_x, asp_y = r.pixel_aspect_x, r.pixel_aspect_y
    sensor_mm, viewfac = _fit_and_viewfac(cam, width_px, height_px, asp_x, asp_y)
    fx = cam.lens * viewfac / sensor_mm
    fy = fx * asp_x / asp_y
    cx = width_px / 2.0 - cam.shift_x * viewfac
    cy = height_px / 2.0 + cam.shift_y * viewfac * asp_x / asp_y
    mw = np.array(cam_ob.matrix_world)
    lin = mw[:3, :3]
    rot_c2w = lin / np.linalg.norm(lin, axis=0)
    w2c = rot_c2w.T
    rotation = _FLIP @ w2c
    translation = -rotation @ mw[:3, 3]
    return PinholeCamera(fx, fy, cx, cy, rotation, translation, width_px, height_px)


def camera_to_blender(camera, cam_ob, scene, sensor_width_mm=36.0):
    """Set a Blender camera object and the scene resolution to reproduce ``camera``.

    Lens distortion cannot be represented: undistort the video first.
    """
    if camera.has_distortion:
        raise ParameterError("`camera` has lens distortion, which a Blender camera cannot represent; "
                             "undistort the video and use the undistorted camera.")
    cam = cam_ob.data
    r = scene.render
    r.resolution_x = camera.width_px
    r.resolution_y = camera.height_px
    r.resolution_percentage = 100
    ratio = camera.fx_px / camera.fy_px  # = aspy / aspx
    if ratio >= 1.0:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0, ratio
    else:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0 / ratio, 1.0
    cam.type = "PERSP"
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = sensor_width_mm
    viewfac = camera.width_px
    cam.lens = camera.fx_px * sensor_width_mm / viewfac
    cam.shift_x = (camera.width_px / 2.0 - camera.cx_px) / viewfac
    cam.shift_y = (camera.cy_px - camera.height_px / 2.0) / (viewfac * r.pixel_aspect_x / r.pixel_aspect_y)
    c2w = np.eye(4)
    c2w[:3, :3] = (_FLIP @ camera.rotation).T
    c2w[:3, 3] = camera.center_world_m
    cam_ob.matrix_world = Matrix(c2w.tolist())
    return cam_ob


def camera_from_blend(path, camera_name=None):
    """PinholeCamera of a camera object in a .blend file, with the resolution of the scene that holds it.

    ``camera_name``: the camera object's name; without it the active camera of the file's first scene
    (or its only camera). The file is linked for the reading and unlinked again: nothing stays in the
    current file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "camera file not found.")
    before = set(bpy.data.libraries)
    try:
        with bpy.data.libraries.load(str(path), link=True) as (src, dst):
            dst.scenes = list(src.scenes)
    except (OSError, RuntimeError) as exc:
        raise InputFileError(path, f"Blender cannot read it ({str(exc).strip().splitlines()[-1]}).") from None
    libs = [lib for lib in bpy.data.libraries if lib not in before]
    try:
        scenes = [sc for sc in dst.scenes if sc is not None]
        cams = {}
        for sc in scenes:
            for ob in sc.objects:
                if ob.type == "CAMERA":
                    cams.setdefault(ob.name, (ob, sc))
        if not cams:
            raise InputFileError(path, "holds no camera object.")
        if camera_name is None:
            active = scenes[0].camera if scenes and scenes[0].camera is not None else None
            if active is None and len(cams) > 1:
                raise InputFileError(path, f"holds {len(cams)} cameras ({', '.join(sorted(cams))}) and no active "
                                           "one; give the camera's object name as `camera_id`.")
            camera_name = active.name if active is not None else next(iter(cams))
        if camera_name not in cams:
            raise InputFileError(path, f"no camera object `camera_id`={camera_name!r}; it holds "
                                       f"{', '.join(sorted(cams))}.")
        ob, sc = cams[camera_name]
        # A linked object's world matrix is evaluated only in a view layer (parents, constraints).
        coll = bpy.context.scene.collection
        coll.objects.link(ob)
        try:
            bpy.context.view_layer.update()
            return camera_from_blender(ob, sc)
        except ParameterError as exc:
            raise InputFileError(path, f"camera '{camera_name}': {exc}") from None
        finally:
            coll.objects.unlink(ob)
    finally:
        for lib in libs:
            bpy.data.libraries.remove(lib)


FIRST_FRAME = 1  # scene frame of video frame 0, in result.blend and in the UI


def set_scene_fps(scene, fps):
    """The scene's frame rate to ``fps`` frames per second exactly (render.fps / render.fps_base)."""
    whole = max(int(round(fps)), 1)
    scene.render.fps = whole
    scene.render.fps_base = whole / fps


def set_video_background(cam_ob, clip):
    """``clip`` (a MovieClip) as the camera's background, from video frame 0 at ``FIRST_FRAME``; reuses the
    camera's movie background when it has one."""
    clip.frame_start = FIRST_FRAME
    cam = cam_ob.data
    cam.show_background_images = True
    bg = next((b for b in cam.background_images if b.source == "MOVIE_CLIP"), None) or cam.background_images.new()
    bg.source = "MOVIE_CLIP"
    bg.clip = clip
    return bg
