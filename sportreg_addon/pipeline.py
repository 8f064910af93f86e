"""The one pipeline behind both the add-on operators and the headless batch.

Stages that exist so far: reference import (stage 0), the camera (stage 1: given
by the user or a default framing), forward kinematics, joint-limit check, and the
projection of the reference skeleton. Later stages plug in here.
"""

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import bpy
import cv2
import numpy as np

from ..core.camera import look_at_camera
from ..core.errors import ParameterError, SportregError
from ..core.joint_limits import cmu_default_limits
from ..core.overlay import contact_sheet, draw_skeleton
from ..core.skeleton import forward_kinematics
from ..core.body_model import mannequin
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
class ReferenceJob:
    reference_path: str
    output_dir: str
    bvh_scale_m_per_unit: float | None = None
    camera: DefaultCameraParams = field(default_factory=DefaultCameraParams)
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


def run_reference_job(job, progress=None):
    """Run the existing stages on one reference; writes into ``job.output_dir``. Never raises SportregError:
    failures come back as a result with status "failed" (partial outputs stay on disk)."""
    out = Path(job.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = JobResult("ok", "")
    report = progress or (lambda stage, i, n: None)

    def step(name, t0):
        result.history.append({"stage": name, "seconds": round(time.perf_counter() - t0, 4)})

    try:
        t0 = time.perf_counter()
        report("import reference", 0, 4)
        ref = load_reference(job.reference_path, job.bvh_scale_m_per_unit)
        step("import reference", t0)

        t0 = time.perf_counter()
        report("kinematics", 1, 4)
        fk = forward_kinematics(ref.skeleton, ref.postures)
        limits = cmu_default_limits(ref.skeleton) if "LeftUpLeg" in ref.skeleton.joint_names else None
        step("kinematics", t0)

        t0 = time.perf_counter()
        report("camera and projection", 2, 4)
        cam = _default_camera(fk.joint_xyz_m, job.camera)
        uv, depth = cam.project(fk.joint_xyz_m)
        step("camera and projection", t0)

        report("write outputs", 3, 4)
        t0 = time.perf_counter()
        npz = out / "reference.npz"
        np.savez_compressed(
            npz, joint_names=np.array(ref.skeleton.joint_names), parent_indices=ref.skeleton.parent_indices,
            rest_offsets_m=ref.skeleton.rest_offsets_m, rest_rotations_wxyz=ref.skeleton.rest_rotations_wxyz,
            rest_tail_offsets_m=ref.skeleton.rest_tail_offsets_m,
            root_translation_m=ref.postures.root_translation_m,
            local_rotations_wxyz=ref.postures.local_rotations_wxyz, fps=ref.postures.fps,
            frame_joint_xyz_m=fk.joint_xyz_m, frame_joint_colrow_px=uv, frame_joint_depth_m=depth,
            camera_K=cam.K, camera_R=cam.rotation, camera_t_m=cam.translation_m,
            camera_size_px=np.array([cam.width_px, cam.height_px]))
        result.outputs["arrays"] = str(npz)

        picks = np.linspace(0, ref.postures.n_frames - 1, min(8, ref.postures.n_frames)).round().astype(int)
        blank = np.full((cam.height_px, cam.width_px, 3), 40, np.uint8)
        tiles = [draw_skeleton(blank, uv[f], ref.skeleton.parent_indices) for f in picks]
        png = out / "reference_skeleton.png"
        cv2.imwrite(str(png), contact_sheet(tiles, 4, labels=[f"frame {f + ref.postures.start_frame}"
                                                              for f in picks]))
        result.outputs["overlay"] = str(png)

        if job.save_blend:
            scene = bpy.context.scene
            copy = armature_from_skeleton(ref.skeleton, name="sportreg_reference")
            if limits is not None:  # CMU-named skeleton: show the mannequin body on it
                body_objects(mannequin(ref.skeleton), ref.skeleton, copy, name_prefix="reference_body")
            write_postures(copy, ref.skeleton, ref.postures)
            cam_ob = bpy.data.objects.new("sportreg_camera", bpy.data.cameras.new("sportreg_camera"))
            scene.collection.objects.link(cam_ob)
            camera_to_blender(cam, cam_ob, scene)
            scene.camera = cam_ob
            scene.frame_start = ref.postures.start_frame
            scene.frame_end = ref.postures.start_frame + ref.postures.n_frames - 1
            blend = out / "reference.blend"
            bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
            result.outputs["blend"] = str(blend)
        step("write outputs", t0)

        violation = limits.violation_deg(ref.postures.local_rotations_wxyz) if limits is not None else None
        result.figures = {
            "n_frames": ref.postures.n_frames,
            "n_joints": ref.skeleton.n_joints,
            "fps": ref.postures.fps,
            "scale_m_per_unit": ref.scale_m_per_unit,
            "joint_frames_within_limits_fraction": None if violation is None else float((violation <= 1e-6).mean()),
            "max_limit_violation_deg": None if violation is None else float(violation.max()),
            "joints_visible_fraction": float(cam.in_image(uv).mean()),
        }
        result.message = (f"{ref.postures.n_frames} frames x {ref.skeleton.n_joints} joints from "
                          f"{Path(job.reference_path).name}")
        report("done", 4, 4)
    except SportregError as exc:
        result.status = "failed"
        result.message = str(exc)
        log.error("%s", exc)
    summary = out / "summary.json"
    payload = asdict(result)
    payload["job"] = {"reference_path": str(job.reference_path), "camera": asdict(job.camera),
                      "bvh_scale_m_per_unit": job.bvh_scale_m_per_unit}
    summary.write_text(json.dumps(payload, indent=2))
    result.outputs["summary"] = str(summary)
    return result
