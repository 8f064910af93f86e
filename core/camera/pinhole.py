"""Pinhole camera with optional OpenCV lens distortion.

Conventions
-----------
* Extrinsics as OpenCV: ``x_cam = R @ x_world + t`` (metres); the camera looks
  along +Z of its frame, +X to the image right, +Y down the image.
* Pixel coordinates are (col, row), origin at the top-left *corner* of the image:
  pixel (i, j) covers [i, i+1) x [j, j+1) and its centre is (i + 0.5, j + 0.5).
  OpenCV calibrations put pixel centres at integers: use
  :meth:`PinholeCamera.from_opencv`, which adds the half pixel.
* Distortion: OpenCV's (k1, k2, p1, p2[, k3]) model on normalised coordinates.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputFileError, ParameterError


@dataclass(frozen=True)
class PinholeCamera:
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    rotation: np.ndarray  # (3, 3) world -> camera
    translation_m: np.ndarray  # (3,)
    width_px: int
    height_px: int
    distortion: tuple = ()  # OpenCV (k1, k2, p1, p2[, k3])

    def __post_init__(self):
        r = np.asarray(self.rotation, dtype=float)
        t = np.asarray(self.translation_m, dtype=float).reshape(-1)
        if r.shape != (3, 3) or abs(np.linalg.det(r) - 1.0) > 1e-6 or not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
            raise ParameterError("`rotation` must be a 3x3 proper rotation matrix.")
        if t.shape != (3,):
            raise ParameterError(f"`translation_m` must have 3 values, got {t.shape}.")
        if not (self.fx_px > 0 and self.fy_px > 0):
            raise ParameterError(f"focal lengths must be positive, got fx_px={self.fx_px}, fy_px={self.fy_px}.")
        if int(self.width_px) < 1 or int(self.height_px) < 1:
            raise ParameterError(f"image size must be positive, got {self.width_px}x{self.height_px}.")
        dist = tuple(float(d) for d in self.distortion)
        if len(dist) not in (0, 4, 5):
            raise ParameterError(f"`distortion` must hold 0, 4 or 5 OpenCV coefficients, got {len(dist)}.")
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation_m", t)
        object.__setattr__(self, "width_px", int(self.width_px))
        object.__setattr__(self, "height_px", int(self.height_px))
        object.__setattr__(self, "distortion", dist)

    @classmethod
    def from_opencv(cls, camera_matrix, rvec_or_rotation, tvec_m, width_px, height_px, dist_coeffs=()):
        """From OpenCV calibration output (integer pixel centres)."""
        k = np.asarray(camera_matrix, dtype=float)
        rot = np.asarray(rvec_or_rotation, dtype=float)
        if rot.size == 3:
            import cv2
            rot, _ = cv2.Rodrigues(rot.reshape(3, 1))
        dist = tuple(np.asarray(dist_coeffs, dtype=float).reshape(-1)[:5])
        return cls(k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5, rot, np.reshape(tvec_m, 3), width_px, height_px,
                   dist)

    def to_dict(self):
        """JSON-ready description (the conventions of this module)."""
        return {"fx_px": self.fx_px, "fy_px": self.fy_px, "cx_px": self.cx_px, "cy_px": self.cy_px,
                "rotation": self.rotation.tolist(), "translation_m": self.translation_m.tolist(),
                "width_px": self.width_px, "height_px": self.height_px, "distortion": list(self.distortion)}

    @classmethod
    def from_dict(cls, d, source="camera"):
        try:
            return cls(float(d["fx_px"]), float(d["fy_px"]), float(d["cx_px"]), float(d["cy_px"]),
                       np.array(d["rotation"], dtype=float), np.array(d["translation_m"], dtype=float),
                       int(d["width_px"]), int(d["height_px"]), tuple(d.get("distortion", ())))
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"{source}: not a camera description ({exc!r}); expected keys fx_px, fy_px, "
                                 "cx_px, cy_px, rotation, translation_m, width_px, height_px.") from None

    @property
    def K(self):
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def center_world_m(self):
        return -self.rotation.T @ self.translation_m

    @property
    def has_distortion(self):
        return any(abs(d) > 0 for d in self.distortion)

    def world_to_camera(self, xyz_world_m):
        x = np.asarray(xyz_world_m, dtype=float)
        return x @ self.rotation.T + self.translation_m

    def project(self, xyz_world_m):
        """(..., 3) world points -> ((..., 2) (col, row) px, (...) depth_m along the optical axis).

        Points behind the camera get NaN pixel coordinates and their (negative) depth.
        """
        xc = self.world_to_camera(xyz_world_m)
        depth_m = xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = xc[..., 0] / depth_m
            yn = xc[..., 1] / depth_m
        if self.has_distortion:
            xn, yn = self._distort(xn, yn)
        uv = np.stack([self.fx_px * xn + self.cx_px, self.fy_px * yn + self.cy_px], axis=-1)
        uv[depth_m <= 0] = np.nan
        return uv, depth_m

    def _distort(self, xn, yn):
        # Not cv2.projectPoints: equal to 4e-13 px, but 2x slower at 500 points and 15x at 10k (0.6 vs 9.2 ms).
        k1, k2, p1, p2, k3 = (self.distortion + (0.0,))[:5]
        r2 = xn * xn + yn * yn
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        return xd, yd

    def rays(self, uv_px):
        """(..., 2) (col, row) px -> (origin (3,), unit directions (..., 3)) in world coordinates."""
        uv = np.asarray(uv_px, dtype=float)
        if self.has_distortion:
            import cv2
            k_cv = self.K.copy()
            k_cv[0, 2] -= 0.5
            k_cv[1, 2] -= 0.5
            pts = (uv.reshape(-1, 1, 2) - 0.5).astype(np.float64)
            und = cv2.undistortPoints(pts, k_cv, np.asarray(self.distortion)).reshape(uv.shape)
            xn, yn = und[..., 0], und[..., 1]
        else:
            xn = (uv[..., 0] - self.cx_px) / self.fx_px
            yn = (uv[..., 1] - self.cy_px) / self.fy_px
        d_cam = np.stack([xn, yn, np.ones_like(xn)], axis=-1)
        d_world = d_cam @ self.rotation
        d_world /= np.linalg.norm(d_world, axis=-1, keepdims=True)
        return self.center_world_m, d_world

    def cropped_scaled(self, x0_px, y0_px, scale_x, scale_y, width_px, height_px):
        """The camera of this camera's image cropped at corner (x0_px, y0_px) and resized by (scale_x, scale_y) to
        width_px x height_px: a pixel position u becomes (u - x0) * scale (corner-origin pixels, as cv2.resize maps
        them). The lens distortion acts on normalised coordinates and is kept."""
        if not (scale_x > 0 and scale_y > 0):
            raise ParameterError(f"`scale_x` and `scale_y` must be positive, got {scale_x}, {scale_y}.")
        return PinholeCamera(self.fx_px * scale_x, self.fy_px * scale_y, (self.cx_px - x0_px) * scale_x,
                             (self.cy_px - y0_px) * scale_y, self.rotation, self.translation_m, width_px, height_px,
                             self.distortion)

    def in_image(self, uv_px):
        uv = np.asarray(uv_px, dtype=float)
        return (uv[..., 0] >= 0) & (uv[..., 0] < self.width_px) & (uv[..., 1] >= 0) & (uv[..., 1] < self.height_px)


def look_at_camera(eye_m, target_m, up=(0.0, 0.0, 1.0), fov_x_deg=50.0, width_px=320, height_px=240):
    """A distortion-free camera at ``eye_m`` looking at ``target_m``, square pixels, centred principal point."""
    eye = np.asarray(eye_m, dtype=float)
    z = np.asarray(target_m, dtype=float) - eye
    if np.linalg.norm(z) < 1e-9:
        raise ParameterError("`eye_m` and `target_m` coincide.")
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise ParameterError("`up` is parallel to the viewing direction.")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])
    f_px = 0.5 * width_px / np.tan(np.radians(fov_x_deg) / 2)
    return PinholeCamera(f_px, f_px, width_px / 2, height_px / 2, rot, -rot @ eye, width_px, height_px)


def load_camera_json(path):
    """A camera from a JSON file: a camera description, or an object with one under "camera" (case.json)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "camera file not found.")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputFileError(path, f"not readable JSON ({exc}).") from None
    if isinstance(data, dict) and "camera" in data:
        data = data["camera"]
    if not isinstance(data, dict):
        raise InputFileError(path, "holds no camera description.")
    try:
        return PinholeCamera.from_dict(data, source=str(path))
    except ParameterError as exc:
        raise InputFileError(path, str(exc).split(": ", 1)[-1]) from None
