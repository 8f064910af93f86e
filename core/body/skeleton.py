"""Skeletons, posture sequences and vectorised forward kinematics.

Conventions
-----------
* World frame: right-handed, metres. The Blender adapter uses Blender world
  coordinates (Z up) unchanged.
* A joint is the head of a bone. Its rest frame is the bone's rest orientation;
  the bone points along the +Y axis of that frame (Blender's bone convention),
  so ``rest_tail_offsets_m[j]`` is ``(0, length, 0)`` for skeletons that came
  from Blender.
* ``rest_offsets_m[j]``: head of joint j relative to the head of its parent, in
  the parent's rest frame. For the root it is the root's rest position in world.
* ``rest_rotations_wxyz[j]``: rest frame of j relative to the parent's rest frame
  (for the root: relative to world).
* A posture is the root's world position plus one local rotation per joint,
  relative to the joint's rest frame (Blender's pose-bone ``rotation_quaternion``).

Forward kinematics, per joint j with parent p, all frames at once::

    R_world[j] = R_world[p] @ R_rest[j] @ R_pose[j]
    x_world[j] = x_world[p] + R_world[p] @ rest_offset[j]

with the root at ``R_world[0] = R_rest[0] @ R_pose[0]`` and
``x_world[0] = root_translation_m``.
"""

from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError, SkeletonMismatchError
from .rotations import matrix_to_quat, quat_canonical, quat_normalize, quat_to_matrix


@dataclass(frozen=True)
class Skeleton:
    """A joint hierarchy at rest. Joints are stored parents-first."""

    joint_names: tuple
    parent_indices: np.ndarray  # (J,) int, -1 for the root
    rest_offsets_m: np.ndarray  # (J, 3)
    rest_rotations_wxyz: np.ndarray  # (J, 4)
    rest_tail_offsets_m: np.ndarray  # (J, 3), in the joint's own rest frame

    def __post_init__(self):
        names = tuple(str(n) for n in self.joint_names)
        n = len(names)
        object.__setattr__(self, "joint_names", names)
        parents = np.asarray(self.parent_indices, dtype=int).reshape(-1)
        offsets = np.asarray(self.rest_offsets_m, dtype=float)
        rots = np.asarray(self.rest_rotations_wxyz, dtype=float)
        tails = np.asarray(self.rest_tail_offsets_m, dtype=float)
        if n == 0:
            raise ParameterError("`joint_names` is empty: a skeleton needs at least one joint.")
        if len(set(names)) != n:
            dup = sorted({x for x in names if names.count(x) > 1})
            raise ParameterError(f"`joint_names` has duplicates: {dup}.")
        for arr, name, shape in ((parents, "parent_indices", (n,)), (offsets, "rest_offsets_m", (n, 3)),
                                 (rots, "rest_rotations_wxyz", (n, 4)), (tails, "rest_tail_offsets_m", (n, 3))):
            if arr.shape != shape:
                raise ParameterError(f"`{name}` must have shape {shape}, got {arr.shape}.")
        if parents[0] != -1 or np.any(parents[1:] < 0):
            raise ParameterError("`parent_indices`: joint 0 must be the only root (parent -1).")
        if np.any(parents[1:] >= np.arange(1, n)):
            raise ParameterError("`parent_indices`: every parent must come before its child.")
        for arr in (parents, offsets, tails):
            arr.setflags(write=False)
        rots = quat_normalize(rots)
        rots.setflags(write=False)
        object.__setattr__(self, "parent_indices", parents)
        object.__setattr__(self, "rest_offsets_m", offsets)
        object.__setattr__(self, "rest_rotations_wxyz", rots)
        object.__setattr__(self, "rest_tail_offsets_m", tails)

    @property
    def n_joints(self):
        return len(self.joint_names)

    def index(self, name):
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise SkeletonMismatchError(f"joint '{name}' is not in the skeleton ({self.n_joints} joints).") from None

    def children(self, j):
        return [int(c) for c in np.nonzero(self.parent_indices == j)[0]]

    def bone_lengths_m(self):
        return np.linalg.norm(self.rest_tail_offsets_m, axis=1)

    def rest_posture(self, n_frames=1):
        return PostureSequence(
            root_translation_m=np.tile(self.rest_offsets_m[0], (n_frames, 1)),
            local_rotations_wxyz=np.tile([1.0, 0.0, 0.0, 0.0], (n_frames, self.n_joints, 1)),
        )


@dataclass(frozen=True)
class PostureSequence:
    """F postures of one skeleton: root world position and local joint rotations."""

    root_translation_m: np.ndarray  # (F, 3)
    local_rotations_wxyz: np.ndarray  # (F, J, 4)
    fps: float = 30.0
    start_frame: int = field(default=0)

    def __post_init__(self):
        root = np.asarray(self.root_translation_m, dtype=float)
        rots = np.asarray(self.local_rotations_wxyz, dtype=float)
        if root.ndim != 2 or root.shape[1] != 3:
            raise ParameterError(f"`root_translation_m` must have shape (F, 3), got {root.shape}.")
        if rots.ndim != 3 or rots.shape[2] != 4 or rots.shape[0] != root.shape[0]:
            raise ParameterError(
                f"`local_rotations_wxyz` must have shape (F, J, 4) with F = {root.shape[0]}, got {rots.shape}.")
        if not (np.isfinite(root).all() and np.isfinite(rots).all()):
            raise ParameterError("posture arrays contain NaN or infinite values.")
        if not self.fps > 0:
            raise ParameterError(f"`fps` must be positive, got {self.fps}.")
        rots = quat_normalize(rots)
        root.setflags(write=False)
        rots.setflags(write=False)
        object.__setattr__(self, "root_translation_m", root)
        object.__setattr__(self, "local_rotations_wxyz", rots)

    @property
    def n_frames(self):
        return self.root_translation_m.shape[0]

    @property
    def n_joints(self):
        return self.local_rotations_wxyz.shape[1]

    def select(self, frames):
        frames = np.asarray(frames, dtype=int)
        return PostureSequence(self.root_translation_m[frames], self.local_rotations_wxyz[frames], self.fps,
                               self.start_frame)


@dataclass(frozen=True)
class WorldPose:
    """Result of forward kinematics for F frames."""

    joint_xyz_m: np.ndarray  # (F, J, 3) joint heads
    tail_xyz_m: np.ndarray  # (F, J, 3) bone tails
    rotation_matrices: np.ndarray  # (F, J, 3, 3) world orientation of each joint frame

    @property
    def bone_directions(self):
        """(F, J, 3) unit vectors head -> tail (zero-length bones give zeros)."""
        d = self.tail_xyz_m - self.joint_xyz_m
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        return np.divide(d, n, out=np.zeros_like(d), where=n > 0)


def forward_kinematics(skeleton, postures):
    """World joint positions and orientations for every frame; loops over joints only."""
    if postures.n_joints != skeleton.n_joints:
        raise SkeletonMismatchError(
            f"postures have {postures.n_joints} joints but the skeleton has {skeleton.n_joints}.")
    n_frames = postures.n_frames
    n_joints = skeleton.n_joints
    pose_r = quat_to_matrix(postures.local_rotations_wxyz)  # (F, J, 3, 3)
    rest_r = quat_to_matrix(skeleton.rest_rotations_wxyz)  # (J, 3, 3)
    local_r = rest_r @ pose_r  # matmul broadcasting: einsum was the FK's main cost
    world_r = np.empty((n_frames, n_joints, 3, 3))
    world_x = np.empty((n_frames, n_joints, 3))
    world_r[:, 0] = local_r[:, 0]
    world_x[:, 0] = postures.root_translation_m
    parents = skeleton.parent_indices
    offsets = skeleton.rest_offsets_m
    for j in range(1, n_joints):
        p = parents[j]
        world_r[:, j] = world_r[:, p] @ local_r[:, j]
        world_x[:, j] = world_x[:, p] + world_r[:, p] @ offsets[j]
    tails = world_x + (world_r @ skeleton.rest_tail_offsets_m[:, :, None])[..., 0]
    return WorldPose(world_x, tails, world_r)


def rest_world_rotations(skeleton):
    """(J, 3, 3) world orientation of each joint frame at rest."""
    return forward_kinematics(skeleton, skeleton.rest_posture(1)).rotation_matrices[0]


def local_rotations_from_world(skeleton, world_rotations):
    """Inverse of the rotation part of FK: (F, J, 3, 3) world frames -> (F, J, 4) local wxyz."""
    world_rotations = np.asarray(world_rotations, dtype=float)
    rest_r = quat_to_matrix(skeleton.rest_rotations_wxyz)
    n_frames = world_rotations.shape[0]
    parent_frame = np.empty_like(world_rotations)
    parent_frame[:, 0] = rest_r[0]
    p = skeleton.parent_indices[1:]
    parent_frame[:, 1:] = np.einsum("fjab,jbc->fjac", world_rotations[:, p], rest_r[1:])
    local = np.einsum("fjba,fjbc->fjac", parent_frame, world_rotations)
    q = matrix_to_quat(local.reshape(-1, 3, 3)).reshape(n_frames, skeleton.n_joints, 4)
    return quat_canonical(q)


# Spellings of CMU joints that differ between CMU BVH files and rigs made for them (MPFB2's CMU rig).
CMU_NAME_ALIASES = {
    "LeftHandFinger1": ("LeftHandIndex1",),
    "RightHandFinger1": ("RightHandIndex1",),
    "LeftHandIndex1": ("LeftHandFinger1",),
    "RightHandIndex1": ("RightHandFinger1",),
}


def match_joint_names(skeleton, required_names, aliases=None, what="body model"):
    """Map each required name to a joint index of ``skeleton``, or raise naming every missing joint.

    ``aliases`` maps a required name to alternative spellings accepted in the skeleton.
    """
    aliases = aliases or {}
    lookup = {n: i for i, n in enumerate(skeleton.joint_names)}
    mapping = {}
    missing = []
    for name in required_names:
        for candidate in (name, *aliases.get(name, ())):
            if candidate in lookup:
                mapping[name] = lookup[candidate]
                break
        else:
            missing.append(name)
    if missing:
        raise SkeletonMismatchError(
            f"the skeleton lacks {len(missing)} joint(s) that the {what} needs: {', '.join(missing)}. "
            f"Skeleton joints: {', '.join(skeleton.joint_names)}.")
    return mapping


def skeleton_from_rest_points(joint_names, parent_indices, heads_m, tails_m, z_hint=(0.0, -1.0, 0.0)):
    """A skeleton from world rest head/tail points, bone frames as Blender builds them.

    Each joint frame has +Y along head -> tail and +Z as close to ``z_hint`` as
    the bone direction allows (the bone "roll"); X completes a right-handed frame.
    """
    heads = np.asarray(heads_m, dtype=float)
    tails = np.asarray(tails_m, dtype=float)
    parents = np.asarray(parent_indices, dtype=int)
    n = len(joint_names)
    if heads.shape != (n, 3) or tails.shape != (n, 3):
        raise ParameterError(f"`heads_m` and `tails_m` must have shape ({n}, 3).")
    hint = np.asarray(z_hint, dtype=float)
    world_r = np.empty((n, 3, 3))
    lengths = np.linalg.norm(tails - heads, axis=1)
    if np.any(lengths < 1e-9):
        bad = [joint_names[j] for j in np.nonzero(lengths < 1e-9)[0]]
        raise ParameterError(f"`tails_m`: zero-length bones {bad}.")
    for j in range(n):
        y = (tails[j] - heads[j]) / lengths[j]
        z = hint - y * (hint @ y)
        if np.linalg.norm(z) < 1e-6:
            alt = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
            z = alt - y * (alt @ y)
        z /= np.linalg.norm(z)
        world_r[j] = np.column_stack([np.cross(y, z), y, z])
    tails_local = np.column_stack([np.zeros(n), lengths, np.zeros(n)])
    return skeleton_from_rest_frames(joint_names, parents, heads, world_r, tails_local)


def skeleton_from_rest_frames(joint_names, parent_indices, heads_m, world_rotations, tail_offsets_m):
    """A skeleton from world rest heads (J, 3) and world rest frames (J, 3, 3); tails in each joint's frame."""
    heads = np.asarray(heads_m, dtype=float)
    world_r = np.asarray(world_rotations, dtype=float)
    parents = np.asarray(parent_indices, dtype=int)
    n = len(joint_names)
    offsets = np.empty((n, 3))
    local_r = np.empty((n, 3, 3))
    offsets[0] = heads[0]
    local_r[0] = world_r[0]
    for j in range(1, n):
        p = parents[j]
        offsets[j] = world_r[p].T @ (heads[j] - heads[p])
        local_r[j] = world_r[p].T @ world_r[j]
    return Skeleton(tuple(joint_names), parents, offsets, matrix_to_quat(local_r), tail_offsets_m)


def rotate_skeleton(skeleton, postures, rotation, translation_m=(0.0, 0.0, 0.0)):
    """Express a skeleton and its postures in a world rotated by ``rotation`` (3x3) and shifted.

    Local joint rotations are unchanged; the root's rest frame and position carry the change.
    """
    rot = np.asarray(rotation, dtype=float)
    shift = np.asarray(translation_m, dtype=float)
    rest_r = quat_to_matrix(skeleton.rest_rotations_wxyz)
    rest_r[0] = rot @ rest_r[0]
    offsets = np.array(skeleton.rest_offsets_m)
    offsets[0] = rot @ offsets[0] + shift
    new_skeleton = Skeleton(skeleton.joint_names, skeleton.parent_indices, offsets, matrix_to_quat(rest_r),
                            skeleton.rest_tail_offsets_m)
    root = postures.root_translation_m @ rot.T + shift
    return new_skeleton, PostureSequence(root, postures.local_rotations_wxyz, postures.fps, postures.start_frame)


# Blender world (Z up, facing -Y) -> BVH convention (Y up, facing +Z); Blender's BVH importer undoes it.
BLENDER_TO_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def facing_azimuth_rad(skeleton, postures, left_joint="LeftUpLeg", right_joint="RightUpLeg"):
    """The motion's front: azimuth (radians, from +X towards +Y about the world vertical +Z) of the direction
    the hips face, (left hip - right hip) x up, as the circular mean over the frames.

    Recorded motions face wherever the capture room's axes put them (CMU 63_01, the golf swing, faces +X;
    124_01, the baseball swing, about -150 deg), not Blender's -Y, so cameras placed "from the front" use this.
    """
    missing = [n for n in (left_joint, right_joint) if n not in skeleton.joint_names]
    if missing:
        raise ParameterError(f"the skeleton has no joint {missing[0]!r} to tell its front from (`left_joint`, "
                             f"`right_joint`).")
    x = forward_kinematics(skeleton, postures).joint_xyz_m
    across = x[:, skeleton.index(left_joint)] - x[:, skeleton.index(right_joint)]
    front = np.cross(across, [0.0, 0.0, 1.0])[:, :2]
    ok = np.linalg.norm(front, axis=1) > 1e-9
    if not ok.any():
        raise ParameterError(f"the hips ({left_joint!r}, {right_joint!r}) are vertical in every frame: no front.")
    az = np.arctan2(front[ok, 1], front[ok, 0])
    return float(np.arctan2(np.sin(az).mean(), np.cos(az).mean()))


def yaw_matrix(yaw_rad):
    """Rotation about the world vertical (+Z) by ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform_postures(skeleton, postures, rotation, translation_m, pivot_m=(0.0, 0.0, 0.0)):
    """T(B): the whole body turned by ``rotation`` (3x3) about ``pivot_m`` and shifted by ``translation_m``.

    The skeleton is unchanged: the root's local rotation and position carry the transform.
    """
    rot = np.asarray(rotation, dtype=float)
    pivot = np.asarray(pivot_m, dtype=float)
    rest0 = quat_to_matrix(skeleton.rest_rotations_wxyz[0])
    local0 = quat_to_matrix(postures.local_rotations_wxyz[:, 0])
    new0 = rest0.T @ rot @ rest0 @ local0
    rots = np.array(postures.local_rotations_wxyz)
    rots[:, 0] = matrix_to_quat(new0)
    root = (postures.root_translation_m - pivot) @ rot.T + pivot + np.asarray(translation_m, dtype=float)
    return PostureSequence(root, rots, postures.fps, postures.start_frame)


def resample_postures(postures, n_frames):
    """The same motion sampled at ``n_frames`` evenly spaced times (slerp for rotations, linear for the root)."""
    if n_frames < 1:
        raise ParameterError(f"`n_frames` must be at least 1, got {n_frames}.")
    fps = postures.fps * (n_frames - 1) / max(postures.n_frames - 1, 1) if n_frames > 1 else postures.fps
    return sample_postures(postures, np.linspace(0.0, postures.n_frames - 1, n_frames), fps)


def sample_postures(postures, frame_times, fps=None):
    """The motion at fractional frame indices ``frame_times`` (slerp for rotations, linear for the root), as a
    PostureSequence at ``fps`` (default: the source's)."""
    from scipy.spatial.transform import Rotation, Slerp
    dst = np.asarray(frame_times, dtype=float)
    if dst.ndim != 1 or len(dst) == 0 or not np.all(np.isfinite(dst)):
        raise ParameterError("`frame_times` must be a non-empty 1-D array of finite frame indices.")
    if dst.min() < 0 or dst.max() > postures.n_frames - 1:
        raise ParameterError(f"`frame_times` must lie in [0, {postures.n_frames - 1}], got "
                             f"[{dst.min():g}, {dst.max():g}].")
    src = np.arange(postures.n_frames, dtype=float)
    root = np.stack([np.interp(dst, src, postures.root_translation_m[:, c]) for c in range(3)], axis=1)
    rots = np.empty((len(dst), postures.n_joints, 4))
    for j in range(postures.n_joints):
        if postures.n_frames == 1:
            rots[:, j] = postures.local_rotations_wxyz[0, j]
            continue
        slerp = Slerp(src, Rotation.from_quat(postures.local_rotations_wxyz[:, j], scalar_first=True))
        rots[:, j] = slerp(dst).as_quat(scalar_first=True)
    return PostureSequence(root, rots, postures.fps if fps is None else fps, postures.start_frame)
