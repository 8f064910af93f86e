"""Posture error d_B between a performer's and a reference posture (paper section 7).

Definition, per frame pair (B, B'):

* Each posture is expressed in its own *heading frame*: the world turned about the
  vertical so that the body's forward axis (``left x up``, left = right hip -> left
  hip, projected on the floor) is the same for both. Where the performer stands
  and which way they face in the room therefore do not count as posture error;
  the facing difference (yaw of B' minus yaw of B, degrees in (-180, 180]) is
  reported separately.
* ``per_bone_deg``: for every bone, the angle in degrees between its direction
  (head -> tail) in B and in B', both in their heading frames.
* ``mean_deg`` = d_B: the mean of ``per_bone_deg`` over the scored bones.
* ``rotation_deg``: the full orientation difference of each bone's frame
  (geodesic angle, including twist about the bone), a secondary figure.

Scored bones: those at least ``min_bone_length_m`` (5 cm) long and not fingers (names holding
one of ``excluded_fragments``). CMU files have ~6 mm bones whose direction means nothing, and
finger bones (3-5.5 cm) that the data's providers call noisy and that a video at
sports-analysis resolution does not resolve; unscored bones are NaN in the per-bone arrays.
Paper symbol: d_B -> ``posture_error_deg``.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from .rotations import matrix_angle_rad, vector_angle_rad
from .skeleton import forward_kinematics


@dataclass(frozen=True, kw_only=True)
class PostureError:
    bone_names: tuple
    per_bone_deg: np.ndarray  # (F, J), NaN for unscored bones
    mean_deg: np.ndarray  # (F,) d_B
    rotation_deg: np.ndarray  # (F, J), NaN for unscored bones
    facing_diff_deg: np.ndarray  # (F,)
    scored: np.ndarray  # (J,) bool


def heading_yaw_rad(world_pose, left_index, right_index, up=(0.0, 0.0, 1.0)):
    """(F,) yaw of each posture's forward axis (left x up) about +Z, from +X towards +Y."""
    left = world_pose.joint_xyz_m[:, left_index] - world_pose.joint_xyz_m[:, right_index]
    up = np.asarray(up, dtype=float)
    forward = np.cross(left, up)
    return np.arctan2(forward[:, 1], forward[:, 0])


def _unyaw(vectors, yaw):
    """Rotate (F, J, 3) vectors by -yaw (F,) about +Z."""
    c, s = np.cos(-yaw)[:, None], np.sin(-yaw)[:, None]
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x - s * y, s * x + c * y, vectors[..., 2]], axis=-1)


def scored_bones(skeleton, min_bone_length_m=0.05, excluded_fragments=("Finger", "Thumb", "Index")):
    """(J,) bool: the bones d_B averages over (see the module docstring)."""
    return (skeleton.bone_lengths_m() >= min_bone_length_m) & np.array(
        [not any(f in name for f in excluded_fragments) for name in skeleton.joint_names])


def pairwise_posture_error_deg(skeleton, reference, performer, left_joint="LeftUpLeg", right_joint="RightUpLeg",
                               **scoring):
    """(performer frames, reference frames) d_B of every pair of frames, both in their heading frames."""
    li, ri = skeleton.index(left_joint), skeleton.index(right_joint)
    scored = scored_bones(skeleton, **scoring)
    dirs = []
    for seq in (performer, reference):
        fk = forward_kinematics(skeleton, seq)
        dirs.append(_unyaw(fk.bone_directions, heading_yaw_rad(fk, li, ri))[:, scored])
    cos = np.clip(np.einsum("ajc,bjc->abj", dirs[0], dirs[1]), -1.0, 1.0)
    return np.degrees(np.arccos(cos)).mean(axis=2)


def posture_error_deg(skeleton, reference, performer, left_joint="LeftUpLeg", right_joint="RightUpLeg",
                      min_bone_length_m=0.05, excluded_fragments=("Finger", "Thumb", "Index")):
    """d_B and its per-bone parts for frame-aligned reference and performer postures (same skeleton)."""
    if reference.n_frames != performer.n_frames:
        raise ParameterError(f"`reference` has {reference.n_frames} frames but `performer` {performer.n_frames}: "
                             "pass frame-aligned postures (the reference at C(t') for each video frame t').")
    li, ri = skeleton.index(left_joint), skeleton.index(right_joint)
    fk_ref = forward_kinematics(skeleton, reference)
    fk_perf = forward_kinematics(skeleton, performer)
    yaw_ref = heading_yaw_rad(fk_ref, li, ri)
    yaw_perf = heading_yaw_rad(fk_perf, li, ri)
    d_ref = _unyaw(fk_ref.bone_directions, yaw_ref)
    d_perf = _unyaw(fk_perf.bone_directions, yaw_perf)
    scored = scored_bones(skeleton, min_bone_length_m, excluded_fragments)
    per_bone = np.degrees(vector_angle_rad(d_ref, d_perf))
    per_bone[:, ~scored] = np.nan
    r_ref = _unyaw_matrices(fk_ref.rotation_matrices, yaw_ref)
    r_perf = _unyaw_matrices(fk_perf.rotation_matrices, yaw_perf)
    rotation = np.degrees(matrix_angle_rad(r_ref, r_perf))
    rotation[:, ~scored] = np.nan
    facing = np.degrees(np.angle(np.exp(1j * (yaw_perf - yaw_ref))))
    return PostureError(bone_names=skeleton.joint_names, per_bone_deg=per_bone, mean_deg=np.nanmean(per_bone, axis=1),
                        rotation_deg=rotation, facing_diff_deg=facing, scored=scored)


def _unyaw_matrices(rotations, yaw):
    c, s = np.cos(-yaw), np.sin(-yaw)
    rz = np.zeros((len(yaw), 3, 3))
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
    return rz[:, None] @ rotations
