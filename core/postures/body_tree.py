"""The body as a tree of BP nodes (stage 3): meshes, offsets, postures, and what BP and the descent share.

A chosen subset of skeleton joints (``CMU_BP_JOINTS``) are the nodes; every other joint moves
rigidly with its nearest BP ancestor, keeping its local rotation of the initial posture, and its
body parts become part of that node's mesh. Node poses are world rotations (K, 3, 3) and joint
positions (K, 3) in metres.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..imaging.raster import covered_pixels, mask_from_pixels
from ..body.rotations import cross3, matrix_to_quat, quat_to_matrix, quat_to_rotvec
from ..body.skeleton import PostureSequence, forward_kinematics, local_rotations_from_world

CMU_BP_JOINTS = ("Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftUpLeg", "LeftLeg", "LeftFoot",
                 "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "LeftArm", "LeftForeArm",
                 "LeftHand", "RightArm", "RightForeArm", "RightHand")


class BodyTree:
    """BP nodes of a skeleton, their meshes and constant offsets, from an initial posture."""

    def __init__(self, skeleton, body, initial, joints=CMU_BP_JOINTS):
        names = [j for j in joints if j in skeleton.joint_names]
        if not names or skeleton.joint_names[0] not in names:
            raise ParameterError(f"`joints` must include the root '{skeleton.joint_names[0]}'.")
        self.skeleton, self.body, self.initial = skeleton, body, initial
        self.nodes = tuple(skeleton.index(n) for n in names)
        node_of = {j: k for k, j in enumerate(self.nodes)}
        owner = np.empty(skeleton.n_joints, dtype=int)  # BP node that carries each joint
        for j in range(skeleton.n_joints):
            owner[j] = node_of[j] if j in node_of else owner[skeleton.parent_indices[j]]
        self.owner = owner
        self.parents = np.array([-1 if k == 0 else owner[skeleton.parent_indices[j]] for k, j in enumerate(self.nodes)])
        fk = forward_kinematics(skeleton, initial)
        self._world0 = fk.rotation_matrices[0]
        self._rest_local0 = quat_to_matrix(skeleton.rest_rotations_wxyz) @ quat_to_matrix(
            initial.local_rotations_wxyz[0])  # rest @ initial local rotation, per joint
        self.r0 = fk.rotation_matrices[0, list(self.nodes)]
        self.x0 = fk.joint_xyz_m[0, list(self.nodes)]
        # Child joint offsets in the parent node's frame, and the constant rotation between them.
        local0 = quat_to_matrix(initial.local_rotations_wxyz[0])
        self.offset = np.zeros((len(self.nodes), 3))
        self.fixed = np.tile(np.eye(3), (len(self.nodes), 1, 1))
        for k, p in enumerate(self.parents):
            if p >= 0:
                self.offset[k] = self.r0[p].T @ (self.x0[k] - self.x0[p])
                self.fixed[k] = self.r0[p].T @ self.r0[k] @ local0[self.nodes[k]].T
        verts0 = body.posed_vertices(fk, 0)
        self.meshes = []
        for k in range(len(self.nodes)):
            parts = [p for p in range(body.n_parts) if owner[body.part_joint_indices[p]] == k]
            vs, ts, n = [], [], 0
            for p in parts:
                local, tris = body.part_vertices(p)
                world = verts0[body.vertex_part == p]
                vs.append((world - self.x0[k]) @ self.r0[k])
                ts.append(tris + n)
                n += len(local)
            self.meshes.append((np.vstack(vs) if vs else np.zeros((0, 3)),
                                np.vstack(ts) if ts else np.zeros((0, 3), dtype=int)))
        self.children = [np.nonzero(self.parents == k)[0] for k in range(len(self.nodes))]
        # Unit segment direction in the node frame (its one BP child's joint, or a leaf's bone tail); None
        # for nodes with several BP children.
        self.segment_axis = []
        for k in range(len(self.nodes)):
            kids = self.children[k]
            end = (self.offset[kids[0]] if len(kids) == 1 else
                   skeleton.rest_tail_offsets_m[self.nodes[k]] if len(kids) == 0 else None)
            ok = end is not None and np.linalg.norm(end) > 1e-9
            self.segment_axis.append(end / np.linalg.norm(end) if ok else None)
        self.descendants = []
        for k in range(len(self.nodes)):
            out, stack = [], list(self.children[k])
            while stack:
                d = stack.pop()
                out.append(int(d))
                stack.extend(self.children[d])
            self.descendants.append(out)

    def world_vertices(self, k, rotation, position):
        return self.meshes[k][0] @ rotation.T + position

    def combined_mesh(self, nodes, rotations, positions, frame=None):
        """One (vertices, triangles) mesh of ``nodes`` at their poses; vertices in world, or in the frame
        ``frame`` = (R, x) when given."""
        vs, ts, off = [], [], 0
        for j in nodes:
            v = self.world_vertices(j, rotations[j], positions[j])
            if frame is not None:
                v = (v - frame[1]) @ frame[0]
            vs.append(v)
            ts.append(self.meshes[j][1] + off)
            off += len(v)
        if not vs:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=int)
        return np.vstack(vs), np.vstack(ts)

    def posture(self, rotations, positions):
        """A one-frame PostureSequence with the nodes at (rotations (K,3,3), root position) and every other
        joint at its initial local rotation."""
        sk = self.skeleton
        world = np.array(self._world0)
        node_of = {j: k for k, j in enumerate(self.nodes)}
        for j in range(sk.n_joints):
            if j in node_of:
                world[j] = rotations[node_of[j]]
            else:
                p = sk.parent_indices[j]
                world[j] = world[p] @ self._rest_local0[j]
        local = local_rotations_from_world(sk, world[None])
        return PostureSequence(positions[0][None], local, self.initial.fps, 0)


def segment_axes(tree, k, est_r, est_x, camera_centre):
    """(3, 3) rows: the viewing ray through node k's joint, across segment and ray, the segment; or None."""
    if tree.segment_axis[k] is None:
        return None
    seg = est_r[k] @ tree.segment_axis[k]
    ray = est_x[k] - camera_centre
    ray /= np.linalg.norm(ray)
    across = cross3(seg, ray)
    n = np.linalg.norm(across)
    if n < 1e-6:  # segment along the ray
        return None
    return np.stack([ray, across / n, seg])


PRIOR_SHAPES = ("gaussian", "cauchy")


def prior_log_density(turn_rad, prior_rad, shape):
    """Log prior (up to a constant) of turns of ``turn_rad`` from the initial posture: "gaussian"
    -u^2 / 2, "cauchy" -log(1 + u^2 / 2), u = turn / prior. The two agree for small turns; the Cauchy one
    lets strong silhouette evidence move a part far (a 50 deg turn at prior 10 deg costs 2.6, not 12.5)."""
    u2 = (np.asarray(turn_rad) / prior_rad) ** 2
    return -np.log1p(0.5 * u2) if shape == "cauchy" else -0.5 * u2


MIN_SWING_RAY_ANGLE_DEG = 15.0


@dataclass(frozen=True)
class ImageSwing:
    """How the prior weighs a segment's swing in the image (its turn about the viewing ray through its joint,
    which the silhouette sees) against its turns in depth and about itself (which one view hardly sees): the
    swing's part of the turn counts ``1 / factor`` as much. ``est_x`` (K, 3) the nodes' joints, m."""

    est_x: np.ndarray
    camera_centre_m: np.ndarray
    factor: float


def image_swing(bp_params, est_x, camera):
    """The prior's ``ImageSwing`` for BPParams ``bp_params`` at joints ``est_x``, or None when it has none."""
    if bp_params.prior_image_factor == 1.0:
        return None
    return ImageSwing(est_x=est_x, camera_centre_m=camera.center_world_m, factor=bp_params.prior_image_factor)


def image_swing_axes(tree, k, est_r, image):
    """(3, 3) rows mapping a world turn of node k to its weighted components (swing in the image / factor, in
    depth, about the segment), or None where the weighting changes nothing (no ``image``, a factor of 1, a node
    without one segment)."""
    axes = None if image is None or image.factor == 1.0 else segment_axes(tree, k, est_r, image.est_x,
                                                                         image.camera_centre_m)
    # A segment within ~15 deg of the ray has no well-defined swing in the image: the plain prior.
    if axes is None or abs(float(axes[0] @ axes[2])) > np.cos(np.radians(MIN_SWING_RAY_ANGLE_DEG)):
        return None
    # The axes are not orthogonal (the segment is not across the ray): a turn's components along them are
    # its coordinates in that basis.
    return np.diag([1.0 / image.factor, 1.0, 1.0]) @ np.linalg.inv(axes).T


def turn_log_prior(tree, k, est_r, new_r, prior_rad, shape, image=None):
    """(P,) log of the prior (``prior_log_density``) on node k's rotations ``new_r`` (P, 3, 3): their turn
    relative to the parent's estimate, away from the initial posture's; with ``image`` (an ``ImageSwing``)
    the turn's swing in the image weighs less."""
    p = tree.parents[k]
    parent_r = est_r[p] if p >= 0 else np.eye(3)
    parent_r0 = tree.r0[p] if p >= 0 else np.eye(3)
    rel = np.einsum("ji,pjk->pik", parent_r, new_r)
    rel0 = parent_r0.T @ tree.r0[k]
    axes = image_swing_axes(tree, k, est_r, image)
    if axes is None:
        turn_rad = np.arccos(np.clip((np.einsum("ij,pij->p", rel0, rel) - 1) / 2, -1, 1))
    else:
        # rel = rel0 exp(tau) in the joint's frame, so the world turn is parent rel0 tau.
        tau = quat_to_rotvec(matrix_to_quat(np.einsum("ji,pjk->pik", rel0, rel)))
        turn_rad = np.linalg.norm(tau @ (axes @ parent_r @ rel0).T, axis=1)
    return prior_log_density(turn_rad, prior_rad, shape)


def prior_energy(tree, est_r, prior_rad, shape, image=None):
    """-log prior (``turn_log_prior``) of the whole posture given by node world rotations ``est_r``, summed
    over the nodes."""
    return -sum(float(turn_log_prior(tree, k, est_r, est_r[k][None], prior_rad, shape, image)[0])
                for k in range(len(tree.nodes)))


class NodeCoverage:
    """The pixels each node's mesh covers at its current estimate: a mask of any set of nodes is the union of
    theirs (coverage is per triangle), as if rendered together. A node that moves takes the pixels of the
    particle it moved to, which BP has just rendered."""

    def __init__(self, tree, camera):
        self.tree, self.camera = tree, camera
        self.pixels = [None] * len(tree.nodes)

    def moved(self, subtree, sample, sub_pixels):
        """The ``subtree`` nodes moved to where particle ``sample`` put them: their pixels are that particle's,
        from the subtree's render (``PartSampleScorer.distances``'s pixels; the mesh's triangles in
        ``subtree`` order, as ``BodyTree.combined_mesh`` stacks them)."""
        samples, tris, pix = sub_pixels
        mine = samples == sample
        tris, pix = tris[mine], pix[mine]
        first = 0
        for j in subtree:
            last = first + len(self.tree.meshes[j][1])
            self.pixels[j] = pix[(tris >= first) & (tris < last)]
            first = last

    def mask(self, nodes, est_r, est_x):
        nodes = list(nodes)
        for j in nodes:
            if self.pixels[j] is None:
                verts = self.tree.world_vertices(j, est_r[j], est_x[j])
                self.pixels[j] = covered_pixels(verts, self.tree.meshes[j][1], self.camera)
        return mask_from_pixels(np.concatenate([self.pixels[j] for j in nodes] + [np.empty(0, np.int64)]),
                                self.camera)
