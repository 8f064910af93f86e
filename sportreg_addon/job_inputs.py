"""The job's inputs: its camera (stage 1) and the performer's masks (the user's, or the video segmented),
checked against each other; the report's input sections are filled as they are read."""

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.camera.pinhole import look_at_camera
from ..core.camera.sources import CameraInfo, camera_info, undistort_frames
from ..core.errors import InputFileError, ParameterError
from ..core.io.cache import stage_key
from ..core.io.video import read_clean_plate, read_masks
from ..core.segmentation import CameraMotion, SegmentationError, SegmentationResult, segment_video, warp_video
from ..core.status import SegmentationStatus
from .adapter import camera_from_blend
from .figures import camera_motion_overlay, segmentation_overlay
from .result_files import input_entry, write_masks

log = logging.getLogger(__name__)


def default_camera(joint_xyz_m, params):
    centre = np.nanmean(joint_xyz_m.reshape(-1, 3), axis=0)
    target = np.array([centre[0], centre[1], params.height_m * 0.8])
    eye = np.array([centre[0], centre[1] - params.distance_m, params.height_m])
    return look_at_camera(eye, target, fov_x_deg=params.fov_x_deg, width_px=params.width_px,
                          height_px=params.height_px)


def load_camera(job, video, fk):
    """(CameraInfo, message): the camera file's (.blend through the adapter), else one estimated for the
    video's size, else the default framing of the reference."""
    size = None if video is None else (video[0].shape[2], video[0].shape[1])
    if job.camera_path and Path(job.camera_path).suffix.lower() == ".blend":
        cam = camera_from_blend(job.camera_path, job.camera_id)
        if size is not None and (cam.width_px, cam.height_px) != size:
            raise InputFileError(job.camera_path, f"the camera is {cam.width_px}x{cam.height_px} px (its scene's "
                                                  f"resolution) but the video is {size[0]}x{size[1]} px.")
        return CameraInfo(camera=cam, estimated=False, source=str(job.camera_path),
                          message=f"camera read from {job.camera_path}.")
    if job.camera_path:
        return camera_info(job.camera_path, job.camera_id, size, crop_tolerance_px=job.camera_crop_tolerance_px)
    if size is not None:
        return camera_info(None, image_size_px=size, estimate=job.camera_estimate)
    cam = default_camera(fk.joint_xyz_m, job.camera)
    return CameraInfo(camera=cam, estimated=True, source="default framing of the reference",
                      message=f"no camera and no video: a camera {job.camera.distance_m:g} m in front of the "
                              f"reference, horizontal field of view {job.camera.fov_x_deg:g} deg.")


def segment(run, video, camera, info):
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
    res = run.cache.load("segmentation", key, [SegmentationResult, CameraMotion])
    if res is not None:
        run.report["cache"]["segmentation"] = "reused"
        run.result.history.append({"stage": "segmentation", "seconds": 0.0, "cached": True})
    else:
        res = run.timed("segmentation", segment_video, video[0], job.segmentation, plate,
                        lambda i, n: run.progress("segmentation", i, n))
        run.cache.save("segmentation", key, res)
        run.report["cache"]["segmentation"] = "computed"
    flagged = res.frames_flagged
    shifts = res.frame_camera_shift_px if res.frame_camera_shift_px is not None else np.zeros(0)
    n_checked = int(np.isfinite(shifts).sum()) - (0 if plate is not None or not len(shifts) else 1)  # not frame 0
    run.report["segmentation"] = {
        "source": res.source, "status": res.status, "message": res.message, "n_person_tracks": res.n_person_tracks,
        "frames_flagged": flagged, "camera_checked_frames": max(n_checked, 0),
        "clean_plate": job.clean_plate_path, "timings_s": res.timings_s, "person_tracks": res.history}
    frames = video[0]
    run.first_segmentation = (res, frames, key)  # a second pass seeded by the registered body (mask_loop.prior_pass)
    if res.camera_motion is not None:  # a moving camera: the masks are in the reference frame's pixels
        motion = res.camera_motion.scaled((frames.shape[2], frames.shape[1]))
        run.report["camera_motion"] = motion.to_report()
        camera_motion_overlay(run, frames, motion)
        if motion.ok:
            frames, _ = run.timed("warp video", warp_video, frames, motion)
            run.warn(f"{job.video_path}: the camera moves; {motion.message} Stages 2-4 and the overlays use the "
                     f"frames warped to video frame {motion.reference_frame} (the camera is that frame's).")
    if res.status in (SegmentationStatus.NO_PERSON, SegmentationStatus.MOVING_CAMERA):
        raise SegmentationError(f"{job.video_path}: segmentation failed ({res.status}): {res.message}")
    if res.status == SegmentationStatus.MULTIPLE_PEOPLE:
        run.warn(f"{job.video_path}: {res.message}")
    write_masks(run, res.masks)
    segmentation_overlay(run, frames, res)
    return res.masks, (frames, video[1])


def _upright(run):
    """'' or a note that the video's frames were turned upright by its rotation tag (a size that does not match
    may be a camera or masks made for the stored, sideways frames)."""
    rotation = (run.report.get("video") or {}).get("rotation_deg")
    return (f" (as displayed: the video's rotation tag turns its stored frames by {rotation} deg; give the camera and "
            "masks for the upright frames)") if rotation else ""


def read_job_masks(run, camera, video, ref, info):
    """(masks, valid frames, video): the video's frames warped to the reference frame when the camera moved."""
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
        masks, video = segment(run, video, camera, info)
    mask_file = job.masks_path or job.video_path
    n_all = len(masks)
    if video is not None and len(video[0]) != n_all:
        raise InputFileError(mask_file, f"{n_all} masks but the video ({job.video_path}) has {len(video[0])} "
                                             "frames: give one mask per video frame.")
    if video is not None and video[0].shape[1:3] != masks.shape[1:]:
        raise InputFileError(job.video_path, f"frames are {video[0].shape[2]}x{video[0].shape[1]} px{_upright(run)} "
                                             f"but the masks ({mask_file}) are {masks.shape[2]}x{masks.shape[1]}.")
    if job.max_video_frames is not None and job.max_video_frames < n_all:
        masks = masks[:job.max_video_frames]
    if masks.shape[1:] != (camera.height_px, camera.width_px):
        raise ParameterError(f"{mask_file}: masks are {masks.shape[2]}x{masks.shape[1]} px"
                             f"{'' if job.masks_path else _upright(run)} but the camera ({job.camera_path}) is "
                             f"{camera.width_px}x{camera.height_px}.")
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
    run.report["video"] = {**run.report.get("video", {}), "n_frames_in_input": n_all, "n_frames_used": len(masks),
                           "fps": video_fps, "reference_fps": ref_fps, "fps_note": note,
                           "empty_mask_frames": np.nonzero(~valid)[0].tolist(),
                           "mask_area_px": area.tolist()}
    return masks, valid, video


def stage2_params(run):
    """Stage 2's settings for this run: no size search on masks segmented without a clean plate, whose ghosts and
    halo make a figure look larger (a 320x240 phone clip: 1.15 chosen, posture 7.5 -> 8.3 deg; docs/experiments.md)."""
    job = run.job
    off = getattr(run, "first_segmentation", None) is not None and not job.clean_plate_path
    run.report["stage2_size_search"] = {
        "searched": bool(job.alignment.size_factors) and not off,
        "why_not": "masks segmented without a clean plate" if off else (None if job.alignment.size_factors else
                                                                         "`size_factors` is empty")}
    return replace(job.alignment, size_factors=()) if off else job.alignment
