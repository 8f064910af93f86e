"""Two-bone inverse kinematics on posture sequences (an arm or a leg brought to a target, frame by frame).

World frames as in ``skeleton`` (FK: R_world[j] = R_world[p] @ R_rest[j] @ R_pose[j]). The chain root (shoulder or
hip) stays where it is; the middle joint (elbow or knee) stays in the plane through the root, the target and its
current place (the pole), so the limb bends the way it already bent.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from .rotations import matrix_to_quat, quat_canonical, quat_to_matrix


def min_rotation(a, b):
    """(..., 3, 3) the smallest rotations taking directions ``a`` to ``b`` (both (..., 3))."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.arctan2(s[..., 0], np.sum(a * b, axis=-1))
    unit = np.divide(axis, s, out=np.zeros_like(axis), where=s > 1e-12)
    rv = unit * angle[..., None]
    return Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(a.shape[:-1] + (3, 3))


def two_bone_ik(world_x, world_r, chain, target_m, frames):
    """Bring joint ``chain[2]``'s head to ``target_m`` (F', 3) on ``frames`` by turning ``chain[0]`` and ``chain[1]``;
    modifies ``world_x`` (F, J, 3) and ``world_r`` (F, J, 3, 3) in place for the chain's joints and every
    descendant the caller lists in ``chain[3:]`` (moved rigidly with ``chain[1]``). Unreachable targets are
    approached as far as the limb reaches."""
    root, mid, end = chain[:3]
    s, e, w = world_x[frames, root], world_x[frames, mid], world_x[frames, end]
    a = np.linalg.norm(e - s, axis=-1)
    b = np.linalg.norm(w - e, axis=-1)
    to_t = target_m - s
    d = np.clip(np.linalg.norm(to_t, axis=-1), np.abs(a - b) + 1e-6, a + b - 1e-6)
    u = to_t / np.linalg.norm(to_t, axis=-1, keepdims=True)
    pole = (e - s) - u * np.sum((e - s) * u, axis=-1, keepdims=True)
    pole /= np.maximum(np.linalg.norm(pole, axis=-1, keepdims=True), 1e-12)
    cos_a = np.clip((a ** 2 + d ** 2 - b ** 2) / (2 * a * d), -1.0, 1.0)
    e_new = s + a[:, None] * (u * cos_a[:, None] + pole * np.sqrt(1 - cos_a ** 2)[:, None])
    r1 = min_rotation(e - s, e_new - s)
    w1 = e_new + np.einsum("fab,fb->fa", r1, w - e)
    r2 = min_rotation(w1 - e_new, s + u * d[:, None] - e_new) @ r1
    world_r[frames, root] = r1 @ world_r[frames, root]
    world_x[frames, mid] = e_new
    for j in chain[1:]:
        if j == mid:
            world_r[frames, j] = r2 @ world_r[frames, j]
            continue
        world_x[frames, j] = e_new + np.einsum("fab,fb->fa", r2, world_x[frames, j] - e)
        world_r[frames, j] = r2 @ world_r[frames, j]


def local_from_world(skeleton, world_r, joints):
    """(F, len(joints), 4) local rotations (wxyz) of ``joints`` from world frames (F, J, 3, 3)."""
    rest_r = quat_to_matrix(skeleton.rest_rotations_wxyz)
    out = []
    for j in joints:
        p = skeleton.parent_indices[j]
        parent = rest_r[j] if p < 0 else world_r[:, p] @ rest_r[j]
        out.append(matrix_to_quat(np.swapaxes(parent, -1, -2) @ world_r[:, j]))
    return quat_canonical(np.stack(out, axis=1))
