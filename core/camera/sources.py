"""Cameras from files, from a checkerboard, or estimated: all as ``core.camera.pinhole.PinholeCamera``.

Formats read by :func:`load_camera` / :func:`load_cameras`:

* Qualisys ``.qca`` / ``.qca.txt`` (XML). Per camera a ``transform`` (r11..r33 and the camera's
  position x, y, z in millimetres) and an ``intrinsic`` (focal length and principal point in
  sub-pixel units of 1/64 px, radial and tangential distortion). Converted as Pose2Sim (the source
  of our sample data) converts it: world-to-camera ``R = Rx(pi) @ M``, ``t = -R @ position``, where
  M holds r11..r33 row by row and Rx(pi) turns Qualisys' camera axes (looking down -Z, +Y up)
  into OpenCV's; the distortion coefficients are divided by ``qca_distortion_divisor`` (64, as
  Pose2Sim does).
* JSON or TOML, either this project's camera description (``PinholeCamera.to_dict``; a JSON
  object with one under ``"camera"`` works too) or an OpenCV calibration in Pose2Sim's layout:
  ``matrix`` (3x3 K, integer pixel centres), ``distortions`` (k1, k2, p1, p2[, k3]), ``rotation``
  (a Rodrigues vector or a 3x3 matrix, world to camera), ``translation`` (metres), ``size``
  (width, height px). A file may hold several cameras, one per top-level table/object
  (``[cam_01]``...) or under ``"cameras"`` (an object, or a list of objects with ``"id"``);
  ``camera_id`` picks one by its key or its ``name``.

Pixel coordinates are (col, row) with pixel centres at i + 0.5 (``core.camera.pinhole``); OpenCV K
matrices are shifted by half a pixel on import and back on export. Images are (row, col).
A camera inside a .blend is read by ``sportreg_addon.adapter.camera``, not here.
"""

import json
import logging
import math
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .pinhole import PinholeCamera, look_at_camera
from ..errors import InputFileError, ParameterError, SportregError
from ..status import CalibrationStatus

log = logging.getLogger(__name__)

QCA_SUBPIXELS_PER_PX = 64.0  # Qualisys stores focal lengths and principal points in 1/64 px
_RX_PI = np.diag([1.0, -1.0, -1.0])  # Qualisys camera axes -> OpenCV camera axes


# ----------------------------------------------------------------------------------------------
# Reading


def load_cameras(path, qca_distortion_divisor=QCA_SUBPIXELS_PER_PX):
    """Every camera in a .qca(.txt), .json or .toml file, as {camera id: PinholeCamera}, in file order.

    The id is the Qualisys serial, or the entry's ``name`` when it has one, else its table key.
    """
    return _read_all(path, qca_distortion_divisor)[0]


def _read_all(path, qca_distortion_divisor):
    """({id: camera}, {table key: id}) of a camera file."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "camera file not found.")
    name = path.name.lower()
    if name.endswith((".qca", ".qca.txt", ".xml")):
        return _read_qca(path, qca_distortion_divisor), {}
    if name.endswith(".json"):
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise InputFileError(path, f"not readable JSON ({exc}).") from None
        return _cameras_from_mapping(data, path)
    if name.endswith(".toml"):
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise InputFileError(path, f"not readable TOML ({exc}).") from None
        return _cameras_from_mapping(data, path)
    raise InputFileError(path, "unknown camera file type; expected .qca, .qca.txt, .json or .toml.")


def load_camera(path, camera_id=None, qca_distortion_divisor=QCA_SUBPIXELS_PER_PX):
    """One camera of a file (see the module docstring). ``camera_id``: needed when the file holds several."""
    cameras, aliases = _read_all(path, qca_distortion_divisor)
    camera_id = aliases.get(camera_id, camera_id)
    if camera_id is None:
        if len(cameras) != 1:
            raise InputFileError(path, f"holds {len(cameras)} cameras ({', '.join(cameras)}); give `camera_id`.")
        return next(iter(cameras.values()))
    if camera_id not in cameras:
        raise InputFileError(path, f"no camera `camera_id`={camera_id!r}; it holds {', '.join(cameras)}.")
    return cameras[camera_id]


def _attr_float(elem, key, path, serial):
    try:
        return float(elem.attrib[key])
    except KeyError:
        raise InputFileError(path, f"camera {serial}: <{elem.tag}> has no `{key}` attribute.") from None
    except ValueError:
        raise InputFileError(path, f"camera {serial}: <{elem.tag}> `{key}`={elem.attrib[key]!r} is not a "
                                   "number.") from None


def _read_qca(path, distortion_divisor):
    if not distortion_divisor > 0:
        raise ParameterError(f"`qca_distortion_divisor` must be positive, got {distortion_divisor}.")
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InputFileError(path, f"not readable Qualisys XML ({exc}).") from None
    cams = {}
    for k, cam in enumerate(root.findall("cameras/camera")):
        serial = cam.attrib.get("serial") or f"camera{k + 1}"
        tr, intr = cam.find("transform"), cam.find("intrinsic")
        fov = cam.find("fov_video")
        if tr is None or intr is None or fov is None:
            raise InputFileError(path, f"camera {serial}: needs <transform>, <intrinsic> and <fov_video>.")
        g = {key: _attr_float(tr, key, path, serial) for key in
             ("r11", "r12", "r13", "r21", "r22", "r23", "r31", "r32", "r33", "x", "y", "z")}
        f = {key: _attr_float(fov, key, path, serial) for key in ("left", "right", "top", "bottom")}
        i = {key: _attr_float(intr, key, path, serial) for key in
             ("focalLengthU", "focalLengthV", "centerPointU", "centerPointV")}
        dist = [float(intr.attrib.get(key, 0.0)) / distortion_divisor for key in
                ("radialDistortion1", "radialDistortion2", "tangentalDistortion1", "tangentalDistortion2",
                 "radialDistortion3")]
        m = np.array([[g["r11"], g["r12"], g["r13"]], [g["r21"], g["r22"], g["r23"]],
                      [g["r31"], g["r32"], g["r33"]]])
        rot = _RX_PI @ m
        pos_m = np.array([g["x"], g["y"], g["z"]]) / 1000.0
        width = int(round(f["right"] - f["left"] + 1))
        height = int(round(f["bottom"] - f["top"] + 1))
        k_cv = np.array([[i["focalLengthU"] / QCA_SUBPIXELS_PER_PX, 0.0,
                          i["centerPointU"] / QCA_SUBPIXELS_PER_PX - f["left"]],
                         [0.0, i["focalLengthV"] / QCA_SUBPIXELS_PER_PX,
                          i["centerPointV"] / QCA_SUBPIXELS_PER_PX - f["top"]], [0.0, 0.0, 1.0]])
        try:
            cams[serial] = PinholeCamera.from_opencv(k_cv, rot, -rot @ pos_m, width, height, dist)
        except ParameterError as exc:
            raise InputFileError(path, f"camera {serial}: {exc}") from None
    if not cams:
        raise InputFileError(path, "no <cameras>/<camera> element: not a Qualisys calibration.")
    return cams


def _cameras_from_mapping(data, path):
    if not isinstance(data, dict):
        raise InputFileError(path, "holds no camera description (expected an object/table).")
    if "camera" in data and isinstance(data["camera"], dict):
        data = data["camera"]
    elif isinstance(data.get("cameras"), list):  # [{"id": ..., ...}, ...]
        data = {str(c.get("id", k)): c for k, c in enumerate(data["cameras"]) if isinstance(c, dict)}
    elif isinstance(data.get("cameras"), dict):  # {"cameras": {id: camera, ...}}
        data = data["cameras"]
    if _looks_like_camera(data):
        name = data["name"] if isinstance(data.get("name"), str) else path.stem
        return {name: _camera_from_entry(data, path, name)}, {}
    cams, aliases = {}, {}
    for key, entry in data.items():
        if isinstance(entry, dict) and _looks_like_camera(entry):
            # Pose2Sim: [cam_01] name = "cam01"; either picks it.
            name = entry["name"] if isinstance(entry.get("name"), str) else str(key)
            if name in cams:
                raise InputFileError(path, f"two cameras are named {name!r}.")
            cams[name] = _camera_from_entry(entry, path, key)
            aliases[str(key)] = name
    if not cams:
        raise InputFileError(path, "no camera found: expected fx_px... (this project's layout) or matrix, "
                                   "distortions, rotation, translation, size (OpenCV / Pose2Sim layout).")
    return cams, aliases


def _looks_like_camera(d):
    return "fx_px" in d or "matrix" in d or "K" in d


def _camera_from_entry(d, path, key):
    if "fx_px" in d:
        try:
            return PinholeCamera.from_dict(d, source=f"{path} [{key}]")
        except ParameterError as exc:
            raise InputFileError(path, str(exc).split(": ", 1)[-1]) from None
    try:
        k = np.asarray(d.get("matrix", d.get("K")), dtype=float)
        rot = np.asarray(d["rotation"], dtype=float)
        t = np.asarray(d["translation"], dtype=float).reshape(-1)
        size = np.asarray(d["size"], dtype=float).reshape(-1)
        dist = np.asarray(d.get("distortions", d.get("dist", ())), dtype=float).reshape(-1)
    except KeyError as exc:
        raise InputFileError(path, f"camera [{key}]: missing `{exc.args[0]}` (needed: matrix, rotation, "
                                   "translation, size).") from None
    except (TypeError, ValueError) as exc:
        raise InputFileError(path, f"camera [{key}]: a value is not numeric ({exc}).") from None
    if k.shape != (3, 3) or rot.size not in (3, 9) or t.shape != (3,) or size.shape != (2,):
        raise InputFileError(path, f"camera [{key}]: expected `matrix` 3x3, `rotation` 3 or 3x3, `translation` 3 "
                                   f"and `size` 2 values; got {k.shape}, {rot.shape}, {t.shape}, {size.shape}.")
    if bool(d.get("fisheye", False)):
        raise InputFileError(path, f"camera [{key}]: fisheye models are not supported.")
    try:
        return PinholeCamera.from_opencv(k, rot.reshape(3, 3) if rot.size == 9 else rot, t, int(size[0]),
                                         int(size[1]), dist)
    except ParameterError as exc:
        raise InputFileError(path, f"camera [{key}]: {exc}") from None


# ----------------------------------------------------------------------------------------------
# Writing


def opencv_dict(camera, name=None):
    """An OpenCV (Pose2Sim layout) description: K with integer pixel centres, Rodrigues rotation."""
    k = camera.K.copy()
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    rvec, _ = cv2.Rodrigues(camera.rotation)
    d = {"size": [camera.width_px, camera.height_px], "matrix": k.tolist(),
         "distortions": list(camera.distortion) or [0.0, 0.0, 0.0, 0.0], "rotation": rvec.reshape(3).tolist(),
         "translation": camera.translation_m.tolist(), "fisheye": False}
    if name is not None:
        d = {"name": str(name), **d}
    return d


def save_cameras(cameras, path):
    """Write {id: PinholeCamera} as .json or .toml in the OpenCV layout that :func:`load_cameras` reads."""
    path = Path(path)
    if not cameras:
        raise ParameterError("`cameras` is empty.")
    tables = {str(key): opencv_dict(cam, key) for key, cam in cameras.items()}
    name = path.name.lower()
    if name.endswith(".json"):
        text = json.dumps(tables, indent=2)
    elif name.endswith(".toml"):
        text = _to_toml(tables)
    else:
        raise ParameterError(f"`path` {path}: expected a .json or .toml file name.")
    try:
        path.write_text(text)
    except OSError as exc:
        raise InputFileError(path, f"cannot be written ({exc.strerror}).") from None
    return path


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def _to_toml(tables):
    lines = []
    for key, table in tables.items():
        lines.append(f"[{json.dumps(key)}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Undistortion


def undistort_frames(frames, camera):
    """Frames (N, H, W[, 3]) or one (H, W[, 3]) seen by ``camera``, undistorted (cv2.undistort, same K).

    Returns the undistorted frames and the camera they now follow (the same without distortion).
    A camera without distortion returns the input unchanged.
    """
    arr = np.asarray(frames)
    single = arr.ndim == 2 or (arr.ndim == 3 and arr.shape[-1] in (1, 3, 4) and arr.shape[0] == camera.height_px)
    batch = arr[None] if single else arr
    if batch.ndim not in (3, 4) or batch.shape[1:3] != (camera.height_px, camera.width_px):
        raise ParameterError(f"`frames` must be (N, {camera.height_px}, {camera.width_px}[, C]) for this camera, "
                             f"got {arr.shape}.")
    plain = PinholeCamera(camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, camera.rotation,
                          camera.translation_m, camera.width_px, camera.height_px)
    if not camera.has_distortion:
        return arr, plain
    k_cv = camera.K.copy()
    k_cv[0, 2] -= 0.5
    k_cv[1, 2] -= 0.5
    dist = np.asarray(camera.distortion, dtype=float)
    map1, map2 = cv2.initUndistortRectifyMap(k_cv, dist, None, k_cv, (camera.width_px, camera.height_px),
                                             cv2.CV_32FC1)
    out = np.stack([cv2.remap(f, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) for f in batch])
    return (out[0] if single else out), plain


# ----------------------------------------------------------------------------------------------
# Checkerboard calibration


@dataclass(frozen=True)
class CheckerboardParams:
    """A printed checkerboard: inner corner counts and square size."""

    inner_corners: tuple = (9, 6)  # (columns, rows) of inner corners, as cv2.findChessboardCorners takes them
    square_size_m: float = 0.025  # side of one square, metres
    min_views: int = 3  # images with a detected board needed to calibrate
    fix_aspect_ratio: bool = False  # calibrate with fx = fy
    zero_tangential: bool = False  # calibrate without tangential distortion

    def __post_init__(self):
        if len(self.inner_corners) != 2 or min(self.inner_corners) < 2:
            raise ParameterError(f"`inner_corners` must be (columns, rows), each >= 2, got {self.inner_corners}.")
        if not self.square_size_m > 0:
            raise ParameterError(f"`square_size_m` must be positive, got {self.square_size_m}.")
        if self.min_views < 1:
            raise ParameterError(f"`min_views` must be at least 1, got {self.min_views}.")


@dataclass(kw_only=True)
class CalibrationResult:
    status: CalibrationStatus
    message: str
    camera: PinholeCamera | None  # intrinsics; extrinsics are those of the first used view
    rms_px: float = float("nan")  # OpenCV's RMS reprojection error
    used_views: list = field(default_factory=list)  # indices of the images whose board was found
    view_error_px: list = field(default_factory=list)  # per used view, RMS reprojection error

    def __post_init__(self):
        self.status = CalibrationStatus(self.status)  # also checks it


def checkerboard_object_points(params):
    """(n, 3) board corners in the board's frame (metres, z = 0), in cv2.findChessboardCorners' order."""
    cols, rows = params.inner_corners
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32)
    return np.hstack([grid * params.square_size_m, np.zeros((len(grid), 1), np.float32)])


def calibrate_checkerboard(images, params=CheckerboardParams()):
    """Intrinsics (and distortion) from images of a checkerboard (OpenCV), as a CalibrationResult."""
    if len(images) == 0:
        raise ParameterError("`images` is empty.")
    sizes = {np.asarray(im).shape[:2] for im in images}
    if len(sizes) != 1:
        raise ParameterError(f"`images` must share one size, got {sorted(sizes)}.")
    (h, w), = sizes
    obj = checkerboard_object_points(params)
    obj_pts, img_pts, used = [], [], []
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-4)
    for k, im in enumerate(images):
        gray = np.asarray(im)
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        found, corners = cv2.findChessboardCorners(gray, tuple(params.inner_corners),
                                                   cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            log.info("checkerboard not found in image %d", k)
            continue
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
        obj_pts.append(obj)
        img_pts.append(corners)
        used.append(k)
    if len(used) < params.min_views:
        return CalibrationResult(status=CalibrationStatus.TOO_FEW_VIEWS,
                                 message=f"the {params.inner_corners[0]}x{params.inner_corners[1]} board was found in "
                                         f"{len(used)} of {len(images)} images; {params.min_views} needed.",
                                 camera=None, used_views=used)
    flags = (cv2.CALIB_FIX_ASPECT_RATIO if params.fix_aspect_ratio else 0) | \
            (cv2.CALIB_ZERO_TANGENT_DIST if params.zero_tangential else 0)
    k0 = np.array([[max(w, h), 0, w / 2], [0, max(w, h), h / 2], [0, 0, 1]], float)
    rms, k_cv, dist, rvecs, tvecs = cv2.calibrateCamera(obj_pts, img_pts, (w, h), k0, None, flags=flags)
    errs = []
    for o, p, rv, tv in zip(obj_pts, img_pts, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, rv, tv, k_cv, dist)
        errs.append(float(np.sqrt(np.mean(np.sum((proj - p) ** 2, axis=-1)))))
    cam = PinholeCamera.from_opencv(k_cv, rvecs[0], tvecs[0], w, h, dist.reshape(-1)[:5])
    return CalibrationResult(status=CalibrationStatus.OK,
                             message=f"calibrated from {len(used)} of {len(images)} images, RMS {rms:.3f} px.",
                             camera=cam, rms_px=float(rms), used_views=used, view_error_px=errs)


# ----------------------------------------------------------------------------------------------
# Estimate when nothing is given


@dataclass(frozen=True)
class CameraEstimateParams:
    """A camera guessed from the image size alone: a stated horizontal field of view, no distortion,
    principal point at the image centre, placed in front of the performer (-Y) looking at them."""

    fov_x_deg: float = 60.0  # horizontal field of view; a phone's main camera is ~65-70, a webcam ~60
    distance_m: float = 5.0  # camera to performer
    height_m: float = 1.2  # camera height above the floor (the performer's mid height is the target)
    target_height_m: float = 1.0

    def __post_init__(self):
        if not 1.0 < self.fov_x_deg < 170.0:
            raise ParameterError(f"`fov_x_deg` must be in (1, 170) degrees, got {self.fov_x_deg}.")
        if not self.distance_m > 0:
            raise ParameterError(f"`distance_m` must be positive, got {self.distance_m}.")


@dataclass(kw_only=True)
class CameraInfo:
    """A camera and where it came from; ``estimated`` tells reports to say it was guessed."""

    camera: PinholeCamera
    estimated: bool
    source: str  # the file it was read from, or "estimated from the image size"
    message: str = ""


def estimate_camera(width_px, height_px, params=CameraEstimateParams()):
    """A CameraInfo with ``estimated=True``: focal length from ``params.fov_x_deg``; the extrinsics are a
    placeholder framing for the stage-2 transform search to correct."""
    if int(width_px) < 8 or int(height_px) < 8:
        raise ParameterError(f"image size must be at least 8x8 px, got {width_px}x{height_px}.")
    cam = look_at_camera((0.0, -params.distance_m, params.height_m), (0.0, 0.0, params.target_height_m),
                         fov_x_deg=params.fov_x_deg, width_px=int(width_px), height_px=int(height_px))
    f_px = cam.fx_px
    msg = (f"camera estimated: focal length {f_px:.1f} px from an assumed horizontal field of view of "
           f"{params.fov_x_deg:g} deg, no lens distortion, principal point at the image centre; placement "
           f"{params.distance_m:g} m in front of the performer.")
    return CameraInfo(camera=cam, estimated=True, source="estimated from the image size", message=msg)


def camera_info(path=None, camera_id=None, image_size_px=None, estimate=CameraEstimateParams(), crop_tolerance_px=0):
    """The camera of ``path`` (estimated=False), or, with no path, one estimated for ``image_size_px``
    (W, H). With both, the file's image size must match ``image_size_px``; a video smaller than the
    calibration by at most ``crop_tolerance_px`` per side is taken as cropped at its right/bottom
    edge (K unchanged; Pose2Sim's cam01/cam02 videos are 1080 px wide for a 1088 px calibration),
    which the message says."""
    if path is None:
        if image_size_px is None:
            raise ParameterError("`image_size_px` is needed to estimate a camera when no camera file is given.")
        return estimate_camera(*image_size_px, estimate)
    cam = load_camera(path, camera_id)
    msg = f"camera read from {path}."
    if image_size_px is not None and (cam.width_px, cam.height_px) != tuple(int(v) for v in image_size_px):
        vw, vh = (int(v) for v in image_size_px)
        dw, dh = cam.width_px - vw, cam.height_px - vh
        if not (0 <= dw <= crop_tolerance_px and 0 <= dh <= crop_tolerance_px):
            raise InputFileError(path, f"the camera is {cam.width_px}x{cam.height_px} px but the video is "
                                       f"{vw}x{vh} px (`crop_tolerance_px`={crop_tolerance_px}).")
        cam = PinholeCamera(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, cam.rotation, cam.translation_m, vw, vh,
                            cam.distortion)
        msg += (f" The calibration is {vw + dw}x{vh + dh} px and the video {vw}x{vh} px: taken as cropped at the "
                "right/bottom edge, intrinsics unchanged.")
        log.warning("%s", msg)
    return CameraInfo(camera=cam, estimated=False, source=str(path), message=msg)


# ----------------------------------------------------------------------------------------------
# Multi-view checks


def triangulate(cameras, colrow_px):
    """Least-squares (DLT) 3D point from >= 2 views: ``cameras`` list, ``colrow_px`` (V, 2) (NaN = unseen).

    Distortion is removed from the observations first. Returns (xyz_m (3,), per-view reprojection
    error px (V,), NaN where unseen).
    """
    uv = np.asarray(colrow_px, dtype=float).reshape(len(cameras), 2)
    rows = []
    for cam, p in zip(cameras, uv):
        if not np.all(np.isfinite(p)):
            continue
        origin, d = cam.rays(p)
        # Two planes through the ray: (I - d d^T) (X - o) = 0 has rank 2.
        proj = np.eye(3) - np.outer(d, d)
        rows.append((proj, proj @ origin))
    if len(rows) < 2:
        raise SportregError(f"triangulation needs >= 2 views, got {len(rows)}.")
    a = np.concatenate([r[0] for r in rows])
    b = np.concatenate([r[1] for r in rows])
    xyz = np.linalg.lstsq(a, b, rcond=None)[0]
    err = np.full(len(cameras), np.nan)
    for k, (cam, p) in enumerate(zip(cameras, uv)):
        if np.all(np.isfinite(p)):
            q, _ = cam.project(xyz)
            err[k] = float(np.hypot(*(q - p)))
    return xyz, err


def fov_deg(camera):
    """(horizontal, vertical) field of view of a camera, degrees."""
    return (math.degrees(2 * math.atan(camera.width_px / (2 * camera.fx_px))),
            math.degrees(2 * math.atan(camera.height_px / (2 * camera.fy_px))))
