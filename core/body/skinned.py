"""One skinned body mesh per character, for what an animator opens (result.blend, FBX, GLB).

The solver works on rigid parts (``BodyModel``); a viewer wants one mesh that bends at the joints. This module
gives its arrays, bpy-free: vertices at the skeleton's rest pose in world metres (the armature's own frame, an
armature being built at the world origin), triangles, and skin weights per skeleton joint. The MPFB2 body keeps
its full resolution and MPFB's smooth weights, mapped onto the skeleton's joint names; a skeleton the MPFB2 body
cannot bind gets the mannequin's capsules joined into one mesh, each vertex fully on its part's joint.
"""

import logging
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError, SkeletonMismatchError
from .asset import default_body_asset_path
from .model import mannequin
from .mpfb2 import fit_to_skeleton
from .skeleton import forward_kinematics

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SkinnedBody:
    """A triangle mesh at the skeleton's rest pose with linear-blend skin weights per joint."""

    name: str  # "mpfb2" or "mannequin"
    vertices_m: np.ndarray  # (V, 3) world metres at the skeleton's rest pose
    triangles: np.ndarray  # (T, 3) int32, outward, counter-clockwise
    bone_weights: dict  # {joint name: ((n,) int32 vertex indices, (n,) float64 weights > 0)}; rows sum to 1

    def weight_matrix(self, joint_names):
        """(V, J) dense weights over ``joint_names`` (joints without weights give zero columns)."""
        w = np.zeros((len(self.vertices_m), len(joint_names)))
        for j, name in enumerate(joint_names):
            if name in self.bone_weights:
                idx, val = self.bone_weights[name]
                w[idx, j] = val
        return w

    def posed_vertices(self, skeleton, world_pose, frame=0):
        """(V, 3) world vertices by linear blend skinning for one frame of ``world_pose`` (FK of ``skeleton``)."""
        rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
        r0, x0 = rest.rotation_matrices[0], rest.joint_xyz_m[0]
        r, x = world_pose.rotation_matrices[frame], world_pose.joint_xyz_m[frame]
        out = np.zeros_like(self.vertices_m)
        for name, (idx, val) in self.bone_weights.items():
            j = skeleton.index(name)
            moved = (self.vertices_m[idx] - x0[j]) @ (r[j] @ r0[j].T).T + x[j]
            out[idx] += val[:, None] * moved
        return out


def _from_dense(name, vertices, triangles, weights, joint_names):
    if not np.allclose(weights.sum(axis=1), 1.0, atol=1e-9):
        raise ParameterError(f"the {name} body's skin weights do not sum to 1 on every vertex.")
    groups = {}
    for j, joint in enumerate(joint_names):
        idx = np.nonzero(weights[:, j] > 0)[0]
        if len(idx):
            groups[joint] = (idx.astype(np.int32), weights[idx, j])
    return SkinnedBody(name, np.asarray(vertices, dtype=np.float64), np.asarray(triangles, dtype=np.int32), groups)


def mpfb2_skinned_body(skeleton, source=None, up_world=(0.0, 0.0, 1.0)):
    """The full MPFB2 mesh fitted to ``skeleton``'s rest pose (``mpfb2.fit_to_skeleton``), weights on its joints.

    ``source``: the MPFB2 data directory or a body asset; default the shipped asset. SkeletonMismatchError when
    the skeleton lacks a CMU joint the body needs.
    """
    source = default_body_asset_path() if source is None else source
    mesh, mapping, verts_rest = fit_to_skeleton(skeleton, source, up_world)
    weights = np.zeros((len(verts_rest), skeleton.n_joints))
    for b, bone in enumerate(mesh.bone_names):
        weights[:, mapping[bone]] += mesh.weights[:, b]
    return _from_dense("mpfb2", verts_rest, mesh.triangles, weights, skeleton.joint_names)


def rigid_skinned_body(body, skeleton):
    """A part body (``BodyModel``) joined into one mesh at the rest pose, each vertex fully on its part's joint."""
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    joint = body.part_joint_indices[body.vertex_part]
    verts = (np.einsum("vab,vb->va", rest.rotation_matrices[0, joint], body.vertices_local_m)
             + rest.joint_xyz_m[0, joint])
    weights = np.zeros((len(verts), skeleton.n_joints))
    weights[np.arange(len(verts)), joint] = 1.0
    return _from_dense(body.name, verts, body.triangles, weights, skeleton.joint_names)


def skinned_body(skeleton, source=None):
    """The MPFB2 body where ``skeleton`` binds (CMU joint names), else the mannequin joined into one mesh."""
    try:
        return mpfb2_skinned_body(skeleton, source)
    except SkeletonMismatchError as exc:
        logger.info("skinned body: the MPFB2 body does not bind (%s); using the mannequin", exc)
        return rigid_skinned_body(mannequin(skeleton), skeleton)
