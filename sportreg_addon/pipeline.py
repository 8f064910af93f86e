"""The one pipeline behind both the add-on operators and the headless batch.

Stages that exist so far: reference import, the camera (stage 1: given as JSON, or a
default framing of the reference), forward kinematics and the joint-limit check, and,
when the performer's body regions S' are given (masks; segmentation of raw video is a
later stage), stage 2: temporal correspondence C and rigid transform T (``core.alignment``).
Every stage's results are written as soon as they exist, so a failure keeps them.
"""

import json
import logging
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import bpy
import cv2
import numpy as np

from ..core.alignment import AlignmentParams, align_time
from ..core.body_model import mannequin
from ..core.camera import look_at_camera, load_camera_json
from ..core.errors import ParameterError, SportregError
from ..core.joint_limits import cmu_default_limits
from ..core.overlay import contact_sheet, draw_skeleton
from ..core.performer_case import load_truth
from ..core.posture_error import posture_error_deg
from ..core.registration import RegistrationParams, register
from ..core.raster import rasterize_mask
from ..core.silhouette import region_edges
from ..core.skeleton import forward_kinematics
from ..core.video_io import read_masks, read_video
from .adapter import armature_from_skeleton, body_objects, camera_to_blender, load_reference, write_postures

log = logging.getLogger(__name__)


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
    masks_path: str | None = None  # the performer's body regions S' (.npz or a folder of PNGs)
    camera_path: str | None = None  # JSON camera (a performer case's case.json works)
    video_path: str | None = None  # the performer's video, for overlays and the Blender background
    truth_dir: str | None = None  # a performer case folder: compare the results with its truth
    bvh_scale_m_per_unit: float | None = None
    camera: DefaultCameraParams = field(default_factory=DefaultCameraParams)
    alignment: AlignmentParams = field(default_factory=AlignmentParams)
    registration: RegistrationParams = field(default_factory=RegistrationParams)
    last_stage: int = 4  # 2: stop after the temporal correspondence; 4: candidates and the refinement DP too
    max_video_frames: int | None = None  # use only the first N frames of the masks (a quick preview)
    save_blend: bool = True


@dataclass
class JobResult:
    status: str  # "ok" or "failed"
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


class _Run:
    def __init__(self, job, progress):
        self.job = job
        self.out = Path(job.output_dir)
        self.result = JobResult("ok", "")
        self.report = progress or (lambda stage, i, n: None)

    def timed(self, name, fn, *args):
        t0 = time.perf_counter()
        value = fn(*args)
        self.result.history.append({"stage": name, "seconds": round(time.perf_counter() - t0, 4)})
        return value


def run_job(job, progress=None):
    """Run the existing stages; writes into ``job.output_dir``. SportregErrors come back as a result with
    status "failed" and their message (everything written before stays on disk)."""
    run = _Run(job, progress)
    run.out.mkdir(parents=True, exist_ok=True)
    try:
        _run_stages(run)
    except SportregError as exc:
        run.result.status = "failed"
        run.result.message = str(exc)
        log.error("%s", exc)
    payload = asdict(run.result)
    payload["job"] = {k: (asdict(v) if hasattr(v, "__dataclass_fields__") else v) for k, v in vars(job).items()}
    summary = run.out / "summary.json"
    summary.write_text(json.dumps(payload, indent=2, default=str))
    run.result.outputs["summary"] = str(summary)
    return run.result


def _run_stages(run):
    job, result = run.job, run.result
    n_steps = (5 if job.last_stage < 4 else 6) if job.masks_path else 3
    run.report("import reference", 0, n_steps)
    ref = run.timed("import reference", load_reference, job.reference_path, job.bvh_scale_m_per_unit)
    fk = forward_kinematics(ref.skeleton, ref.postures)
    cmu = "LeftUpLeg" in ref.skeleton.joint_names and "RightUpLeg" in ref.skeleton.joint_names
    limits = cmu_default_limits(ref.skeleton) if cmu else None
    camera = load_camera_json(job.camera_path) if job.camera_path else _default_camera(fk.joint_xyz_m, job.camera)
    violation = limits.violation_deg(ref.postures.local_rotations_wxyz) if limits is not None else None
    result.figures["reference"] = {
        "n_frames": ref.postures.n_frames, "n_joints": ref.skeleton.n_joints, "fps": ref.postures.fps,
        "scale_m_per_unit": ref.scale_m_per_unit,
        "joint_frames_within_limits_fraction": None if violation is None else float((violation <= 1e-6).mean()),
        "max_limit_violation_deg": None if violation is None else float(violation.max())}
    run.report("reference outputs", 1, n_steps)
    _write_reference(run, ref, fk, camera)
    alignment = None
    if job.masks_path:
        if not job.camera_path:
            raise ParameterError("`camera_path` is needed with `masks_path`: stage 2 compares renders with the "
                                 "masks through the video's camera.")
        if not cmu:
            raise ParameterError(f"{job.reference_path}: stage 2 needs a CMU-named skeleton (LeftUpLeg/RightUpLeg) "
                                 "for its body model.")
        run.report("stage 2: temporal correspondence", 2, n_steps)
        alignment, masks = _stage2(run, ref, camera)
        if job.last_stage >= 4:
            run.report("stages 3-4: posture candidates and refinement", 3, n_steps)
            _stages34(run, ref, camera, masks, alignment)
    if job.save_blend:
        run.report("results .blend", n_steps - 1, n_steps)
        run.timed("write .blend", _write_blend, run, ref, camera, alignment)
    result.message = (f"{ref.postures.n_frames} reference frames x {ref.skeleton.n_joints} joints from "
                      f"{Path(job.reference_path).name}" + (f"; stage 2 on {len(alignment.correspondence)} video "
                                                            "frames" if alignment is not None else ""))
    run.report("done", n_steps, n_steps)


def _write_reference(run, ref, fk, camera):
    uv, depth = camera.project(fk.joint_xyz_m)
    npz = run.out / "reference.npz"
    np.savez_compressed(
        npz, joint_names=np.array(ref.skeleton.joint_names), parent_indices=ref.skeleton.parent_indices,
        rest_offsets_m=ref.skeleton.rest_offsets_m, rest_rotations_wxyz=ref.skeleton.rest_rotations_wxyz,
        rest_tail_offsets_m=ref.skeleton.rest_tail_offsets_m, root_translation_m=ref.postures.root_translation_m,
        local_rotations_wxyz=ref.postures.local_rotations_wxyz, fps=ref.postures.fps,
        frame_joint_xyz_m=fk.joint_xyz_m, frame_joint_colrow_px=uv, frame_joint_depth_m=depth,
        camera_K=camera.K, camera_R=camera.rotation, camera_t_m=camera.translation_m,
        camera_size_px=np.array([camera.width_px, camera.height_px]))
    run.result.outputs["reference_arrays"] = str(npz)
    picks = np.linspace(0, ref.postures.n_frames - 1, min(8, ref.postures.n_frames)).round().astype(int)
    blank = np.full((camera.height_px, camera.width_px, 3), 40, np.uint8)
    tiles = [draw_skeleton(blank, uv[f], ref.skeleton.parent_indices) for f in picks]
    png = run.out / "reference_skeleton.png"
    cv2.imwrite(str(png), contact_sheet(tiles, 4, [f"frame {f + ref.postures.start_frame}" for f in picks]))
    run.result.outputs["reference_overlay"] = str(png)
    run.result.figures["reference"]["joints_visible_fraction"] = float(camera.in_image(uv).mean())


def _stage2(run, ref, camera):
    job = run.job
    masks = read_masks(job.masks_path)
    cut = job.max_video_frames is not None and job.max_video_frames < len(masks)
    if cut:
        masks = masks[:job.max_video_frames]
    if masks.shape[1:] != (camera.height_px, camera.width_px):
        raise ParameterError(f"{job.masks_path}: masks are {masks.shape[2]}x{masks.shape[1]} px but the camera "
                             f"({job.camera_path}) is {camera.width_px}x{camera.height_px}.")
    body = mannequin(ref.skeleton)
    params = job.alignment
    if cut:
        params = replace(params, open_end=True)  # a cut video ends inside the reference motion
    run.stage2_params = params
    res = run.timed("stage 2", align_time, ref.skeleton, body, ref.postures, masks, camera, params,
                    lambda stage, i, n: run.report(f"{stage} {i}/{n}", 2, 5))
    npz = run.out / "alignment.npz"
    np.savez_compressed(npz, correspondence=res.correspondence, yaw_deg=res.yaw_deg,
                        translation_m=res.translation_m, pivot_m=res.pivot_m, frame_cost=res.frame_cost,
                        cost=res.cost.astype(np.float32))
    run.result.outputs["alignment_arrays"] = str(npz)
    fig = {"status": res.status, "mean_cost": res.mean_cost, "n_video_frames": len(res.correspondence),
           "timings_s": res.timings_s, "median_yaw_deg": float(np.median(res.yaw_deg))}
    if job.truth_dir:
        truth, _ = load_truth(job.truth_dir)
        c_true = truth["correspondence"][:len(res.correspondence)]
        if len(c_true) == len(res.correspondence):
            err = np.abs(res.correspondence - c_true)
            fig.update(mean_abs_correspondence_error_frames=float(err.mean()),
                       max_abs_correspondence_error_frames=int(err.max()))
    run.result.figures["stage2"] = fig
    _alignment_overlay(run, ref, body, camera, masks, res)
    return res, masks


def _stages34(run, ref, camera, masks, alignment):
    """Candidates per frame and the refinement DP; writes the per-frame, per-bone posture errors."""
    job = run.job
    body = mannequin(ref.skeleton)
    reg_params = replace(job.registration, k=run.stage2_params.k, open_end=run.stage2_params.open_end)
    res = run.timed("stages 3-4", register, ref.skeleton, body, ref.postures, masks, camera, alignment, reg_params,
                    lambda stage, i, n: run.report(f"{stage} frame {i}/{n}", 3, 6))
    npz = run.out / "registration.npz"
    np.savez_compressed(npz, correspondence=res.correspondence, chosen_candidate=res.chosen,
                        frame_error_deg=res.frame_error_deg, per_bone_error_deg=res.per_bone_error_deg,
                        performer_root_translation_m=res.performer.root_translation_m,
                        performer_local_rotations_wxyz=res.performer.local_rotations_wxyz,
                        joint_names=np.array(ref.skeleton.joint_names))
    run.result.outputs["registration_arrays"] = str(npz)
    csv = run.out / "posture_error_per_bone.csv"
    scored = [j for j in range(ref.skeleton.n_joints) if np.isfinite(res.per_bone_error_deg[:, j]).any()]
    lines = ["video_frame,reference_frame,mean_deg," + ",".join(ref.skeleton.joint_names[j] + "_deg" for j in scored)]
    for i in range(len(res.frame_error_deg)):
        lines.append(f"{i},{res.correspondence[i]},{res.frame_error_deg[i]:.2f}," +
                     ",".join(f"{res.per_bone_error_deg[i, j]:.2f}" for j in scored))
    csv.write_text("\n".join(lines) + "\n")
    run.result.outputs["posture_error_csv"] = str(csv)
    fig = {"status": res.status, "mean_posture_error_deg": float(np.mean(res.frame_error_deg)),
           "timings_s": res.timings_s,
           "worst_bones_deg": dict(sorted(((ref.skeleton.joint_names[j], float(np.nanmean(res.per_bone_error_deg[:, j])))
                                           for j in scored), key=lambda kv: -kv[1])[:5])}
    if job.truth_dir:
        truth, _ = load_truth(job.truth_dir)
        n = len(res.correspondence)
        c_true = truth["correspondence"][:n]
        fig["mean_abs_correspondence_error_frames"] = float(np.abs(res.correspondence - c_true).mean())
        true_perf = type(res.performer)(truth["performer_root_translation_m"][:n],
                                        truth["performer_local_rotations_wxyz"][:n], ref.postures.fps)
        fig["posture_vs_truth_deg"] = float(np.mean(posture_error_deg(ref.skeleton, true_perf, res.performer).mean_deg))
    run.result.figures["stages34"] = fig
    run.registration = res


def _alignment_overlay(run, ref, body, camera, masks, res):
    """Aligned reference silhouette outlines (red) over the video or the masks, 8 frames."""
    if run.job.video_path:
        frames, _ = read_video(run.job.video_path, max_frames=len(masks))
    else:
        frames = np.repeat((masks[..., None] * 120).astype(np.uint8), 3, axis=-1)
    moved = forward_kinematics(ref.skeleton, res.transformed_postures(ref.skeleton, ref.postures))
    picks = np.linspace(0, min(len(frames), len(masks)) - 1, 8).round().astype(int)
    tiles = []
    for f in picks:
        tile = frames[f].copy()
        edge = region_edges(rasterize_mask(body.posed_vertices(moved, f), body.triangles, camera))
        tile[edge] = (0, 0, 255)
        tiles.append(tile)
    png = run.out / "alignment_overlay.png"
    cv2.imwrite(str(png), contact_sheet(tiles, 4, [f"video {f} -> ref {res.correspondence[f]}" for f in picks]))
    run.result.outputs["alignment_overlay"] = str(png)


def _write_blend(run, ref, camera, alignment):
    scene = bpy.context.scene
    copy = armature_from_skeleton(ref.skeleton, name="sportreg_reference")
    if "LeftUpLeg" in ref.skeleton.joint_names:
        body_objects(mannequin(ref.skeleton), ref.skeleton, copy, name_prefix="reference_body")
    write_postures(copy, ref.skeleton, ref.postures)
    performer = getattr(run, "registration", None)
    if performer is not None:
        perf_ob = armature_from_skeleton(ref.skeleton, name="sportreg_performer")
        body_objects(mannequin(ref.skeleton), ref.skeleton, perf_ob, name_prefix="performer_body")
        write_postures(perf_ob, ref.skeleton, performer.performer, frame_start=1)
    if alignment is not None:
        staged = armature_from_skeleton(ref.skeleton, name="sportreg_stage2")
        write_postures(staged, ref.skeleton, alignment.transformed_postures(ref.skeleton, ref.postures),
                       frame_start=1)
    cam_ob = bpy.data.objects.new("sportreg_camera", bpy.data.cameras.new("sportreg_camera"))
    scene.collection.objects.link(cam_ob)
    camera_to_blender(camera, cam_ob, scene)
    scene.camera = cam_ob
    if run.job.video_path:
        clip = bpy.data.movieclips.load(str(Path(run.job.video_path).resolve()))
        cam_ob.data.show_background_images = True
        bg = cam_ob.data.background_images.new()
        bg.source = "MOVIE_CLIP"
        bg.clip = clip
    scene.frame_start = ref.postures.start_frame
    scene.frame_end = ref.postures.start_frame + ref.postures.n_frames - 1
    blend = run.out / "results.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    run.result.outputs["blend"] = str(blend)
