"""A performer's video rendered in Blender: synthetic cases with ground truth (issue 4).

A body posed by core postures is rendered by BLENDER_WORKBENCH with studio (or flat) light,
composited over a plain colour or a background plate, and written as mp4 (cv2, 'mp4v') and/or
PNG frames. Each frame's exact silhouette is returned too: the "true silhouettes", which
``core.imaging.raster.rasterize_mask`` reproduces for the same postures and camera.

Images are (row, col) arrays, row 0 at the top; colour images are BGR uint8 as cv2 reads and
writes them; parameters give colours as sRGB bytes (r, g, b).

Why it is done this way (bpy 5.0.1, 2-core dev machine, 320x240, 4960-triangle mannequin):

* Read-back: ``Render Result`` has no pixels in background mode, so each render is saved to
  /dev/shm as uncompressed RGBA TIFF and read by cv2 (~2.5 ms; PNG 5-15 ms; BMP has no alpha;
  this cv2 reads neither TGA nor EXR). Blender's TIFF alpha is premultiplied, so the composite
  over the plate is ``colour + (1 - alpha) * plate``, in numpy (~5 ms with the noise).
* Workbench render: AA 'OFF' ~9 ms, 'FXAA' ~30 ms, '5' ~45 ms, '8' ~70 ms (twice that while
  other jobs load the machine); shadows triple it.
* Silhouette, IoU against core.imaging.raster over the 60-frame sample swing (min per frame):
  AA-off alpha 0.9995 (0.998 at 160x120); alpha > 0.5 of AA '8' 0.996 (0.991), '5' 0.999
  (0.994), 'FXAA' 0.997 (0.995). The default adds an AA-off render per frame (~10 ms).
* mp4v silently drops an odd last column or row, so odd sizes are refused for mp4.
"""

import logging
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import cv2
import numpy as np

from ..core.errors import InputFileError, ParameterError, SkeletonMismatchError, SportregError
from ..core.imaging.raster import NEAR_M
from ..core.status import VideoStatus
from ..core.body.skeleton import forward_kinematics
from .adapter import armature_from_skeleton, body_objects, camera_to_blender, set_scene_fps, write_postures

log = logging.getLogger(__name__)

_SHM_DIR = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
_AA_CHOICES = ("OFF", "FXAA", "5", "8", "11", "16", "32")

# Clothes by part-name fragment (first match wins), for CMU-named bodies: skin, shirt, trousers, shoes.
SKIN_RGB_U8 = (224, 172, 138)
CMU_CLOTHING_RGB_U8 = (
    ("Head", SKIN_RGB_U8), ("Neck", SKIN_RGB_U8), ("Hand", SKIN_RGB_U8), ("Finger", SKIN_RGB_U8),
    ("Thumb", SKIN_RGB_U8), ("Foot", (40, 36, 34)), ("Toe", (40, 36, 34)), ("Leg", (52, 62, 96)),
    ("Hip", (52, 62, 96)), ("Arm", (200, 60, 50)), ("Shoulder", (200, 60, 50)), ("Spine", (200, 60, 50)),
    ("Back", (200, 60, 50)),
)


@dataclass(frozen=True)
class VideoParams:
    """How the performer's video looks. Colours are sRGB bytes (r, g, b)."""

    fps: float = 30.0  # video frame rate, frames per second
    lighting: str = "STUDIO"  # Workbench light: 'STUDIO' (shaded) or 'FLAT' (unlit colour)
    render_aa: str = "8"  # Workbench anti-aliasing samples of the colour image, one of _AA_CHOICES
    silhouette_source: str = "exact"  # 'exact': a second AA-off render; 'alpha': alpha > 0.5 of the colour one
    body_rgb_u8: tuple = (150, 150, 150)  # colour of parts no `part_rgb_u8` entry matches
    part_rgb_u8: tuple = CMU_CLOTHING_RGB_U8  # ((part-name fragment, (r, g, b)), ...), first match wins
    background_rgb_u8: tuple = (190, 196, 200)  # plain background when no plate is given
    noise_sd_u8: float = 2.0  # Gaussian sensor noise added to the video, standard deviation in 8-bit levels
    specular: bool = True  # studio light specular highlights
    shadows: bool = False  # Workbench self-shadows (about 3x slower)
    cavity: bool = False  # Workbench cavity shading (ambient-occlusion look)
    view_transform: str = "Standard"  # colour management; 'Standard' keeps the sRGB colours as given
    fourcc: str = "mp4v"  # cv2.VideoWriter codec (the pip OpenCV has no H.264 encoder)

    def __post_init__(self):
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ParameterError(f"`fps` must be positive, got {self.fps}.")
        if self.lighting not in ("STUDIO", "FLAT"):
            raise ParameterError(f"`lighting` must be 'STUDIO' or 'FLAT', got {self.lighting!r}.")
        if self.render_aa not in _AA_CHOICES:
            raise ParameterError(f"`render_aa` must be one of {_AA_CHOICES}, got {self.render_aa!r}.")
        if self.silhouette_source not in ("exact", "alpha"):
            raise ParameterError(f"`silhouette_source` must be 'exact' or 'alpha', got {self.silhouette_source!r}.")
        for name in ("body_rgb_u8", "background_rgb_u8"):
            _check_rgb(getattr(self, name), name)
        for entry in self.part_rgb_u8:
            if len(entry) != 2 or not isinstance(entry[0], str):
                raise ParameterError(f"`part_rgb_u8` entries must be (name fragment, (r, g, b)), got {entry!r}.")
            _check_rgb(entry[1], "part_rgb_u8")
        if not self.noise_sd_u8 >= 0:
            raise ParameterError(f"`noise_sd_u8` must be >= 0, got {self.noise_sd_u8}.")
        if len(self.fourcc) != 4:
            raise ParameterError(f"`fourcc` must be 4 characters, got {self.fourcc!r}.")


def _check_rgb(rgb, name):
    v = np.asarray(rgb, dtype=float)
    if v.shape != (3,) or np.any(v < 0) or np.any(v > 255):
        raise ParameterError(f"`{name}` must be three sRGB bytes 0..255, got {rgb!r}.")


@dataclass(kw_only=True)
class VideoResult:
    status: VideoStatus
    message: str
    silhouettes: np.ndarray  # (N, H, W) bool, the true silhouettes
    frames_bgr: np.ndarray | None = None  # (N, H, W, 3) uint8 as encoded, when keep_frames=True
    outputs: dict = field(default_factory=dict)  # "mp4", "png_dir", "silhouettes" -> path
    figures: dict = field(default_factory=dict)  # frame count, size, fps, render ms per frame
    history: list = field(default_factory=list)  # per frame: {"frame", "seconds"}

    def __post_init__(self):
        self.status = VideoStatus(self.status)  # also checks it


def part_colours_rgb_u8(part_names, params):
    """(P, 3) sRGB bytes of each part: the first `part_rgb_u8` fragment in its name, else `body_rgb_u8`."""
    out = []
    for name in part_names:
        rgb = next((c for frag, c in params.part_rgb_u8 if frag in name), params.body_rgb_u8)
        out.append(rgb)
    return np.array(out, dtype=np.uint8).reshape(-1, 3)


def _srgb_to_linear(rgb_u8):
    c = np.asarray(rgb_u8, dtype=float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _output_path(path, name, is_dir):
    """Create the directory that ``path`` needs; a failure names the parameter and the path."""
    if path is None:
        return None
    path = Path(path)
    folder = path if is_dir else path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ParameterError(f"`{name}` {path}: cannot create the directory {folder} ({e.strerror}).") from None
    if not os.access(folder, os.W_OK):
        raise ParameterError(f"`{name}` {path}: the directory {folder} is not writable.")
    if not is_dir and path.is_dir():
        raise ParameterError(f"`{name}` {path} is a directory, not a file name.")
    return path


def _background_plate(background, camera, n_frames):
    """(H, W, 3) or (N, H, W, 3) float32 BGR plate, resized to the camera; None for a plain colour."""
    if background is None:
        return None
    if isinstance(background, (str, Path)):
        img = cv2.imread(str(background), cv2.IMREAD_COLOR)
        if img is None:
            raise InputFileError(background, "cannot be read as an image (background plate).")
        background = img
    plate = np.asarray(background)
    if plate.ndim == 2:
        plate = np.repeat(plate[..., None], 3, axis=-1)
    if plate.ndim not in (3, 4) or plate.shape[-1] != 3 or plate.dtype != np.uint8:
        raise ParameterError("`background` must be a path or uint8 BGR (H, W, 3) / (N, H, W, 3), got "
                             f"{plate.dtype} {plate.shape}.")
    if plate.ndim == 4 and len(plate) != n_frames:
        raise ParameterError(f"`background` has {len(plate)} frames but there are {n_frames} postures.")
    size = (camera.width_px, camera.height_px)
    frames = plate if plate.ndim == 4 else plate[None]
    if frames.shape[1:3] != (size[1], size[0]):
        log.info("background plate %dx%d resized to the camera's %dx%d", frames.shape[2], frames.shape[1], *size)
        frames = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in frames])
    frames = frames.astype(np.float32)
    return frames if plate.ndim == 4 else frames[0]


def _clip_range_m(skeleton, body, postures, camera):
    """Near/far clip distances that keep every posed vertex of every frame inside the view volume."""
    verts = body.posed_vertices(forward_kinematics(skeleton, postures))
    depth = camera.world_to_camera(verts.reshape(-1, 3))[:, 2]
    front = depth[depth > NEAR_M]
    if not len(front):
        return NEAR_M, 1.0
    return max(0.5 * float(front.min()), NEAR_M), 2.0 * float(front.max()) + 1e-3


class _PerformerScene:
    """A dedicated scene with the armature, its body meshes and the camera, made the window's scene
    while in use: renders of a scene that is not the window's show its first frame's pose (measured).
    Leaving the ``with`` block restores the window's scene and removes everything made here."""

    def __init__(self, skeleton, body, postures, camera, params):
        self._args = (skeleton, body, postures, camera, params)
        self.ids = []
        self.scene = None
        self._window = self._previous_scene = None

    def __enter__(self):
        self._window = bpy.context.window
        if self._window is None:
            raise SportregError("rendering a performer's video needs a Blender window context (the bpy module "
                                "and `blender -b` have one); none is current.")
        self._previous_scene = self._window.scene
        self.scene = bpy.data.scenes.new("sportreg_video")
        self.ids.append(self.scene)
        self._window.scene = self.scene
        try:
            self._build(*self._args)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc):
        if self._window is not None and self._previous_scene is not None:
            self._window.scene = self._previous_scene
        ids, self.ids = [i for i in self.ids if i is not None], []
        bpy.data.batch_remove(ids)

    def _build(self, skeleton, body, postures, camera, params):
        coll = self.scene.collection
        arm = armature_from_skeleton(skeleton, name="sportreg_video_performer", collection=coll)
        self.ids += [arm, arm.data]
        parts = body_objects(body, skeleton, arm, collection=coll, name_prefix="sportreg_video")
        self.ids += [o for ob in parts for o in (ob, ob.data)]
        self.ids.append(write_postures(arm, skeleton, postures, action_name="sportreg_video_action"))
        colours = part_colours_rgb_u8(body.part_names, params)
        materials = {}
        for ob, rgb in zip(parts, map(tuple, colours)):
            if rgb not in materials:
                mat = bpy.data.materials.new(f"sportreg_video_{rgb[0]}_{rgb[1]}_{rgb[2]}")
                mat.diffuse_color = (*_srgb_to_linear(rgb), 1.0)
                mat.roughness = 0.6
                mat.metallic = 0.0
                materials[rgb] = mat
                self.ids.append(mat)
            ob.data.materials.append(materials[rgb])
        cam_ob = bpy.data.objects.new("sportreg_video_camera", bpy.data.cameras.new("sportreg_video_camera"))
        self.ids += [cam_ob, cam_ob.data]
        coll.objects.link(cam_ob)
        self.scene.camera = cam_ob
        camera_to_blender(camera, cam_ob, self.scene)
        cam_ob.data.clip_start, cam_ob.data.clip_end = _clip_range_m(skeleton, body, postures, camera)
        self._configure(params)
        self.frame_start = postures.start_frame

    def _configure(self, params):
        scene = self.scene
        r = scene.render
        r.engine = "BLENDER_WORKBENCH"
        r.film_transparent = True  # alpha = body coverage; the plate is composited in numpy
        r.filter_size = 0.0  # no reconstruction filter: AA-off alpha is pixel-centre coverage
        r.dither_intensity = 0.0
        r.use_compositing = False
        r.use_sequencer = False
        set_scene_fps(scene, params.fps)
        r.image_settings.file_format = "TIFF"
        r.image_settings.color_mode = "RGBA"
        r.image_settings.color_depth = "8"
        r.image_settings.tiff_codec = "NONE"
        sh = scene.display.shading
        sh.light = params.lighting
        sh.color_type = "MATERIAL"
        sh.show_backface_culling = True  # core.imaging.raster culls back faces
        sh.show_specular_highlight = params.specular
        sh.show_shadows = params.shadows
        sh.show_cavity = params.cavity
        sh.show_object_outline = False
        sh.show_xray = False
        sh.use_dof = False
        scene.display.render_aa = params.render_aa
        vs = scene.view_settings
        vs.view_transform = params.view_transform
        vs.look = "None"
        vs.exposure = 0.0
        vs.gamma = 1.0

    def render_rgba(self, frame, render_aa, tmp_path):
        """(H, W, 4) uint8 BGRA, colour premultiplied by alpha, of scene frame ``frame``."""
        scene = self.scene
        scene.frame_set(frame)
        scene.display.render_aa = render_aa
        bpy.ops.render.render(scene=scene.name)
        bpy.data.images["Render Result"].save_render(tmp_path, scene=scene)
        img = cv2.imread(tmp_path, cv2.IMREAD_UNCHANGED)
        if img is None or img.ndim != 3 or img.shape[2] != 4:
            raise SportregError(f"the Workbench render could not be read back from {tmp_path}.")
        return img


def _composite(bgra, plate, background_bgr, noise_sd_u8, rng):
    colour = bgra[..., :3].astype(np.float32)
    alpha = bgra[..., 3:4].astype(np.float32) / 255.0
    bg = background_bgr if plate is None else plate
    out = colour + (1.0 - alpha) * bg
    if noise_sd_u8 > 0:
        out += np.float32(noise_sd_u8) * rng.standard_normal(out.shape, dtype=np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def rendered_frames_bgr(skeleton, body, postures, camera, params=VideoParams(), rng=None):
    """Yield ``(k, BGR uint8 (H, W, 3))`` for each posture: ``body`` rendered by Workbench from ``camera``
    over ``params.background_rgb_u8`` (with ``params.noise_sd_u8``), in the same dedicated scene as
    :func:`render_performer_video`, removed when the generator finishes or is closed."""
    if camera.has_distortion:
        raise ParameterError("`camera` has lens distortion, which Blender cannot render; pass the undistorted camera.")
    background_bgr = np.array(params.background_rgb_u8[::-1], dtype=np.float32)
    rng = np.random.default_rng(rng)
    tmp = os.path.join(_SHM_DIR, f"sportreg_frames_{os.getpid()}_{id(background_bgr)}.tif")
    try:
        with _PerformerScene(skeleton, body, postures, camera, params) as ps:
            for k in range(postures.n_frames):
                bgra = ps.render_rgba(ps.frame_start + k, params.render_aa, tmp)
                yield k, _composite(bgra, None, background_bgr, params.noise_sd_u8, rng)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def render_performer_video(skeleton, body, postures, camera, out_path=None, params=VideoParams(), progress=None,
                           *, background=None, png_dir=None, silhouettes_path=None, keep_frames=False, rng=None):
    """Render ``postures`` of ``body`` as seen by ``camera`` (a distortion-free PinholeCamera), one
    video frame per posture, at ``params.fps`` and the camera's size.

    ``out_path``: the mp4 to write (None: no mp4). ``png_dir``: also write ``frame_00000.png``...
    there. ``silhouettes_path``: also save the silhouettes as ``.npz`` (key ``silhouettes``).
    ``background``: None (``params.background_rgb_u8``), an image path, or uint8 BGR (H, W, 3) or
    (N, H, W, 3) (resized to the camera if needed). ``progress(stage, i, n)`` is called per frame.
    The Blender data made for the render lives in a dedicated scene removed before returning.
    """
    if postures.n_joints != skeleton.n_joints:
        raise SkeletonMismatchError(
            f"`postures` have {postures.n_joints} joints but `skeleton` has {skeleton.n_joints}.")
    if body.n_parts and body.part_joint_indices.max() >= skeleton.n_joints:
        raise SkeletonMismatchError(f"body '{body.name}' uses joints that `skeleton` does not have.")
    if camera.has_distortion:
        raise ParameterError("`camera` has lens distortion, which Blender cannot render; pass the undistorted camera.")
    n_frames, w, h = postures.n_frames, camera.width_px, camera.height_px
    if n_frames == 0:
        raise ParameterError("`postures` has no frames: a video needs at least one.")
    if out_path is not None and (w % 2 or h % 2):
        # Measured: mp4v drops an odd last column/row without an error.
        raise ParameterError(f"`camera` is {w}x{h} px; the mp4 encoder needs an even width and height "
                             f"(write PNG frames with `png_dir` and `out_path`=None instead).")
    mp4 = _output_path(out_path, "out_path", is_dir=False)
    png_folder = _output_path(png_dir, "png_dir", is_dir=True)
    sil_path = _output_path(silhouettes_path, "silhouettes_path", is_dir=False)
    plate = _background_plate(background, camera, n_frames)
    background_bgr = np.array(params.background_rgb_u8[::-1], dtype=np.float32)
    rng = np.random.default_rng(rng)
    report = progress or (lambda stage, i, n: None)
    exact_pass = params.silhouette_source == "exact" and params.render_aa != "OFF"

    writer = None
    if mp4 is not None:
        writer = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*params.fourcc), float(params.fps), (w, h))
        if not writer.isOpened():
            raise ParameterError(f"`out_path` {mp4}: cv2.VideoWriter cannot write it with codec "
                                 f"`fourcc` {params.fourcc!r}.")
    result = VideoResult(status=VideoStatus.OK, message="", silhouettes=np.zeros((n_frames, h, w), dtype=bool))
    frames = np.empty((n_frames, h, w, 3), np.uint8) if keep_frames else None
    tmp = os.path.join(_SHM_DIR, f"sportreg_video_{os.getpid()}_{id(result)}.tif")
    t_start = time.perf_counter()
    try:
        with _PerformerScene(skeleton, body, postures, camera, params) as ps:
            for k in range(n_frames):
                report("render video", k, n_frames)
                t0 = time.perf_counter()
                frame = ps.frame_start + k
                bgra = ps.render_rgba(frame, params.render_aa, tmp)
                sil = ps.render_rgba(frame, "OFF", tmp)[..., 3] if exact_pass else bgra[..., 3]
                result.silhouettes[k] = sil > 127
                bgr = _composite(bgra, None if plate is None else (plate[k] if plate.ndim == 4 else plate),
                                 background_bgr, params.noise_sd_u8, rng)
                if writer is not None:
                    writer.write(bgr)
                if png_folder is not None and not cv2.imwrite(str(png_folder / f"frame_{k:05d}.png"), bgr):
                    raise SportregError(f"{png_folder / f'frame_{k:05d}.png'}: cv2 could not write the frame.")
                if frames is not None:
                    frames[k] = bgr
                result.history.append({"frame": frame, "seconds": round(time.perf_counter() - t0, 5)})
    finally:
        if writer is not None:
            writer.release()
        if os.path.exists(tmp):
            os.remove(tmp)
    report("render video", n_frames, n_frames)
    seconds = [e["seconds"] for e in result.history]
    result.frames_bgr = frames
    result.figures = {"n_frames": n_frames, "width_px": w, "height_px": h, "fps": float(params.fps),
                      "render_ms_per_frame_median": round(1e3 * float(np.median(seconds)), 2) if seconds else None,
                      "total_s": round(time.perf_counter() - t_start, 3)}
    if sil_path is not None:
        np.savez_compressed(sil_path, silhouettes=result.silhouettes, fps=float(params.fps),
                            start_frame=postures.start_frame)
        result.outputs["silhouettes"] = str(sil_path)
    if png_folder is not None:
        result.outputs["png_dir"] = str(png_folder)
    if mp4 is not None:
        result.outputs["mp4"] = str(mp4)
        problem = check_video(mp4, n_frames, w, h, params.fps)
        if problem:
            result.status, result.message = VideoStatus.FAILED, problem
            log.warning("%s", problem)
    if result.status == VideoStatus.OK:
        result.message = f"rendered {n_frames} frames at {w}x{h}"
    log.info("%s (%s)", result.message, result.figures)
    return result


def check_video(path, n_frames, width_px, height_px, fps):
    """'' when ``path`` opens in cv2 with the expected frame count, size and fps, else what differs."""
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return f"{path}: cv2.VideoCapture cannot open the written video."
        got = (int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
               int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        got_fps = cap.get(cv2.CAP_PROP_FPS)
    finally:
        cap.release()
    if got != (n_frames, width_px, height_px) or abs(got_fps - fps) > 1e-3 * fps:
        return (f"{path}: reads back as {got[0]} frames of {got[1]}x{got[2]} at {got_fps:g} fps, expected "
                f"{n_frames} of {width_px}x{height_px} at {fps:g}.")
    return ""
