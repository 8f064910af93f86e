"""A simulated handheld phone: each output frame is a view of a still "scene" image through a moving camera
(a slow pan, a shake, a zoom, a slight roll), with the true motion known.

``handheld_views`` gives per frame the similarity ``M`` that takes output pixels to scene pixels (OpenCV
convention: integer pixel centres, (col, row)); every frame's view stays inside the scene (the zoom is at
least ``min_zoom`` > 1, so there is room for the pan and the shake). ``true_motion`` turns them into the
homographies of ``segmentation.stabilize`` (reference frame px -> frame px).
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ParameterError


@dataclass(frozen=True)
class HandheldParams:
    zoom_start: float = 1.08  # the scene's share seen: 1 / zoom of its width (> 1 leaves room to move)
    zoom_end: float = 1.3  # zoom at the last frame (a smooth ramp between)
    pan_px: tuple = (18.0, -10.0)  # (col, row) drift of the view over the clip, in scene px at zoom 1
    shake_px: float = 2.5  # standard deviation of the hand's shake (smoothed random walk), scene px
    roll_deg: float = 1.5  # largest roll (a slow sine)
    shake_smooth_frames: float = 3.0  # Gaussian smoothing of the shake, frames

    def __post_init__(self):
        if not (self.zoom_start >= 1.0 and self.zoom_end >= 1.0):
            raise ParameterError(f"`zoom_start`/`zoom_end` must be >= 1, got {self.zoom_start}, {self.zoom_end}.")
        if self.shake_px < 0 or self.shake_smooth_frames <= 0:
            raise ParameterError("`shake_px` must be >= 0 and `shake_smooth_frames` > 0.")


def handheld_views(n_frames, size_px, params=HandheldParams(), rng=0):
    """(N, 3, 3) output px -> scene px of each frame, for a (W, H) scene filmed at the same size."""
    rng = np.random.default_rng(rng)
    w, h = size_px
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    t = np.linspace(0.0, 1.0, n_frames)
    zoom = params.zoom_start + (params.zoom_end - params.zoom_start) * (3 * t ** 2 - 2 * t ** 3)
    scale_ref = w / 1000.0  # pixel sizes are given for a 1000 px wide scene: the same look at any size
    shake = rng.normal(0.0, 1.0, (n_frames + 20, 2))
    k = np.exp(-0.5 * (np.arange(-10, 11) / params.shake_smooth_frames) ** 2)
    shake = np.stack([np.convolve(shake[:, j], k / np.sqrt((k ** 2).sum()), "same") for j in (0, 1)], 1)[10:-10]
    shake *= params.shake_px * scale_ref
    pan = np.outer(t, params.pan_px) * scale_ref
    roll = np.radians(params.roll_deg) * np.sin(2 * np.pi * 0.7 * t)
    out = np.zeros((n_frames, 3, 3))
    for i in range(n_frames):
        cs, sn = np.cos(roll[i]), np.sin(roll[i])
        a = np.array([[cs, -sn], [sn, cs]]) / zoom[i]
        centre = c + pan[i] + shake[i]
        half = np.abs(a) @ c  # the view's half extent in the scene
        centre = np.clip(centre, half, np.array([w - 1, h - 1]) - half)  # the view stays in the scene
        out[i, :2, :2] = a
        out[i, :2, 2] = centre - a @ c
        out[i, 2, 2] = 1.0
    return out


def film(scene_bgr, view, size_px=None, nearest=False):
    """One output frame: the scene seen through ``view`` (output px -> scene px)."""
    size = tuple(size_px) if size_px is not None else (scene_bgr.shape[1], scene_bgr.shape[0])
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(scene_bgr, np.asarray(view)[:2], size, flags=interp | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REFLECT)


def true_motion(views, reference_frame=0):
    """(N, 3, 3) reference frame px -> frame px (``stabilize.CameraMotion.homographies``) of the views."""
    return np.array([np.linalg.inv(v) @ views[reference_frame] for v in views])


def corner_error_px(h_est, h_true, size_px):
    """(N,) largest distance between the image corners mapped by the estimated and the true homographies."""
    w, h = size_px
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float)
    out = []
    for a, b in zip(h_est, h_true):
        pa, pb = corners @ np.asarray(a).T, corners @ np.asarray(b).T
        out.append(np.linalg.norm(pa[:, :2] / pa[:, 2:] - pb[:, :2] / pb[:, 2:], axis=1).max())
    return np.array(out)


def view_camera(camera, view):
    """The pinhole camera of a frame filmed through ``view`` (a zoom and shift, no roll) of the scene ``camera``."""
    a = np.asarray(view, dtype=float)
    if abs(a[0, 1]) > 1e-9 or abs(a[1, 0]) > 1e-9 or abs(a[0, 0] - a[1, 1]) > 1e-12:
        raise ParameterError("`view` must be a zoom and a shift (no roll) to be a pinhole camera's view.")
    zoom = 1.0 / a[0, 0]
    # OpenCV centres: scene = frame / zoom + t; corner-origin pixels: u_frame = (u_scene - x0) * zoom.
    x0, y0 = a[:2, 2] + 0.5 - 0.5 / zoom
    return camera.cropped_scaled(x0, y0, zoom, zoom, camera.width_px, camera.height_px)
