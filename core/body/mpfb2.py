"""Skinned-mesh body model H from the CC0 MPFB2 (MakeHuman) base mesh, bound to a CMU skeleton.

Conventions
-----------
* ``base.obj`` is Y up, in decimetres, facing +Z, left at +X (MakeHuman's frame). It is read as
  world = 0.1 * (x, -z, y): Z up, metres, facing -Y, left at +X, the project's rest convention
  (a proper rotation, so the OBJ's counter-clockwise, outward winding is kept).
* Rig joints are the centres of the rig's joint cubes (vertex groups of the mesh); the rig's
  ``default_position`` values belong to a modified default human and are up to 5 cm away.
* The mesh rests in MakeHuman's A-pose. ``t-pose.cmu_mb.json`` is not needed: each bone's mesh
  goes straight onto the CMU skeleton's rest pose by the per-bone maps below, which set the
  rest pose the CMU file has (legs about 20 deg apart) rather than MPFB's T-pose.

Fitting the mesh to the CMU rest pose (linear blend skinning with MPFB's weights)
-------------------------------------------------------------------------------
* One global scale ``s`` = CMU rig height / MPFB rig height (extent of all bone heads and tails
  along the body's up axis) sets girths and the sizes of hands, toes and head.
* Limb bones: an affine map takes the MPFB segment (head -> tail) onto the CMU segment, with the
  minimal rotation between the two directions, scale ``s`` across and, for long bones, the
  length ratio along (so that knees, elbows and ankles land on the CMU joints).
* Trunk bones (pelvis to head): CMU's trunk joints are marker fits (the root is 10 cm above the
  hip joints, the spine 5 cm behind them) with a much shorter thorax than MPFB's, so the trunk is
  warped as one: heights piecewise linear through matching landmarks (hip joints, the three spine
  joints, the neck; the head keeps scale ``s`` and its top goes to the CMU Head tail), scale ``s``
  horizontally about the hip-joint midpoint, no rotation.
* CMU's zero-length bones (Hips, Spine1, LeftHand, RightHand: 6 mm) have no direction to align
  to: Hips and Spine1 are trunk bones, and
* hands (CMU hand bones are 6 mm to 4 cm long) are placed rigidly, scale ``s``, wrist on the CMU
  wrist, wrist -> knuckle along the CMU wrist -> LeftHandIndex1 direction.

Parts: each triangle belongs to the bone with the largest weight sum over its vertices, and
also, as an overlapping rim, to bones with a large enough share (:class:`Mpfb2Params`); part
vertices are stored in the CMU joint's rest frame (``body_model``).
"""

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .decimation import decimate_body
from .model import BodyModel
from ..errors import InputFileError, ParameterError
from .joint_limits import body_axes, mirror_name
from .rotations import min_rotation_matrix
from .skeleton import CMU_NAME_ALIASES, forward_kinematics, match_joint_names

logger = logging.getLogger(__name__)

MESH_FILE = "base.obj"
GROUPS_FILE = "basemesh_vertex_groups.json"
RIG_FILE = "rig.cmu_mb.json"
WEIGHTS_FILE = "weights.cmu_mb.json"
HELPER_GROUPS = ("HelperGeometry", "JointCubes")
OBJ_TO_WORLD = 0.1 * np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # dm, Y up -> m, Z up
MPFB_LEFT, MPFB_FORWARD, MPFB_UP = np.eye(3)[0], -np.eye(3)[1], np.eye(3)[2]

TRUNK_BONES = ("Hips", "LHipJoint", "RHipJoint", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head")
# Trunk height landmarks: (MPFB point, CMU point), bottom to top; "mid-hips" is the hip joints' midpoint.
# The last one is then moved so that the skull top lands on the CMU Head tail.
TRUNK_LANDMARKS = (("mid-hips", "mid-hips"), ("tail LowerBack", "head Spine"), ("tail Spine", "head Spine1"),
                   ("tail Spine1", "head Neck1"), ("tail Neck1", "head Head"))
# Left limbs: bone -> (MPFB start, MPFB end, CMU start, CMU end, stretch along the bone).
LEFT_LIMBS = {
    "LeftUpLeg": ("head LeftUpLeg", "tail LeftUpLeg", "head LeftUpLeg", "head LeftLeg", True),
    "LeftLeg": ("head LeftLeg", "tail LeftLeg", "head LeftLeg", "head LeftFoot", True),
    "LeftFoot": ("head LeftFoot", "tail LeftFoot", "head LeftFoot", "head LeftToeBase", True),
    "LeftToeBase": ("head LeftToeBase", "tail LeftToeBase", "head LeftToeBase", "tail LeftToeBase", False),
    "LeftShoulder": ("head LeftShoulder", "tail LeftShoulder", "trunk LeftShoulder", "head LeftArm", True),
    "LeftArm": ("head LeftArm", "tail LeftArm", "head LeftArm", "head LeftForeArm", True),
    "LeftForeArm": ("head LeftForeArm", "tail LeftForeArm", "head LeftForeArm", "head LeftHand", True),
    "LeftHand": ("head LeftHand", "tail LeftFingerBase", "head LeftHand", "head LeftHandFinger1", False),
}
# The other hand bones move with the hand bone (CMU fingers are too short to align to).
LEFT_HAND_BONES = {"LeftFingerBase": "LeftHand", "LeftHandFinger1": "LeftHand", "LThumb": "LeftHand"}
TRIM_BONES = ("LeftArm", "RightArm")  # trimming legs and forearms too did not raise silhouette IoU
MAX_STRETCH = 2.0  # along-bone scale relative to ``s`` is clipped to [1/MAX_STRETCH, MAX_STRETCH]


def _mirror_spec(spec):
    def m(point):
        kind, name = point.split(" ")
        return f"{kind} {mirror_name(name) or name}"
    return tuple(m(p) for p in spec[:4]) + (spec[4],)


LIMBS = {**LEFT_LIMBS, **{mirror_name(b): _mirror_spec(s) for b, s in LEFT_LIMBS.items()}}
HAND_BONES = {**LEFT_HAND_BONES, **{mirror_name(b): mirror_name(p) for b, p in LEFT_HAND_BONES.items()}}


def _read(path, what):
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, f"missing: the MPFB2 data directory needs {path.name} ({what}).")
    try:
        text = path.read_text()
        return json.loads(text) if path.suffix == ".json" else text
    except (OSError, ValueError) as exc:
        raise InputFileError(path, f"cannot be read as {what}: {exc}") from None


def parse_obj(text, source="OBJ"):
    """OBJ text -> (vertices (V, 3) in the file's units, triangles (T, 3) 0-based).

    Only ``v`` and ``f`` lines are read; polygons are split into fans, which keeps their winding.
    """
    verts, tris = [], []
    try:
        for line in text.splitlines():
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                idx = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
                tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    except ValueError as exc:
        raise InputFileError(source, f"malformed v or f line: {exc}") from None
    verts = np.array(verts, dtype=float).reshape(-1, 3)
    tris = np.array(tris, dtype=np.int64).reshape(-1, 3)
    if len(tris) == 0:
        raise InputFileError(source, "holds no faces.")
    if tris.min() < 0 or tris.max() >= len(verts):
        raise InputFileError(source, "a face uses a vertex that does not exist (only positive indices are read).")
    return verts, tris


def _group_indices(groups, name, path):
    try:
        return np.concatenate([np.arange(a, b + 1) for a, b in groups[name]])  # ranges are inclusive
    except (KeyError, TypeError, ValueError):
        raise InputFileError(path, f"has no vertex group '{name}' as a list of [first, last] ranges.") from None


@dataclass(frozen=True)
class Mpfb2Mesh:
    """The MPFB2 body without helper geometry, and its CMU rig, in world metres at MPFB's rest."""

    vertices_m: np.ndarray  # (V, 3)
    triangles: np.ndarray  # (T, 3) outward, counter-clockwise
    source_vertex_index: np.ndarray  # (V,) vertex index in base.obj
    bone_names: tuple  # (B,) the rig's spelling (LeftHandFinger1 for CMU's LeftHandIndex1)
    heads_m: np.ndarray  # (B, 3)
    tails_m: np.ndarray  # (B, 3)
    weights: np.ndarray  # (V, B) skin weights, each row summing to 1
    triangle_bone: np.ndarray  # (T,) bone with the largest weight sum over the triangle's vertices

    def point(self, spec):
        """Rig point by name: 'head Bone', 'tail Bone' or 'mid-hips'."""
        if spec == "mid-hips":
            return 0.5 * (self.point("head LeftUpLeg") + self.point("head RightUpLeg"))
        kind, bone = spec.split(" ")
        return (self.heads_m if kind == "head" else self.tails_m)[self.bone_names.index(bone)]


def load_mpfb2_mesh(source):
    """The MPFB2 mesh from ``source``: the MPFB2 data directory (base.obj, its vertex groups, the CMU rig and its
    skin weights) or a body asset made from it (an ``.npz`` file, ``body_asset``; the same arrays)."""
    source = Path(source)
    if source.is_file() or source.suffix.lower() == ".npz":
        from .asset import load_body_asset  # local: body_asset builds on this module
        return load_body_asset(source)
    if not source.is_dir():
        raise InputFileError(source, "is neither the MPFB2 data directory nor a body asset (.npz).")
    data_dir = source
    obj_text = _read(data_dir / MESH_FILE, "a Wavefront OBJ mesh")
    groups = _read(data_dir / GROUPS_FILE, "vertex groups JSON")
    rig = _read(data_dir / RIG_FILE, "the rig JSON")
    weights = _read(data_dir / WEIGHTS_FILE, "the skin-weights JSON")
    obj_verts, obj_tris = parse_obj(obj_text, data_dir / MESH_FILE)
    world = obj_verts @ OBJ_TO_WORLD.T
    helper = np.zeros(len(world), dtype=bool)
    for name in HELPER_GROUPS:
        idx = _group_indices(groups, name, data_dir / GROUPS_FILE)
        helper[idx[idx < len(world)]] = True
    keep_tri = ~helper[obj_tris].any(axis=1)
    used = np.unique(obj_tris[keep_tri])
    remap = np.full(len(world), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    names, heads, tails = _rig(rig, groups, world, data_dir)
    w = _weights(weights, names, used, data_dir / WEIGHTS_FILE)
    tris = remap[obj_tris[keep_tri]]
    logger.info("MPFB2 mesh: %d vertices, %d triangles (%d helper triangles dropped)", len(used), len(tris),
                int((~keep_tri).sum()))
    return Mpfb2Mesh(world[used], tris, used, names, heads, tails, w, np.argmax(w[tris].sum(axis=1), axis=1))


def _rig(rig, groups, world, data_dir):
    def point(entry):
        if entry.get("strategy") == "CUBE":
            return world[_group_indices(groups, entry["cube_name"], data_dir / GROUPS_FILE)].mean(axis=0)
        if "vertex_indices" in entry:
            return world[np.asarray(entry["vertex_indices"], dtype=int)].mean(axis=0)
        return np.asarray(entry["default_position"], dtype=float)

    names = tuple(sorted(rig)) if isinstance(rig, dict) else ()
    try:
        heads = np.array([point(rig[b]["head"]) for b in names]).reshape(-1, 3)
        tails = np.array([point(rig[b]["tail"]) for b in names]).reshape(-1, 3)
    except (KeyError, TypeError, IndexError, ValueError) as exc:
        raise InputFileError(data_dir / RIG_FILE, f"unexpected layout: {exc!r}") from None
    check_rig_bones(names, data_dir / RIG_FILE)
    return names, heads, tails


def check_rig_bones(names, path):
    """InputFileError naming ``path`` unless the rig ``names`` hold every bone the fit maps."""
    needed = set(TRUNK_BONES) | set(LIMBS) | set(HAND_BONES)
    if not needed <= set(names):
        raise InputFileError(path, f"lacks the bones {sorted(needed - set(names))}.")


def _weights(data, names, used, path):
    table = data.get("weights") if isinstance(data, dict) else None
    if not isinstance(table, dict):
        raise InputFileError(path, "has no 'weights' table {bone: [[vertex, weight], ...]}.")
    dense = np.zeros((int(used.max()) + 1, len(names)))
    try:
        for b, name in enumerate(names):
            pairs = np.asarray(table.get(name, []), dtype=float).reshape(-1, 2)
            inside = pairs[:, 0] < len(dense)
            dense[pairs[inside, 0].astype(int), b] = pairs[inside, 1]
    except (TypeError, ValueError) as exc:
        raise InputFileError(path, f"bad weight list for '{name}': {exc}") from None
    w = dense[used]
    total = w.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        raise InputFileError(path, f"{int((total <= 0).sum())} body vertices have no skin weight.")
    return w / total


class _RestFit:
    """The maps from MPFB's rest (already turned to the CMU body's facing) onto the CMU rest pose."""

    def __init__(self, mesh, rotation, cmu_point, up, scale):
        self.mesh, self.rot, self.cmu_point, self.up, self.scale = mesh, rotation, cmu_point, up, scale
        lms = [(self.mpfb_point(a), cmu_point(b)) for a, b in TRUNK_LANDMARKS]
        self.h_mpfb = np.array([m @ up for m, _ in lms])
        self.h_cmu = np.array([c @ up for _, c in lms])
        # The head keeps its shape: the skull top goes to the Head tail (CMU's head-top end site).
        self.h_cmu[-1] = cmu_point("tail Head") @ up - scale * (self.mpfb_point("tail Head") - lms[-1][0]) @ up
        for h, who in ((self.h_mpfb, "MPFB rig"), (self.h_cmu, "skeleton")):
            if np.any(np.diff(h) <= 0):
                raise ParameterError(f"the {who}'s trunk landmarks are not ordered bottom to top along the up "
                                     f"axis: {', '.join(p for p, _ in TRUNK_LANDMARKS)} at heights {np.round(h, 3)}.")
        self.base_mpfb = lms[0][0] - up * (lms[0][0] @ up)
        self.base_cmu = lms[0][1] - up * (lms[0][1] @ up)
        self.limb = {b: self._limb_map(*LIMBS[b]) for b in LIMBS}
        self.limb.update({b: self.limb[p] for b, p in HAND_BONES.items()})

    def mpfb_point(self, spec):
        return self.rot @ self.mesh.point(spec)

    def trunk(self, v):
        h = v @ self.up
        lo, hi = self.h_mpfb[0], self.h_mpfb[-1]
        h_new = np.interp(h, self.h_mpfb, self.h_cmu)
        h_new = np.where(h < lo, self.h_cmu[0] + self.scale * (h - lo), h_new)
        h_new = np.where(h > hi, self.h_cmu[-1] + self.scale * (h - hi), h_new)
        horizontal = v - np.outer(h, self.up)
        return self.scale * (horizontal - self.base_mpfb) + self.base_cmu + np.outer(h_new, self.up)

    def _limb_map(self, m_start, m_end, c_start, c_end, stretch):
        a, b = self.mpfb_point(m_start), self.mpfb_point(m_end)
        kind, bone = c_start.split(" ")
        p = self.trunk(self.mpfb_point(f"head {bone}")[None])[0] if kind == "trunk" else self.cmu_point(c_start)
        q = self.cmu_point(c_end)
        d, e = b - a, q - p
        len_m, len_c = np.linalg.norm(d), np.linalg.norm(e)
        if len_m < 1e-6 or len_c < 1e-6:
            raise ParameterError(f"zero-length segment for '{m_start}': MPFB {len_m:.4f} m, skeleton {len_c:.4f} m.")
        d, e = d / len_m, e / len_c
        along = self.scale
        if stretch:
            ratio = len_c / (len_m * self.scale)
            along = self.scale * float(np.clip(ratio, 1 / MAX_STRETCH, MAX_STRETCH))
            if along != self.scale * ratio:
                logger.warning("'%s': bone length ratio %.2f clipped to %.2f", m_start, ratio, along / self.scale)
        linear = min_rotation_matrix(d, e) @ (self.scale * np.eye(3) + (along - self.scale) * np.outer(d, d))
        return linear, a, p

    def apply(self, v):
        """Blend the per-bone maps with the skin weights: (V, 3) MPFB rest -> (V, 3) CMU rest."""
        w = self.mesh.weights
        names = self.mesh.bone_names
        trunk_w = w[:, [names.index(b) for b in TRUNK_BONES]].sum(axis=1)
        out = trunk_w[:, None] * self.trunk(v)
        for bone, (linear, a, p) in self.limb.items():
            out += w[:, names.index(bone), None] * ((v - a) @ linear.T + p)
        return out


def _height_along(points, up):
    h = points @ up
    return float(h.max() - h.min())


def fit_to_skeleton(skeleton, data_dir, up_world=(0.0, 0.0, 1.0)):
    """The MPFB2 mesh fitted to the skeleton's rest pose by skinning (see module docstring); ``data_dir``: the
    MPFB2 data directory or a body asset (.npz), see :func:`load_mpfb2_mesh`.

    Returns (Mpfb2Mesh, {MPFB bone: skeleton joint index}, (V, 3) world rest vertices in metres).
    """
    mesh = load_mpfb2_mesh(data_dir)
    mapping = match_joint_names(skeleton, mesh.bone_names, CMU_NAME_ALIASES, what="MPFB2 body")
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    heads_c, tails_c = rest.joint_xyz_m[0], rest.tail_xyz_m[0]

    def cmu_point(spec):
        if spec == "mid-hips":
            return 0.5 * (cmu_point("head LeftUpLeg") + cmu_point("head RightUpLeg"))
        kind, bone = spec.split(" ")
        return (heads_c if kind == "head" else tails_c)[mapping[bone]]

    left, up, forward = body_axes(skeleton, skeleton.joint_names[mapping["LeftUpLeg"]],
                                  skeleton.joint_names[mapping["RightUpLeg"]], up_world)
    rot = np.column_stack([left, forward, up]) @ np.column_stack([MPFB_LEFT, MPFB_FORWARD, MPFB_UP]).T
    joints = sorted(mapping.values())
    scale = (_height_along(np.concatenate([heads_c[joints], tails_c[joints]]), up)
             / _height_along(np.concatenate([mesh.heads_m, mesh.tails_m]) @ rot.T, up))
    verts_rest = _RestFit(mesh, rot, cmu_point, up, scale).apply(mesh.vertices_m @ rot.T)
    logger.info("MPFB2 -> skeleton: scale %.3f, body height %.3f m", scale, _height_along(verts_rest, up))
    return mesh, mapping, verts_rest


@dataclass(frozen=True)
class Mpfb2Params:
    """How the mesh is cut into rigid parts.

    ``overlap_share``: a triangle also joins every other bone whose mean weight over its three vertices
    is at least this (1 = no overlap). Overlapping rims cover the cracks rigid parts open at bent
    joints; 0.35 gave the best silhouette IoU against the smoothly skinned mesh on the golf swing.
    ``trim_bones``: limb bones whose triangles lying before the joint (along the bone at rest) go to
    the parent: otherwise the inner shoulder of a T-posed arm rises above the shoulder when the arm
    hangs down.
    ``up_world``: the skeleton's up axis.
    """

    overlap_share: float = 0.35
    trim_bones: tuple = TRIM_BONES
    up_world: tuple = (0.0, 0.0, 1.0)

    def __post_init__(self):
        if not 0 < self.overlap_share <= 1:
            raise ParameterError(f"`overlap_share` must be in (0, 1], got {self.overlap_share}.")
        object.__setattr__(self, "trim_bones", tuple(self.trim_bones))


def mpfb2_body(skeleton, data_dir, decimate_to_triangles=None, params=Mpfb2Params()):
    """The MPFB2 body bound to a CMU-named skeleton: a BodyModel with one part per MPFB bone.

    ``decimate_to_triangles``: None for the full mesh ("mpfb2"), or a triangle count for the solver
    body ("mpfb2_solver", see ``body_decimation.decimate_body``). ``data_dir``: the MPFB2 data directory or a
    body asset (.npz, ``body_asset``). Raises InputFileError naming a missing or bad data file,
    SkeletonMismatchError naming every CMU joint the skeleton lacks.
    """
    mesh, mapping, verts_rest = fit_to_skeleton(skeleton, data_dir, params.up_world)
    unknown = sorted(set(params.trim_bones) - set(mesh.bone_names))
    if unknown:
        raise ParameterError(f"`trim_bones` names bones the MPFB2 rig lacks: {unknown}.")
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    tri, joint = _triangle_joints(skeleton, mesh, mapping, verts_rest, rest, params)
    body = _split_parts(skeleton, mesh.triangles[tri], joint, verts_rest, rest.rotation_matrices[0],
                        rest.joint_xyz_m[0])
    if decimate_to_triangles is not None:
        body = decimate_body(body, target_triangles=decimate_to_triangles)
    return body


def _triangle_joints(skeleton, mesh, mapping, verts_rest, rest, params):
    """(triangle index, joint) pairs: each triangle's largest-weight bone plus overlaps, trimmed."""
    bone_joint = np.array([mapping[b] for b in mesh.bone_names])
    tri = [np.arange(len(mesh.triangles))]
    joint = [bone_joint[mesh.triangle_bone]]
    if params.overlap_share < 1:
        share = mesh.weights[mesh.triangles].mean(axis=1)  # (T, B)
        for b, j in enumerate(bone_joint):
            extra = np.nonzero((share[:, b] >= params.overlap_share) & (mesh.triangle_bone != b))[0]
            tri.append(extra)
            joint.append(np.full(len(extra), j))
    tri, joint = np.concatenate(tri), np.concatenate(joint)
    heads, tails = rest.joint_xyz_m[0], rest.tail_xyz_m[0]
    centroids = verts_rest[mesh.triangles[tri]].mean(axis=1)
    for bone in params.trim_bones:
        j = mapping[bone]
        axis = (tails[j] - heads[j]) / np.linalg.norm(tails[j] - heads[j])
        joint[(joint == j) & ((centroids - heads[j]) @ axis < 0)] = skeleton.parent_indices[j]
    _, first = np.unique(np.column_stack([tri, joint]), axis=0, return_index=True)
    first = np.sort(first)
    return tri[first], joint[first]


def _split_parts(skeleton, triangles, tri_joint, verts_world, rest_rot, rest_heads):
    """One part per joint that owns triangles, vertices copied per part into the joint's rest frame."""
    part_joints = np.unique(tri_joint)  # skeleton order
    verts, vparts, tris, tparts = [], [], [], []
    n = 0
    for part, j in enumerate(part_joints):
        t = triangles[tri_joint == j]
        used, local_t = np.unique(t, return_inverse=True)
        verts.append((verts_world[used] - rest_heads[j]) @ rest_rot[j])
        tris.append(local_t.reshape(-1, 3) + n)
        vparts.append(np.full(len(used), part))
        tparts.append(np.full(len(t), part))
        n += len(used)
    names = tuple(skeleton.joint_names[j] for j in part_joints)
    return BodyModel(names, part_joints, np.vstack(verts), np.concatenate(vparts), np.vstack(tris),
                     np.concatenate(tparts), name="mpfb2")
