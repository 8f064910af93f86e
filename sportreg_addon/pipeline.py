"""The one pipeline behind both the add-on operators and the headless batch.

Stages: reference import; the camera (stage 1: a .qca / .json / .toml file or a camera in a .blend;
without one, estimated from the video's size, or a default framing of the reference when there is no
video); forward kinematics and the joint-limit check; the performer's body regions S' (the user's masks,
or the video segmented by ``core.segmentation``); stage 2, the temporal correspondence C and rigid
transform T (``core.alignment``), then stages 3-4, posture candidates per video frame and the refinement
DP (``core.registration``). Then what the user gets back: ``report.json``, arrays and CSV tables
(``result_files``), PNG plots (``figures``), ``result.blend``, ``comparison.fbx`` / ``comparison.glb`` (``outputs``).

* Progress: ``progress(stage, i, n)``, called with ``eta_s=`` (seconds left in the stage, or None)
  when the callback accepts that keyword.
* Camera distortion: the video's frames, and the user's masks (taken to be masks of the video as filmed),
  are undistorted first; every stage then uses the camera without distortion.
* Segmentation: ``multiple_people`` is a warning (the largest person is used), ``no_person`` and
  ``moving_camera`` fail naming the video. The masks go to ``masks.npz``, a look at them to
  ``segmentation_overlay.png``.
* Cache: the segmentation, stage 2's result and stage 3's candidates (one entry per video frame) are kept in
  ``<output>/cache`` under keys of their inputs and parameters (``core.stage_cache``): a rerun reuses them,
  a changed stage-3 parameter keeps stage 2, an interrupted run resumes at the next unfinished frame.
  Stage 4 (about a second) is recomputed every run.
* Every file is written atomically; a failure leaves the finished stages' outputs and a ``report.json``
  with status "failed" and a message naming the input at fault.
* Frames whose mask is (nearly) empty are skipped by stages 2-4; the report lists them, their C is
  interpolated, their posture held from the nearest registered frame, their errors left empty.
* Body model H of stages 2-4: ``job.body_model`` (``core.body_asset.make_body``), by default the MPFB2 solver
  body (3,500 triangles) fitted to the reference skeleton from the asset shipped in ``core/assets``; built once
  per run, listed under "body_model" in the report. A skeleton the MPFB2 body cannot be bound to (CMU joints
  missing) falls back to the mannequin with a warning. ``result.blend`` shows the mannequin.
"""

import hashlib
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core.alignment import AlignmentParams, AlignmentResult, align_time
from ..core.body_asset import BODY_KINDS, default_body_asset_path, make_body
from ..core.body_model import mannequin
from ..core.camera import look_at_camera
from ..core.camera_io import CameraEstimateParams, CameraInfo, camera_info, undistort_frames
from ..core.candidates import CandidateSet
from ..core.errors import InputFileError, ParameterError, SkeletonMismatchError, SportregError
from ..core.joint_limits import cmu_default_limits
from ..core.performer_case import load_truth
from ..core.posture_error import posture_error_deg
from ..core.registration import RegistrationParams, register
from ..core.segmentation import SegmentationError, SegmentationParams, SegmentationResult, segment_video
from ..core.report import per_bone_summary
from ..core.skeleton import PostureSequence, forward_kinematics
from ..core.stage_cache import StageCache, stage_key
from ..core.video_io import read_clean_plate, read_masks, read_video
from .adapter import camera_from_blend, load_reference
from .figures import alignment_overlay, plots, segmentation_overlay, write_reference
from .outputs import ResultScene, build_result_scene, export_comparison, save_blend
from .progress import StageProgress
from .result_files import (input_entry, write_alignment, write_error_tables, write_masks, write_registration,
                           write_report)

log = logging.getLogger(__name__)

# Below this stage 2's motion contrast (core.alignment.motion_contrast) is a poor match: real pairs of one motion
# gave 0.17-0.62, a swing against the golfer standing at address 0.03, bending down 0.09 (bench_real_pairs).
MIN_MOTION_CONTRAST = 0.12
MIN_FRAMES_MATCH_CHECK = 10  # a clip of a few frames shows too little motion to judge the match by
MIN_REFERENCE_TRAVEL_M = 0.02  # a reference whose joints all stay within this of their first-frame place is static

@dataclass(frozen=True)
class DefaultCameraParams:
    """Framing used when no camera is given: in front of the reference (its -Y side), looking at it."""

    distance_m: float = 5.0
    height_m: float = 1.2
    fov_x_deg: float = 45.0
    width_px: int = 320
    height_px: int = 240

    def __post_init__(self):
        if not self.distance_m > 0:
            raise ParameterError(f"`distance_m` must be positive, got {self.distance_m}.")
        if not 1.0 < self.fov_x_deg < 170.0:
            raise ParameterError(f"`fov_x_deg` must be in (1, 170) degrees, got {self.fov_x_deg}.")
        if self.width_px < 8 or self.height_px < 8:
            raise ParameterError(f"image size must be at least 8x8 px, got {self.width_px}x{self.height_px}.")


@dataclass(frozen=True)
class RegistrationJob:
    reference_path: str
    output_dir: str
    masks_path: str | None = None  # the performer's body regions S' (.npz or a folder of PNGs); None: segment
    camera_path: str | None = None  # .qca(.txt) / .json / .toml camera file or a .blend; None: estimated
    video_path: str | None = None  # the performer's video (a file, or a folder of images)
    truth_dir: str | None = None  # a performer case folder: compare the results with its truth
    bvh_scale_m_per_unit: float | None = None
    camera: DefaultCameraParams = field(default_factory=DefaultCameraParams)  # no camera and no video
    camera_estimate: CameraEstimateParams = field(default_factory=CameraEstimateParams)  # no camera, a video
    camera_crop_tolerance_px: int = 0  # a video this much smaller than the calibration is taken as cropped
    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    clean_plate_path: str | None = None  # an image (or a video) of the scene without people, for segmentation
    alignment: AlignmentParams = field(default_factory=AlignmentParams)
    registration: RegistrationParams = field(default_factory=RegistrationParams)
    last_stage: int = 4  # 1: reference and camera only; 2: stop after the temporal correspondence; 4: all
    max_video_frames: int | None = None  # use only the first N frames of the masks (a quick preview)
    save_blend: bool = True
    camera_id: str | None = None  # which camera of a multi-camera file (.qca serial, JSON/TOML key or name,
    # the camera object's name in a .blend)
    reference_armature: str | None = None  # armature name in a .blend reference (default: the animated one)
    use_cache: bool = True  # reuse finished stages from <output_dir>/cache
    export_comparison: bool = True  # comparison.fbx and comparison.glb (needs stages 3-4)
    min_mask_area_px: int = 20  # frames whose mask has fewer body pixels are skipped (empty segmentation)
    plot_frames: int = 5  # video frames shown in registration_frames.png
    body_model: str = "mpfb2_solver"  # body H of stages 2-4: "mpfb2_solver" (MPFB2, 3,500 triangles) or "mannequin"
    dask_scheduler: str | None = None  # stage-3 frames as Dask tasks: "local" or an address (core.executors)

    def __post_init__(self):
        if self.body_model not in BODY_KINDS:
            raise ParameterError(f"`body_model` must be one of {', '.join(BODY_KINDS)}, got {self.body_model!r}.")
        if self.last_stage not in (1, 2, 4):
            raise ParameterError(f"`last_stage` must be 1, 2 or 4, got {self.last_stage}.")
        if self.max_video_frames is not None and self.max_video_frames < 1:
            raise ParameterError(f"`max_video_frames` must be >= 1, got {self.max_video_frames}.")
        if self.min_mask_area_px < 0:
            raise ParameterError(f"`min_mask_area_px` must be >= 0, got {self.min_mask_area_px}.")
        if self.camera_crop_tolerance_px < 0:
            raise ParameterError(f"`camera_crop_tolerance_px` must be >= 0, got {self.camera_crop_tolerance_px}.")


@dataclass
class JobResult:
    status: str  # "ok", "failed" or "interrupted"
    message: str
    outputs: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    history: list = field(default_factory=list)


def _default_camera(joint_xyz_m, params):
    centre = np.nanmean(joint_xyz_m.reshape(-1, 3), axis=0)
    target = np.array([centre[0], centre[1], params.height_m * 0.8])
    eye = np.array([centre[0], centre[1] - params.distance_m, params.height_m])
    return look_at_camera(eye, target, fov_x_deg=params.fov_x_deg, width_px=params.width_px,
                          height_px=params.height_px)


def _load_camera(job, video, fk):
    """(CameraInfo, message): the camera file's (.blend through the adapter), else one estimated for the
    video's size, else the default framing of the reference."""
    size = None if video is None else (video[0].shape[2], video[0].shape[1])
    if job.camera_path and Path(job.camera_path).suffix.lower() == ".blend":
        cam = camera_from_blend(job.camera_path, job.camera_id)
        if size is not None and (cam.width_px, cam.height_px) != size:
            raise InputFileError(job.camera_path, f"the camera is {cam.width_px}x{cam.height_px} px (its scene's "
                                                  f"resolution) but the video is {size[0]}x{size[1]} px.")
        return CameraInfo(cam, False, str(job.camera_path), f"camera read from {job.camera_path}.")
    if job.camera_path:
        return camera_info(job.camera_path, job.camera_id, size, crop_tolerance_px=job.camera_crop_tolerance_px)
    if size is not None:
        return camera_info(None, image_size_px=size, estimate=job.camera_estimate)
    cam = _default_camera(fk.joint_xyz_m, job.camera)
    return CameraInfo(cam, True, "default framing of the reference",
                      f"no camera and no video: a camera {job.camera.distance_m:g} m in front of the reference, "
                      f"horizontal field of view {job.camera.fov_x_deg:g} deg.")


class _Run:
    def __init__(self, job, progress):
        self.job = job
        self.out = Path(job.output_dir)
        self.result = JobResult("ok", "")
        self.progress = StageProgress(progress)
        self.cache = StageCache(self.out, job.use_cache)
        self.stage = "start"
        self.report = {"inputs": {}, "cache": {}, "video": {}, "frames": {}, "warnings": []}
        self.t_start = time.perf_counter()

    def begin(self, stage, i=0, n=1):
        self.stage = stage
        self.progress(stage, i, n)

    def timed(self, name, fn, *args, **kwargs):
        t0 = time.perf_counter()
        value = fn(*args, **kwargs)
        self.result.history.append({"stage": name, "seconds": round(time.perf_counter() - t0, 4)})
        return value

    def wrote(self, key, path):
        self.result.outputs[key] = str(path)

    def warn(self, message):
        """A warning the run goes on after; listed under "warnings" in the report."""
        log.warning("%s", message)
        self.report["warnings"].append(message)


def run_job(job, progress=None):
    """Run the stages; writes into ``job.output_dir``. SportregErrors come back as a result with status
    "failed" and their message (everything written before stays on disk, finished stages stay cached).
    Ctrl-C writes the report with status "interrupted" and re-raises."""
    run = _Run(job, progress)
    try:
        run.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        run.result.status = "failed"
        run.result.message = f"{run.out}: the output folder cannot be created ({exc.strerror or exc})."
        log.error("%s", run.result.message)
        return run.result
    try:
        _run_stages(run)
    except SportregError as exc:
        run.result.status = "failed"
        run.result.message = str(exc)
        log.error("%s", exc)
    except KeyboardInterrupt:
        run.result.status = "interrupted"
        run.result.message = (f"interrupted during {run.stage}; finished stages are kept in {run.cache.root}: "
                              "run the same job again to resume.")
        write_report(run)
        raise
    write_report(run)
    return run.result


def _run_stages(run):
    job, result = run.job, run.result
    if job.masks_path and not job.camera_path and not job.video_path:
        raise ParameterError("`camera_path` is needed with `masks_path` and no `video_path`: stage 2 compares "
                             "renders with the masks through the video's camera (estimated from the video's "
                             "size when only the video is given).")
    run.begin("import reference")
    if not Path(job.reference_path).is_file():
        raise InputFileError(job.reference_path, "reference file not found.")
    run.report["inputs"]["reference"] = input_entry(job.reference_path)
    ref = run.timed("import reference", load_reference, job.reference_path, job.bvh_scale_m_per_unit,
                    job.reference_armature)
    if ref.postures.n_frames < 2:
        raise InputFileError(job.reference_path, f"the reference has {ref.postures.n_frames} frame; a motion "
                                                 "needs at least 2.")
    fk = forward_kinematics(ref.skeleton, ref.postures)
    travel_m = float(np.linalg.norm(fk.joint_xyz_m - fk.joint_xyz_m[:1], axis=-1).max())
    if travel_m < MIN_REFERENCE_TRAVEL_M:
        raise InputFileError(job.reference_path, f"the reference does not move: no joint gets farther than "
                                                 f"{travel_m * 1000:.1f} mm from where it is in the first frame "
                                                 "(its animation is missing or static).")
    cmu = "LeftUpLeg" in ref.skeleton.joint_names and "RightUpLeg" in ref.skeleton.joint_names
    limits = cmu_default_limits(ref.skeleton) if cmu else None
    violation = limits.violation_deg(ref.postures.local_rotations_wxyz) if limits is not None else None
    result.figures["reference"] = {
        "n_frames": ref.postures.n_frames, "n_joints": ref.skeleton.n_joints, "fps": ref.postures.fps,
        "scale_m_per_unit": ref.scale_m_per_unit,
        "joint_frames_within_limits_fraction": None if violation is None else float((violation <= 1e-6).mean()),
        "max_limit_violation_deg": None if violation is None else float(violation.max())}
    video = None
    if job.video_path:
        run.begin("read video")
        run.report["inputs"]["video"] = input_entry(job.video_path)
        video = run.timed("read video", read_video, job.video_path)
        run.report["video"] = {"n_frames_in_input": len(video[0]), "fps": video[1] if video[1] > 0 else None}
    run.begin("camera")
    if job.camera_path:
        run.report["inputs"]["camera"] = input_entry(job.camera_path, camera_id=job.camera_id)
    info = _load_camera(job, video, fk)
    camera = info.camera
    run.report["camera"] = {"source": info.source, "estimated": info.estimated, "message": info.message,
                            "distortion": list(camera.distortion), "undistorted": bool(camera.has_distortion)}
    run.report["camera_estimated"] = info.estimated
    if info.estimated and (job.masks_path or job.video_path):
        run.warn(info.message)
    if camera.has_distortion:
        run.begin("undistort")
        if video is not None:
            frames, camera = run.timed("undistort", undistort_frames, video[0], camera)
            video = (frames, video[1])
        else:
            _, camera = undistort_frames(np.zeros((1, camera.height_px, camera.width_px), np.uint8), camera)
        run.report["camera"]["message"] += (" The frames (and given masks) are undistorted; overlays show "
                                            "undistorted frames, result.blend the video as filmed.")
    run.begin("reference outputs")
    write_reference(run, ref, fk, camera)
    if job.last_stage < 2 or not (job.masks_path or job.video_path):
        if job.save_blend:
            _outputs(run, ref, camera, video, None)
        result.message = (f"{ref.postures.n_frames} reference frames x {ref.skeleton.n_joints} joints from "
                          f"{Path(job.reference_path).name}")
        run.begin("done", 1, 1)
        return
    if not cmu:
        raise ParameterError(f"{job.reference_path}: stage 2 needs a CMU-named skeleton (LeftUpLeg/RightUpLeg) "
                             "for its body model.")
    run.body = _solver_body(run, ref)
    masks, valid = _read_masks(run, camera, video, ref, info)
    stage2 = _stage2(run, ref, camera, masks, valid, video)
    reg = None
    if job.last_stage >= 4:
        reg = _stages34(run, ref, camera, masks, valid, stage2)
    _outputs(run, ref, camera, video, (masks, valid, stage2, reg))
    n_skip = int((~valid).sum())
    result.message = (f"{ref.postures.n_frames} reference frames x {ref.skeleton.n_joints} joints from "
                      f"{Path(job.reference_path).name}; stages 2{'-4' if reg else ''} on {len(masks)} video frames"
                      + (f" ({n_skip} with an empty mask skipped)" if n_skip else ""))
    run.begin("done", 1, 1)


def _segment(run, video, camera, info):
    """The performer's masks of the whole video (cached), or SegmentationError naming the video."""
    job = run.job
    run.begin("segmentation", 0, len(video[0]))
    plate = None
    if job.clean_plate_path:
        run.report["inputs"]["clean_plate"] = input_entry(job.clean_plate_path)
        plate = read_clean_plate(job.clean_plate_path)
        if plate.shape != video[0].shape[1:]:
            raise InputFileError(job.clean_plate_path, f"the clean plate is {plate.shape[1]}x{plate.shape[0]} px "
                                                       f"but the video ({job.video_path}) is "
                                                       f"{video[0].shape[2]}x{video[0].shape[1]}.")
        if info.camera.has_distortion:
            plate, _ = undistort_frames(plate, info.camera)
    key = stage_key("segmentation", run.report["inputs"]["video"]["sha256"],
                    run.report["inputs"].get("clean_plate", {}).get("sha256"),
                    info.camera.to_dict() if info.camera.has_distortion else None, job.segmentation)
    res = run.cache.load("segmentation", key, [SegmentationResult])
    if res is not None:
        run.report["cache"]["segmentation"] = "reused"
        run.result.history.append({"stage": "segmentation", "seconds": 0.0, "cached": True})
    else:
        res = run.timed("segmentation", segment_video, video[0], job.segmentation, plate,
                        lambda i, n: run.progress("segmentation", i, n))
        run.cache.save("segmentation", key, res)
        run.report["cache"]["segmentation"] = "computed"
    flagged = {}
    for f, flags in enumerate(res.frame_flags):
        for fl in flags:
            flagged.setdefault(fl, []).append(f)
    shifts = res.frame_camera_shift_px if res.frame_camera_shift_px is not None else np.zeros(0)
    n_checked = int(np.isfinite(shifts).sum()) - (0 if plate is not None or not len(shifts) else 1)  # not frame 0
    run.report["segmentation"] = {
        "source": res.source, "status": res.status, "message": res.message, "n_person_tracks": res.n_person_tracks,
        "frames_flagged": flagged, "camera_checked_frames": max(n_checked, 0),
        "clean_plate": job.clean_plate_path, "timings_s": res.timings_s, "person_tracks": res.history}
    if res.status in ("no_person", "moving_camera"):
        raise SegmentationError(f"{job.video_path}: segmentation failed ({res.status}): {res.message}")
    if res.status == "multiple_people":
        run.warn(f"{job.video_path}: {res.message}")
    write_masks(run, res.masks)
    segmentation_overlay(run, video[0], res)
    return res.masks


def _read_masks(run, camera, video, ref, info):
    job = run.job
    if job.masks_path:
        run.begin("read masks")
        run.report["inputs"]["masks"] = input_entry(job.masks_path)
        masks = read_masks(job.masks_path)
        if info.camera.has_distortion and masks.shape[1:] == (info.camera.height_px, info.camera.width_px):
            und, _ = undistort_frames(masks.astype(np.uint8) * 255, info.camera)
            masks = und > 127
        run.report["segmentation"] = {"source": "user_masks", "status": "ok",
                                      "message": f"{len(masks)} masks read from {job.masks_path}."}
    else:
        masks = _segment(run, video, camera, info)
    mask_file = job.masks_path or job.video_path
    n_all = len(masks)
    if video is not None and len(video[0]) != n_all:
        raise InputFileError(mask_file, f"{n_all} masks but the video ({job.video_path}) has {len(video[0])} "
                                             "frames: give one mask per video frame.")
    if video is not None and video[0].shape[1:3] != masks.shape[1:]:
        raise InputFileError(job.video_path, f"frames are {video[0].shape[2]}x{video[0].shape[1]} px but the masks "
                                             f"({mask_file}) are {masks.shape[2]}x{masks.shape[1]}.")
    if job.max_video_frames is not None and job.max_video_frames < n_all:
        masks = masks[:job.max_video_frames]
    if masks.shape[1:] != (camera.height_px, camera.width_px):
        raise ParameterError(f"{mask_file}: masks are {masks.shape[2]}x{masks.shape[1]} px but the camera "
                             f"({job.camera_path}) is {camera.width_px}x{camera.height_px}.")
    area = masks.reshape(len(masks), -1).sum(axis=1)
    valid = area >= max(job.min_mask_area_px, 1)
    if not valid.any():
        raise InputFileError(mask_file, f"no mask holds a body region (all {len(masks)} frames have fewer than "
                                             f"{max(job.min_mask_area_px, 1)} pixels).")
    if valid.sum() < 2:
        raise InputFileError(mask_file, f"{int(valid.sum())} of {len(masks)} video frames hold a body region: "
                                        "registration needs a video of at least 2 frames.")
    if len(masks) - valid.sum() > 0:
        log.warning("%s: %d frames with an empty mask are skipped: %s", mask_file, int((~valid).sum()),
                    np.nonzero(~valid)[0].tolist())
    video_fps = video[1] if video is not None and video[1] > 0 else None
    ref_fps = ref.postures.fps
    note = None
    if video_fps is None:
        note = ("video frame rate unknown (no video, or an image sequence): the result timeline uses the "
                "reference's rate.")
    elif abs(video_fps - ref_fps) > 1e-3 * ref_fps:
        note = (f"the video runs at {video_fps:.3f} fps and the reference at {ref_fps:.3f} fps: C maps video frames "
                "to reference frames whatever the rates; the result timeline runs at the video's rate.")
    run.report["video"] = {"n_frames_in_input": n_all, "n_frames_used": len(masks), "fps": video_fps,
                           "reference_fps": ref_fps, "fps_note": note,
                           "empty_mask_frames": np.nonzero(~valid)[0].tolist(),
                           "mask_area_px": area.tolist()}
    return masks, valid


def _stage2(run, ref, camera, masks, valid, video):
    job = run.job
    body = run.body
    params = job.alignment
    masks_digest = stage_key("masks", masks.shape, _array_digest(np.packbits(masks)))
    run.masks_key = masks_digest
    run.ref_key = stage_key("reference", run.report["inputs"]["reference"]["sha256"], job.bvh_scale_m_per_unit,
                            job.reference_armature)
    run.camera_key = stage_key("camera", camera.to_dict())
    key = stage_key("stage2", run.ref_key, run.camera_key, masks_digest, valid, params, run.body_key)
    run.stage2_key = key
    res = run.cache.load("stage2", key, [AlignmentResult])
    run.begin("stage 2: temporal correspondence", 0, len(params.yaw_offsets_deg))
    if res is not None:
        run.report["cache"]["stage2"] = "reused"
        run.result.history.append({"stage": "stage 2", "seconds": 0.0, "cached": True})
    else:
        res = run.timed("stage 2", align_time, ref.skeleton, body, ref.postures, masks[valid], camera, params,
                        lambda stage, i, n: run.progress("stage 2: temporal correspondence", i, n))
        run.cache.save("stage2", key, res)
        run.report["cache"]["stage2"] = "computed"
    run.begin("stage 2 outputs")
    full_c = _interp_frames(res.correspondence, valid)
    write_alignment(run, res, full_c, valid)
    fig = {"status": res.status, "mean_cost": res.mean_cost, "n_video_frames": int(len(masks)),
           "n_registered_frames": int(valid.sum()), "timings_s": res.timings_s,
           "median_yaw_deg": float(np.median(res.yaw_deg))}
    if job.truth_dir:
        truth, _ = load_truth(job.truth_dir)
        c_true = truth["correspondence"][:len(full_c)]
        if len(c_true) == len(full_c):
            err = np.abs(full_c - c_true)
            fig.update(mean_abs_correspondence_error_frames=float(err.mean()),
                       max_abs_correspondence_error_frames=int(err.max()))
    fig["motion_contrast"] = res.motion_contrast
    judged = res.status != "no_path" and valid.sum() >= MIN_FRAMES_MATCH_CHECK
    if judged and not res.motion_contrast >= MIN_MOTION_CONTRAST:
        run.warn(f"{job.masks_path or job.video_path}: the video's motion does not match the reference's "
                 f"({job.reference_path}): each video frame's matched reference frame fits it hardly better than "
                 f"the others do (motion contrast {res.motion_contrast:.3f}, below {MIN_MOTION_CONTRAST}; real "
                 "pairs of one motion measured 0.17-0.62). The registration is kept, but its errors may mean nothing.")
    run.result.figures["stage2"] = fig
    run.report["frames"]["stage2_correspondence"] = full_c.tolist()
    alignment_overlay(run, ref, body, camera, masks, valid, res, video)
    return res


def _solver_body(run, ref):
    """Body H of stages 2-4 (``job.body_model``), once per run; the MPFB2 body falls back to the mannequin, with a
    warning, on a skeleton that lacks joints it needs. Sets ``run.body_key`` (stage 2's cache key takes the body)."""
    kind = run.job.body_model
    source = default_body_asset_path() if kind == "mpfb2_solver" else None
    run.begin("body model")
    try:
        body = run.timed("body model", make_body, ref.skeleton, kind, source)
    except SkeletonMismatchError as exc:
        run.warn(f"{run.job.reference_path}: the {kind} body cannot be bound to this skeleton, stages 2-4 use the "
                 f"mannequin instead: {exc}")
        kind, source = "mannequin", None
        body = make_body(ref.skeleton, kind)
    run.report["body_model"] = {"name": kind, "requested": run.job.body_model, "body": body.name,
                                "n_triangles": body.n_triangles, "n_parts": body.n_parts,
                                "source": str(source) if source else "procedural (core.body_model.mannequin)"}
    run.body_key = stage_key("body", kind, body.part_names, _array_digest(body.vertices_local_m),
                             _array_digest(body.triangles))
    return body


def _array_digest(a):
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _interp_frames(values, valid):
    """Per-frame integer values over all frames from those of the registered frames (interpolated)."""
    vi = np.nonzero(valid)[0]
    if len(vi) == len(valid):
        return np.asarray(values)
    return np.round(np.interp(np.arange(len(valid)), vi, np.asarray(values, float))).astype(int)


def _hold_frames(postures, valid):
    """Postures over all frames: a skipped frame holds the nearest registered frame's posture."""
    vi = np.nonzero(valid)[0]
    nearest = np.abs(np.arange(len(valid))[:, None] - vi[None, :]).argmin(axis=1)
    return postures.select(nearest)


def _nan_frames(values, valid):
    out = np.full((len(valid),) + np.shape(values)[1:], np.nan)
    out[valid] = values
    return out


def _stages34(run, ref, camera, masks, valid, stage2):
    """Candidates per frame (cached per frame) and the refinement DP."""
    job = run.job
    body = run.body
    reg_params = job.registration
    key3 = stage_key("stage3", run.stage2_key, reg_params.bp, reg_params.n_candidates)
    store = run.cache.frames("stage3", key3, [CandidateSet, PostureSequence])
    n = int(valid.sum())
    reused = sum(store.has(i) for i in range(n)) if job.use_cache else 0
    run.report["cache"]["stage3"] = f"{reused} of {n} frames reused"
    run.begin("stage 3: posture candidates", reused, n)

    def forward(stage, i, n_):
        if stage == "stage 3":
            run.progress("stage 3: posture candidates", i, n_)
    res = run.timed("stages 3-4", register, ref.skeleton, body, ref.postures, masks[valid], camera, stage2,
                    reg_params, forward, frame_store=store, scheduler=job.dask_scheduler)
    run.begin("stage 4 outputs")
    full_c = _interp_frames(res.correspondence, valid)
    eps = _nan_frames(res.frame_error_deg, valid)
    per_bone = _nan_frames(res.per_bone_error_deg, valid)
    performer = _hold_frames(res.performer, valid)
    chosen_full = np.full(len(valid), -1)
    chosen_full[valid] = res.chosen
    write_registration(run, ref.skeleton, res, valid, full_c, chosen_full, eps, per_bone, performer)
    names = ref.skeleton.joint_names
    scored = np.isfinite(per_bone).any(axis=0)
    summary = per_bone_summary(per_bone, names)
    ncand_full = np.zeros(len(valid), int)
    ncand_full[valid] = [len(cs.postures) for cs in res.candidates]
    write_error_tables(run, valid, full_c, eps, per_bone, chosen_full, ncand_full, names, scored, summary)
    fig = {"status": res.status, "mean_posture_error_deg": float(np.nanmean(eps)), "timings_s": res.timings_s,
           "worst_bones_deg": {k: v["mean_deg"] for k, v in list(summary.items())[:5]}}
    if job.truth_dir:
        truth, _ = load_truth(job.truth_dir)
        nv = len(valid)
        fig["mean_abs_correspondence_error_frames"] = float(np.abs(full_c - truth["correspondence"][:nv]).mean())
        true_perf = PostureSequence(truth["performer_root_translation_m"][:nv],
                                    truth["performer_local_rotations_wxyz"][:nv], ref.postures.fps)
        fig["posture_vs_truth_deg"] = float(np.mean(posture_error_deg(ref.skeleton, true_perf, performer).mean_deg))
    run.result.figures["stages34"] = fig
    run.report["frames"].update(correspondence=full_c.tolist(), posture_error_deg=eps.tolist(),
                                chosen_candidate=chosen_full.tolist(), n_candidates=ncand_full.tolist())
    run.report["epsilon_deg"] = eps.tolist()
    run.report["per_bone_error_deg"] = {names[j]: per_bone[:, j].tolist() for j in range(len(names)) if scored[j]}
    run.report["per_bone_summary"] = summary
    return {"result": res, "correspondence": full_c, "eps": eps, "per_bone": per_bone, "performer": performer}


def _matched_reference(ref, stage2, valid, correspondence):
    """T_t'(B_C(t')) over all video frames, with C the refined correspondence (T of stage 2)."""
    vi = np.nonzero(valid)[0]
    moved = replace(stage2, correspondence=np.asarray(correspondence)[vi])
    return _hold_frames(moved.transformed_postures(ref.skeleton, ref.postures), valid)


def _outputs(run, ref, camera, video, staged):
    job = run.job
    run.video = video
    reg = matched = None
    if staged is not None:
        masks, valid, stage2, reg = staged
        corr = reg["correspondence"] if reg is not None else _interp_frames(stage2.correspondence, valid)
        matched = _matched_reference(ref, stage2, valid, corr)
        if reg is not None:
            run.begin("plots")
            run.timed("plots", plots, run, ref, camera, masks, valid, reg, matched)
    if not job.save_blend and not (job.export_comparison and reg is not None):
        return
    run.begin("result.blend")
    rs = ResultScene(ref.skeleton, mannequin(ref.skeleton) if "LeftUpLeg" in ref.skeleton.joint_names else None,
                     ref.postures, matched if matched is not None else ref.postures, camera=camera,
                     video_path=job.video_path if job.video_path and Path(job.video_path).is_file() else None,
                     video_fps=run.report["video"].get("fps"))
    if reg is not None:
        rs.performer = reg["performer"]
        rs.alternatives = _alternatives(reg["result"], valid)
        rs.frame_error_deg, rs.per_bone_error_deg = reg["eps"], reg["per_bone"]
    objects = run.timed("result scene", build_result_scene, rs)
    if job.save_blend:
        path = run.out / "result.blend"
        run.timed("write result.blend", save_blend, path)
        run.wrote("blend", path)
    if job.export_comparison and reg is not None:
        for suffix in ("fbx", "glb"):
            run.begin(f"comparison.{suffix}")
            path = run.out / f"comparison.{suffix}"
            run.timed(f"write comparison.{suffix}", export_comparison, objects, path, rs.matched_reference.n_frames)
            run.wrote(f"comparison_{suffix}", path)


def _alternatives(res, valid):
    """Per rank k = 1, 2, ...: the k-th other candidate of every frame (the first candidate where a frame has
    fewer), over all video frames."""
    n_max = max(len(cs.postures) for cs in res.candidates)
    out = []
    for k in range(1, n_max):
        picks = []
        for cs, chosen in zip(res.candidates, res.chosen):
            others = [l for l in range(len(cs.postures)) if l != max(chosen, 0)]
            picks.append(cs.postures[others[k - 1]] if k - 1 < len(others) else cs.postures[0])
        seq = PostureSequence(np.concatenate([p.root_translation_m for p in picks]),
                              np.concatenate([p.local_rotations_wxyz for p in picks]), res.performer.fps)
        out.append(_hold_frames(seq, valid))
    return out
