"""``comparison.mp4``: the performer's video with the recovered skeleton (bones coloured by error) beside the
expert rendered from the same camera at C(t'), the phase, the three largest differences and the error strip.

The frames are composed by ``core.imaging.comparison``; the expert is the stage 2-4 body (the MPFB2 solver
body) rendered by Workbench through ``video.rendered_frames_bgr``, the same renderer as the synthetic videos.

Encoder: H.264 through the FFmpeg inside Blender (the bpy wheel and every official Blender build carry it
with libx264): the frames go to PNGs in a temporary folder beside the output, a temporary scene's sequencer
encodes them. The pip OpenCV has no H.264 encoder (only 'mp4v'); this way needs no other package, in the
batch and in the add-on alike. Should a Blender build lack it, the video is written with OpenCV's 'mp4v'
and the figures say so.
"""

import json
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import bpy
import cv2
import numpy as np

from ..core.body.asset import default_body_asset_path, make_body
from ..core.body.skeleton import forward_kinematics
from ..core.camera.pinhole import PinholeCamera
from ..core.camera.sources import undistort_frames
from ..core.errors import InputFileError, ParameterError, SportregError
from ..core.imaging.comparison import MAX_ERROR_DEG, ErrorStrip, compose_frame, current_phase, \
    draw_error_bones, largest_differences
from ..core.io.video import read_video
from .adapter import set_scene_fps
from .video import VideoParams, check_video, rendered_frames_bgr

log = logging.getLogger(__name__)

EXPERT_VIDEO = VideoParams(render_aa="5", noise_sd_u8=0.0, background_rgb_u8=(70, 74, 80))
QUALITIES = ("LOSSLESS", "PERC_LOSSLESS", "HIGH", "MEDIUM", "LOW", "VERYLOW", "LOWEST")


@dataclass(frozen=True)
class ComparisonVideoParams:
    """How comparison.mp4 looks and is encoded."""

    max_error_deg: float = MAX_ERROR_DEG  # bone colour scale: green at 0 deg, red at and above this
    strip_height_px: int | None = None  # height of the error strip; None: a quarter of the video's height
    quality: str = "HIGH"  # Blender's H.264 constant rate factor preset, one of QUALITIES

    def __post_init__(self):
        if not self.max_error_deg > 0:
            raise ParameterError(f"`max_error_deg` must be positive, got {self.max_error_deg}.")
        if self.strip_height_px is not None and self.strip_height_px < 16:
            raise ParameterError(f"`strip_height_px` must be >= 16, got {self.strip_height_px}.")
        if self.quality not in QUALITIES:
            raise ParameterError(f"`quality` must be one of {QUALITIES}, got {self.quality!r}.")


@dataclass
class ComparisonInputs:
    """Everything per video frame (n_video_frames), the video frames already undistorted for ``camera``."""

    skeleton: object
    body: object  # core.body.model.Body rendered for the expert (the stage 2-4 body)
    camera: object  # distortion-free PinholeCamera
    video_bgr: np.ndarray  # (N, H, W, 3) uint8
    performer: object  # PostureSequence, recovered posture per video frame
    matched_reference: object  # PostureSequence, T_t'(B_C(t')) per video frame
    correspondence: np.ndarray  # (N,) reference frame per video frame
    frame_error_deg: np.ndarray  # (N,) NaN where no result
    per_bone_error_deg: np.ndarray  # (N, J)
    fps: float
    phase_events: list | None = None  # report.json "phases" events (name, video_frame, ...)


def write_comparison_video(path, inputs, params=ComparisonVideoParams(), progress=None):
    """Write ``path`` (an .mp4); returns its figures (frames, size, fps, codec, bytes, timings_s)."""
    t0 = time.perf_counter()
    report = progress or (lambda stage, i, n: None)
    path = Path(path)
    cam, n = inputs.camera, inputs.performer.n_frames
    if n == 0:
        raise ParameterError("`performer` has no frames: a video needs at least one.")
    if path.suffix.lower() != ".mp4":
        raise ParameterError(f"`path` {path}: the comparison video is an .mp4 file.")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"`path` {path}: cannot create the folder {path.parent} ({exc.strerror}).") from None
    if inputs.video_bgr.shape[:3] != (n, cam.height_px, cam.width_px):
        raise ParameterError(f"`video_bgr` is {inputs.video_bgr.shape[:3]}, expected ({n}, {cam.height_px}, "
                             f"{cam.width_px}) for {n} performer frames and the camera's size.")
    if not (np.isfinite(inputs.fps) and inputs.fps > 0):
        raise ParameterError(f"`fps` must be positive, got {inputs.fps}.")
    fk = forward_kinematics(inputs.skeleton, inputs.performer)
    heads, _ = cam.project(fk.joint_xyz_m)
    tails, _ = cam.project(fk.tail_xyz_m)
    strip_h = params.strip_height_px or max(32, cam.height_px // 4)
    strip = ErrorStrip(inputs.frame_error_deg, 2 * cam.width_px, strip_h + strip_h % 2, inputs.phase_events)
    names = inputs.skeleton.joint_names
    tmp_dir = Path(tempfile.mkdtemp(prefix=".comparison_", dir=path.parent))
    experts = rendered_frames_bgr(inputs.skeleton, inputs.body, inputs.matched_reference, cam, EXPERT_VIDEO)
    try:
        for k, expert in experts:
            report("comparison video", k, n)
            left = draw_error_bones(inputs.video_bgr[k], heads[k], tails[k], inputs.per_bone_error_deg[k],
                                    params.max_error_deg)
            err = inputs.frame_error_deg[k]
            frame = compose_frame(
                left, expert, strip.at(k), current_phase(inputs.phase_events, k),
                largest_differences(inputs.per_bone_error_deg[k], names),
                f"performer, frame {k}: " + (f"{err:.1f} deg" if np.isfinite(err) else "not scored"),
                f"expert, reference frame {int(inputs.correspondence[k])}", params.max_error_deg)
            if not cv2.imwrite(str(tmp_dir / f"f_{k:05d}.png"), frame, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                raise SportregError(f"{tmp_dir}: cv2 could not write comparison frame {k}.")
        size = frame.shape[1], frame.shape[0]
        report("comparison video: encoding", n, n)
        codec = _encode(tmp_dir, n, path, inputs.fps, size, params.quality)
    finally:
        experts.close()  # on an error too: the render scene goes, the window's scene comes back
        shutil.rmtree(tmp_dir, ignore_errors=True)
    problem = check_video(path, n, size[0], size[1], inputs.fps)
    if problem:
        raise SportregError(problem)
    return {"n_frames": n, "width_px": size[0], "height_px": size[1], "fps": float(inputs.fps), "codec": codec,
            "bytes": path.stat().st_size, "timings_s": {"total": round(time.perf_counter() - t0, 3)}}


def h264_available():
    """True when this Blender's FFmpeg can write H.264."""
    codecs = bpy.types.FFmpegSettings.bl_rna.properties["codec"].enum_items.keys()
    return bool(bpy.app.ffmpeg.supported) and "H264" in codecs


def _encode(frames_dir, n, path, fps, size, quality):
    """The PNGs ``f_00000.png``... of ``frames_dir`` as ``path``; returns the codec used ('h264' or 'mp4v')."""
    if not h264_available():
        log.warning("this Blender has no H.264 encoder: %s is written with OpenCV's 'mp4v'", path)
        tmp = frames_dir / "out.mp4"
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), size)
        for k in range(n):
            writer.write(cv2.imread(str(frames_dir / f"f_{k:05d}.png")))
        writer.release()
        tmp.replace(path)
        return "mp4v"
    window = bpy.context.window
    if window is None:
        raise SportregError("encoding comparison.mp4 needs a Blender window context (the bpy module and "
                            "`blender -b` have one); none is current.")
    scene = bpy.data.scenes.new("sportreg_encode")
    previous = window.scene
    try:
        window.scene = scene  # the render operator renders the window's scene
        r = scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = size[0], size[1], 100
        set_scene_fps(scene, fps)
        r.use_sequencer, r.dither_intensity = True, 0.0
        scene.view_settings.view_transform, scene.view_settings.look = "Standard", "None"  # bytes pass unchanged
        editor = scene.sequence_editor_create()
        strips = editor.strips if hasattr(editor, "strips") else editor.sequences  # "sequences" before Blender 4.4
        strip = strips.new_image("frames", str(frames_dir / "f_00000.png"), 1, 1)
        for k in range(1, n):
            strip.elements.append(f"f_{k:05d}.png")
        scene.frame_start, scene.frame_end = 1, n
        if hasattr(r.image_settings, "media_type"):  # Blender 5.0: a video is a media type of its own
            r.image_settings.media_type = "VIDEO"
        r.image_settings.file_format = "FFMPEG"
        r.ffmpeg.format, r.ffmpeg.codec, r.ffmpeg.constant_rate_factor = "MPEG4", "H264", quality
        r.ffmpeg.audio_codec = "NONE"
        r.filepath = str(frames_dir / "out_")
        bpy.ops.render.render(animation=True, scene=scene.name)
    finally:
        window.scene = previous
        bpy.data.scenes.remove(scene)
    written = sorted(frames_dir.glob("out_*.mp4"))
    if len(written) != 1:
        raise SportregError(f"{path}: Blender's encoder wrote {len(written)} files, expected one mp4.")
    written[0].replace(path)  # same folder: atomic
    return "h264"


def inputs_from_results(folder):
    """ComparisonInputs of a finished run's output folder (reference/alignment/registration.npz, report.json
    and the video it names)."""
    from .ui_results import LoadedResults  # the same reading of the .npz files as the Inspect panel
    folder = Path(folder)
    res = LoadedResults(folder)
    try:
        report = json.loads((folder / "report.json").read_text())
    except (OSError, ValueError) as exc:
        raise InputFileError(folder / "report.json", f"cannot be read ({exc}).") from None
    ref = np.load(folder / "reference.npz")
    w, h = (int(v) for v in ref["camera_size_px"])
    camera = PinholeCamera.from_opencv(ref["camera_K"], ref["camera_R"], ref["camera_t_m"], w, h)
    n = res.n_video_frames
    video_entry = (report.get("inputs") or {}).get("video")
    if not video_entry:
        raise InputFileError(folder / "report.json", "names no video: the comparison video shows the performer's "
                                                     "video (run with one).")
    frames, _ = read_video(video_entry["path"], max_frames=n)
    if len(frames) < n:
        raise InputFileError(video_entry["path"], f"has {len(frames)} frames, the results in {folder} {n}.")
    distortion = (report.get("camera") or {}).get("distortion") or ()
    if (report.get("camera") or {}).get("undistorted") and distortion:
        filmed = PinholeCamera.from_opencv(ref["camera_K"], ref["camera_R"], ref["camera_t_m"], w, h, distortion)
        frames, _ = undistort_frames(frames, filmed)
    body_entry = report.get("body_model") or {}
    kind = body_entry.get("name", "mpfb2_solver")
    body = make_body(res.skeleton, kind, default_body_asset_path() if kind == "mpfb2_solver" else None)
    fps = (report.get("video") or {}).get("fps") or res.reference.fps
    return ComparisonInputs(res.skeleton, body, camera, frames[:n], res.performer, res.matched_reference,
                            res.correspondence, res.frame_error_deg, res.per_bone_error_deg, float(fps),
                            (report.get("phases") or {}).get("events"))
