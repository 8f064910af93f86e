"""The job's camera solved when no camera file is given (``core.camera.solve``): its prior, its cache entry, its
report section and warning, and the fallback to the guess when it cannot be solved."""

import hashlib
import logging
from dataclasses import replace

import numpy as np

from ..core.camera.pinhole import PinholeCamera
from ..core.camera.solve import CameraSolveResult, focal_35mm_prior, fov_prior, solve_camera
from ..core.camera.sources import CameraEstimateParams, estimate_camera
from ..core.camera.video_meta import focal_length_35mm
from ..core.io.cache import stage_key
from ..core.status import CameraSolveStatus

log = logging.getLogger(__name__)


def camera_prior(job, size_px):
    """The focal-length prior of a job: its ``camera_fov_deg``, else the video file's 35 mm equivalent, or None."""
    if job.camera_fov_deg is not None:
        return fov_prior(job.camera_fov_deg, size_px[0], job.camera_solve)
    if job.video_path:
        f35 = focal_length_35mm(job.video_path)
        if f35 is not None:
            return focal_35mm_prior(f35, size_px, job.camera_solve)
    return None


def solve_job_camera(run, ref, camera, masks, valid):
    """The camera for a job without a camera file: solved, else the guess (with the prior's field of view when
    there is one) and a warning naming why. Fills ``report["camera"]`` and warns either way."""
    job = run.job
    size = (camera.width_px, camera.height_px)
    prior = camera_prior(job, size)
    digest = hashlib.sha256(np.packbits(masks).tobytes() + np.packbits(valid).tobytes()).hexdigest()
    key = stage_key("camera_solve", run.report["inputs"]["reference"]["sha256"], job.bvh_scale_m_per_unit,
                    job.reference_armature, run.body_key, masks.shape, digest, job.alignment.initial_yaw_deg,
                    job.camera_solve, prior)
    res = run.cache.load("camera_solve", key, [CameraSolveResult, PinholeCamera])
    run.begin("camera solve")
    if res is not None:
        run.report["cache"]["camera_solve"] = "reused"
        run.result.history.append({"stage": "camera solve", "seconds": 0.0, "cached": True})
    else:
        res = run.timed("camera solve", solve_camera, ref.skeleton, run.body, ref.postures, masks, valid,
                        job.alignment.initial_yaw_deg, job.camera_solve, prior)
        run.cache.save("camera_solve", key, res)
        run.report["cache"]["camera_solve"] = "computed"
    entry = run.report["camera"]
    entry["solve"] = res.to_report()
    if np.isfinite(res.yaw_deg):
        # Stage 2 searches T's yaw around the solve's best: the camera may stand on any side of the performer (also
        # for the guess, which looks the same way as the solve's cameras).
        yaw = round(float((res.yaw_deg + 180.0) % 360.0 - 180.0), 2)
        run.job = replace(job, alignment=replace(job.alignment, initial_yaw_deg=yaw))
        entry["stage2_initial_yaw_deg"] = yaw
    if res.status == CameraSolveStatus.OK:
        keys = ("focal_px", "fov_x_deg", "fov_y_deg", "height_m", "tilt_deg", "distance_m", "focal_rel_uncertainty",
                "height_uncertainty_m", "focal_range_px", "height_range_m", "focal_determined")
        entry.update({k: entry["solve"][k] for k in keys}, source="solved", estimated=True, message=res.message)
        run.report["camera_estimated"] = True
        run.warn(f"{job.masks_path or job.video_path}: no camera file: the {res.message[0].lower()}{res.message[1:]} "
                 "Give a camera file (or `camera_fov_deg`) when the field of view is known.")
        return res.camera
    fov = job.camera_fov_deg if job.camera_fov_deg is not None else job.camera_estimate.fov_x_deg
    guess = estimate_camera(*size, CameraEstimateParams(fov_x_deg=fov, distance_m=job.camera_estimate.distance_m,
                                                         height_m=job.camera_estimate.height_m,
                                                         target_height_m=job.camera_estimate.target_height_m))
    entry.update(source=guess.source, estimated=True, message=guess.message, focal_px=guess.camera.fx_px,
                 fov_x_deg=fov)
    run.warn(f"{job.masks_path or job.video_path}: the camera could not be solved ({res.status}: {res.message}); "
             f"{guess.message}")
    return guess.camera
