"""Synthetic performer cases with exact ground truth (made from a reference motion).

A case: video frame t' shows the performer in posture A_t'(T(B_C(t'))) where

* C is a monotone, non-linear time warp ``correspondence`` (video frame -> integer
  reference frame), C(0) = 0 and C(L') = L, the video having fewer frames; ``holds`` add
  video frames on which the performer stays on one reference posture (C repeats);
* A is an articulation: on a few joints, an extra local rotation about a fixed
  random axis whose angle ramps smoothly up to ``max_deviation_deg`` and drifts
  slowly; the result is projected onto the joint limits, so the truth is a
  posture a human can take;
* T is one rigid transform (yaw about the vertical through the reference's mean
  root on the floor, then a translation), the same for all frames;
* P is a camera looking at the performer from ``camera_azimuth_deg`` around them.

Everything is deterministic from ``seed``. The true posture error against the
reference is d_B of ``posture_error`` between the performer and B_C(t').
"""

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..camera.pinhole import PinholeCamera, look_at_camera
from ..errors import InputFileError, ParameterError
from ..body.joint_limits import cmu_default_limits
from ..body.posture_error import posture_error_deg
from ..imaging.raster import rasterize_mask
from ..body.rotations import axis_angle_to_quat, quat_multiply
from ..body.skeleton import PostureSequence, forward_kinematics, transform_postures, yaw_matrix

DEFAULT_DEVIATION_JOINTS = ("LeftArm", "RightArm", "LeftForeArm", "RightForeArm", "LeftUpLeg", "RightUpLeg",
                            "LeftLeg", "RightLeg", "Spine", "LowerBack")


@dataclass(frozen=True)
class PerformerCaseParams:
    n_video_frames: int = 40
    warp_strength: float = 0.6  # 0 = linear; < 1 keeps the warp strictly monotone
    n_deviating_joints: int = 4
    max_deviation_deg: float = 30.0
    deviation_joints: tuple = DEFAULT_DEVIATION_JOINTS  # candidates, `n_deviating_joints` drawn from them
    yaw_deg: float = 0.0  # T: rotation about the vertical
    translation_m: tuple = (0.0, 0.0, 0.0)  # T: translation after the yaw
    camera_azimuth_deg: float = 0.0  # 0 = in front of the performer, 90 = on their left
    camera_elevation_deg: float = 5.0
    camera_distance_m: float = 5.0
    camera_fov_x_deg: float = 40.0
    # ((reference fraction, video frames), ...): the performer holds the posture nearest that point of the
    # reference for that many extra video frames (a held top, a longer finish at 1.0); C repeats there.
    holds: tuple = ()
    width_px: int = 320
    height_px: int = 240
    seed: int = 0

    def __post_init__(self):
        if self.n_video_frames < 2:
            raise ParameterError(f"`n_video_frames` must be at least 2, got {self.n_video_frames}.")
        if not 0 <= self.warp_strength < 1:
            raise ParameterError(f"`warp_strength` must be in [0, 1), got {self.warp_strength}.")
        object.__setattr__(self, "holds", tuple((float(f), int(n)) for f, n in self.holds))
        if any(not 0 <= f <= 1 or n < 1 for f, n in self.holds):
            raise ParameterError(f"`holds` must be (fraction in [0, 1], frames >= 1) pairs, got {self.holds}.")
        if sum(n for _, n in self.holds) > self.n_video_frames - 2:
            raise ParameterError(f"`holds` take {sum(n for _, n in self.holds)} of the {self.n_video_frames} video "
                                 "frames; at least 2 must remain for the motion.")
        if not 0 <= self.max_deviation_deg <= 90:
            raise ParameterError(f"`max_deviation_deg` must be in [0, 90], got {self.max_deviation_deg}.")


@dataclass
class PerformerCase:
    params: PerformerCaseParams
    skeleton: object
    reference: PostureSequence  # all reference frames
    performer: PostureSequence  # one posture per video frame
    correspondence: np.ndarray  # (n_video,) C
    deviation_joints: tuple
    deviation_axes: np.ndarray  # (K, 3) in each joint's local frame
    deviation_deg: np.ndarray  # (n_video, K) requested articulation angles (before limit projection)
    pivot_m: np.ndarray
    camera: PinholeCamera
    video_fps: float
    true_error: object = None  # PostureError of performer vs reference at C
    silhouettes: np.ndarray = field(default=None, repr=False)  # (n_video, H, W) bool, numpy raster

    def save(self, folder):
        """truth.npz (arrays) + case.json (parameters, camera, summary figures)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        err = self.true_error
        np.savez_compressed(
            folder / "truth.npz", correspondence=self.correspondence,
            performer_root_translation_m=self.performer.root_translation_m,
            performer_local_rotations_wxyz=self.performer.local_rotations_wxyz,
            reference_root_translation_m=self.reference.root_translation_m,
            reference_local_rotations_wxyz=self.reference.local_rotations_wxyz,
            joint_names=np.array(self.skeleton.joint_names), deviation_axes=self.deviation_axes,
            deviation_deg=self.deviation_deg, pivot_m=self.pivot_m,
            true_error_per_bone_deg=err.per_bone_deg, true_error_mean_deg=err.mean_deg,
            true_error_rotation_deg=err.rotation_deg, true_facing_diff_deg=err.facing_diff_deg,
            silhouettes=self.silhouettes, camera_K=self.camera.K, camera_R=self.camera.rotation,
            camera_t_m=self.camera.translation_m)
        meta = {"params": asdict(self.params), "video_fps": self.video_fps, "n_video_frames": len(self.correspondence),
                "n_ref_frames": self.reference.n_frames, "reference_fps": self.reference.fps,
                "deviation_joints": list(self.deviation_joints),
                "camera": self.camera.to_dict(),
                "true_mean_error_deg": float(np.mean(err.mean_deg)),
                "true_max_error_deg": float(np.nanmax(err.per_bone_deg))}
        (folder / "case.json").write_text(json.dumps(meta, indent=2))
        return folder


def time_warp(n_ref_frames, n_video_frames, strength, rng):
    """Strictly increasing integer C from 0 to n_ref - 1: u + a sin(pi u) + b sin(2 pi u), rounded."""
    if n_video_frames > n_ref_frames:
        raise ParameterError(f"`n_video_frames` ({n_video_frames}) exceeds the reference's {n_ref_frames} frames.")
    u = np.linspace(0.0, 1.0, n_video_frames)
    # |g'(u) - 1| <= pi (|a| + 2 |b|) <= strength < 1 keeps g strictly increasing.
    share = rng.uniform(0.3, 0.7)
    a = strength * share / np.pi * rng.choice([-1, 1])
    b = strength * (1 - share) / (2 * np.pi) * rng.choice([-1, 1])
    g = u + a * np.sin(np.pi * u) + b * np.sin(2 * np.pi * u)
    c = np.round(g * (n_ref_frames - 1)).astype(int)
    for i in range(1, len(c)):  # rounding may tie neighbours: keep strict increase
        c[i] = max(c[i], c[i - 1] + 1)
    for i in range(len(c) - 2, -1, -1):
        c[i] = min(c[i], c[i + 1] - 1)
    c[0], c[-1] = 0, n_ref_frames - 1
    return c


def with_holds(correspondence, holds, n_ref_frames):
    """C with each (fraction, n) of ``holds`` inserted: n more video frames on the frame of C nearest
    fraction (n_ref - 1)."""
    c = list(np.asarray(correspondence, dtype=int))
    for fraction, n in holds:
        at = int(np.argmin(np.abs(np.asarray(c) - fraction * (n_ref_frames - 1))))
        c[at:at] = [c[at]] * n
    return np.array(c, dtype=int)


def _smooth_profile(n, rng):
    """A ramp from ~0 to 1 at a random time, with a slow wiggle; values in [0, 1]."""
    u = np.linspace(0.0, 1.0, n)
    centre, width = rng.uniform(0.2, 0.6), rng.uniform(0.15, 0.4)
    ramp = 0.5 * (1 + np.tanh((u - centre) / width * 3))
    wiggle = 0.15 * np.sin(2 * np.pi * (rng.uniform(0.5, 1.5) * u + rng.uniform()))
    return np.clip(ramp * (0.85 + wiggle), 0.0, 1.0)


def make_performer_case(skeleton, reference, params=PerformerCaseParams(), body=None):
    """Build a case (see the module docstring). ``body`` (a BodyModel) adds the true silhouettes."""
    rng = np.random.default_rng(params.seed)
    n_video = params.n_video_frames
    corr = with_holds(time_warp(reference.n_frames, n_video - sum(n for _, n in params.holds), params.warp_strength,
                                rng), params.holds, reference.n_frames)
    base = reference.select(corr)
    candidates = [j for j in params.deviation_joints if j in skeleton.joint_names]
    if len(candidates) < params.n_deviating_joints:
        raise ParameterError(f"`deviation_joints` offers {len(candidates)} joints of the skeleton, fewer than "
                             f"`n_deviating_joints` = {params.n_deviating_joints}.")
    chosen = tuple(rng.choice(candidates, size=params.n_deviating_joints, replace=False)) if candidates else ()
    axes = rng.normal(size=(len(chosen), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.stack([params.max_deviation_deg * rng.uniform(0.6, 1.0) * rng.choice([-1, 1])
                       * _smooth_profile(n_video, rng) for _ in chosen], axis=1) if chosen else np.zeros((n_video, 0))
    local = np.array(base.local_rotations_wxyz)
    for k, name in enumerate(chosen):
        j = skeleton.index(name)
        extra = axis_angle_to_quat(np.tile(axes[k], (n_video, 1)), np.radians(angles[:, k]))
        local[:, j] = quat_multiply(local[:, j], extra)
    limits = cmu_default_limits(skeleton)
    local = limits.project(local)
    articulated = PostureSequence(base.root_translation_m, local, reference.fps, 0)
    fk_ref = forward_kinematics(skeleton, reference)
    pivot = np.array([*fk_ref.joint_xyz_m[:, 0, :2].mean(axis=0), float(fk_ref.joint_xyz_m[..., 2].min())])
    performer = transform_postures(skeleton, articulated, yaw_matrix(np.radians(params.yaw_deg)),
                                   params.translation_m, pivot)
    camera = _case_camera(skeleton, performer, pivot + np.asarray(params.translation_m), params)
    video_fps = reference.fps * (n_video - 1) / max(reference.n_frames - 1, 1)
    error = posture_error_deg(skeleton, base, performer)
    case = PerformerCase(params, skeleton, reference, performer, corr, chosen, axes, angles, pivot, camera,
                         video_fps, error)
    if body is not None:
        verts = body.posed_vertices(forward_kinematics(skeleton, performer))
        case.silhouettes = np.stack([rasterize_mask(v, body.triangles, camera) for v in verts])
    return case


def _case_camera(skeleton, performer, centre_m, params):
    fk = forward_kinematics(skeleton, performer)
    z = fk.joint_xyz_m[..., 2]
    target = np.array([centre_m[0], centre_m[1], 0.5 * (z.min() + z.max())])
    # Azimuth is measured from the performer's front: the body faces -Y turned by the case's yaw.
    facing = np.radians(params.yaw_deg) - np.pi / 2 + np.radians(params.camera_azimuth_deg)
    el = np.radians(params.camera_elevation_deg)
    offset = params.camera_distance_m * np.array([np.cos(el) * np.cos(facing), np.cos(el) * np.sin(facing),
                                                  np.sin(el)])
    return look_at_camera(target + offset, target, fov_x_deg=params.camera_fov_x_deg, width_px=params.width_px,
                          height_px=params.height_px)


def load_truth(folder):
    folder = Path(folder)
    for name in ("truth.npz", "case.json"):
        if not (folder / name).is_file():
            raise InputFileError(folder / name, "missing: not a performer case folder.")
    return np.load(folder / "truth.npz"), json.loads((folder / "case.json").read_text())
