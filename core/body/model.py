"""Body model H: rigid per-bone parts (paper section 3), and the procedural mannequin.

A part is a triangle mesh fixed in the rest frame of one skeleton joint; posing
the body moves each part rigidly with its joint::

    v_world = R_world[joint] @ v_local + x_world[joint]

Triangles are wound counter-clockwise seen from outside (outward normals), so a
renderer culling back faces sees each closed part's outer surface only.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from .joint_limits import body_axes, mirror_name
from .skeleton import forward_kinematics, rest_world_rotations


@dataclass(frozen=True)
class BodyModel:
    part_names: tuple  # one per part, the name of the joint it moves with
    part_joint_indices: np.ndarray  # (P,) index into the skeleton's joints
    vertices_local_m: np.ndarray  # (V, 3) in the frame of the vertex's part joint
    vertex_part: np.ndarray  # (V,) part index
    triangles: np.ndarray  # (T, 3) vertex indices
    triangle_part: np.ndarray  # (T,) part index
    name: str = "body"

    def __post_init__(self):
        verts = np.asarray(self.vertices_local_m, dtype=float)
        vpart = np.asarray(self.vertex_part, dtype=np.int32)
        tris = np.asarray(self.triangles, dtype=np.int32)
        tpart = np.asarray(self.triangle_part, dtype=np.int32)
        joints = np.asarray(self.part_joint_indices, dtype=np.int32)
        n_parts = len(self.part_names)
        if verts.ndim != 2 or verts.shape[1] != 3 or vpart.shape != (len(verts),):
            raise ParameterError("`vertices_local_m` must be (V, 3) with one `vertex_part` entry per vertex.")
        if tris.ndim != 2 or tris.shape[1] != 3 or tpart.shape != (len(tris),):
            raise ParameterError("`triangles` must be (T, 3) with one `triangle_part` entry per triangle.")
        if joints.shape != (n_parts,):
            raise ParameterError("`part_joint_indices` needs one joint per part.")
        if len(tris) and (tris.min() < 0 or tris.max() >= len(verts)):
            raise ParameterError("`triangles` index vertices that do not exist.")
        if len(tris) and np.any(vpart[tris] != tpart[:, None]):
            raise ParameterError("a triangle uses vertices of another part.")
        for arr in (verts, vpart, tris, tpart, joints):
            arr.setflags(write=False)
        object.__setattr__(self, "vertices_local_m", verts)
        object.__setattr__(self, "vertex_part", vpart)
        object.__setattr__(self, "triangles", tris)
        object.__setattr__(self, "triangle_part", tpart)
        object.__setattr__(self, "part_joint_indices", joints)
        object.__setattr__(self, "part_names", tuple(self.part_names))

    @property
    def n_parts(self):
        return len(self.part_names)

    @property
    def n_triangles(self):
        return len(self.triangles)

    def part_index(self, name):
        if name not in self.part_names:
            raise ParameterError(f"body model '{self.name}' has no part '{name}'.")
        return self.part_names.index(name)

    def part_vertices(self, part):
        """(Vp, 3) local vertices of one part and (Tp, 3) its triangles re-indexed into them."""
        sel = np.nonzero(self.vertex_part == part)[0]
        remap = np.full(len(self.vertices_local_m), -1, dtype=np.int32)
        remap[sel] = np.arange(len(sel))
        tris = remap[self.triangles[self.triangle_part == part]]
        return self.vertices_local_m[sel], tris

    def posed_vertices(self, world_pose, frame=None):
        """World vertices for FK output: (V, 3) for one frame, or (F, V, 3) for all frames."""
        r = world_pose.rotation_matrices
        x = world_pose.joint_xyz_m
        if frame is not None:
            r, x = r[frame][None], x[frame][None]
        out = np.empty((len(r), len(self.vertices_local_m), 3))
        # Per part, one (Vp, 3) x (F, 3, 3) product: gathering a rotation per vertex costs more.
        for part, joint in enumerate(self.part_joint_indices):
            sel = self._part_slices[part]
            out[:, sel] = self.vertices_local_m[sel] @ r[:, joint].transpose(0, 2, 1) + x[:, joint, None]
        return out[0] if frame is not None else out

    @property
    def _part_slices(self):
        cached = self.__dict__.get("_slices")
        if cached is None:
            cached = [np.nonzero(self.vertex_part == p)[0] for p in range(self.n_parts)]
            cached = [slice(ix[0], ix[-1] + 1) if len(ix) and ix[-1] - ix[0] + 1 == len(ix) else ix
                      for ix in cached]
            object.__setattr__(self, "_slices", cached)
        return cached


def _capsule(length_m, radius_head_m, radius_tail_m, n_segments, n_rings):
    """Tapered capsule along +Y from 0 to ``length_m``, unit cross-section axes X and Z.

    Returns vertices (V, 3) and outward CCW triangles; the two poles are vertices 0 and 1.
    """
    r0, r1 = radius_head_m, radius_tail_m
    # Hemisphere rings at the head (below 0), body rings, hemisphere rings at the tail.
    cap = np.linspace(0.0, np.pi / 2, n_rings + 1)[1:]
    head_s = -r0 * np.cos(cap)
    head_r = r0 * np.sin(cap)
    tail_s = length_m + r1 * np.cos(cap[::-1])
    tail_r = r1 * np.sin(cap[::-1])
    s = np.concatenate([head_s, tail_s])
    rad = np.concatenate([head_r, tail_r])
    ang = np.linspace(0.0, 2 * np.pi, n_segments, endpoint=False)
    ring_xyz = np.stack([rad[:, None] * np.cos(ang)[None], np.broadcast_to(s[:, None], (len(s), n_segments)),
                         -rad[:, None] * np.sin(ang)[None]], axis=-1).reshape(-1, 3)
    verts = np.vstack([[0.0, -r0, 0.0], [0.0, length_m + r1, 0.0], ring_xyz])
    n_r = len(s)
    idx = 2 + np.arange(n_r * n_segments).reshape(n_r, n_segments)
    nxt = np.roll(idx, -1, axis=1)
    tris = []
    # Winding: with the angle running from +X towards -Z, (ring k, k+1) quads face outwards as below.
    tris.append(np.stack([np.zeros(n_segments, int), nxt[0], idx[0]], axis=1))
    for k in range(n_r - 1):
        a, b, c, d = idx[k], nxt[k], idx[k + 1], nxt[k + 1]
        tris.append(np.stack([a, b, d], axis=1))
        tris.append(np.stack([a, d, c], axis=1))
    tris.append(np.stack([np.ones(n_segments, int), idx[-1], nxt[-1]], axis=1))
    return verts, np.vstack(tris)


# Mannequin radii for CMU-named bones, metres for a 1.7 m body, at (head, tail) of the segment, with the
# cross-section's (lateral, depth) factors. Bones not listed get a radius of 20% of their length.
CMU_MANNEQUIN_RADII_M = {
    "LHipJoint": (0.085, 0.085, 1.0, 0.9), "LowerBack": (0.12, 0.12, 1.15, 0.8),
    "Spine": (0.13, 0.14, 1.15, 0.75), "LeftShoulder": (0.06, 0.055, 1.0, 1.0),
    "Neck": (0.055, 0.05, 1.0, 1.0), "Neck1": (0.05, 0.06, 1.0, 1.0), "Head": (0.085, 0.09, 0.9, 1.0),
    "LeftUpLeg": (0.08, 0.055, 1.0, 1.0), "LeftLeg": (0.052, 0.04, 1.0, 1.0),
    "LeftFoot": (0.04, 0.035, 1.0, 0.8), "LeftToeBase": (0.033, 0.025, 1.2, 0.7),
    "LeftArm": (0.05, 0.04, 1.0, 1.0), "LeftForeArm": (0.038, 0.03, 1.0, 1.0),
    "LeftFingerBase": (0.03, 0.025, 1.0, 0.55), "LeftHandIndex1": (0.022, 0.015, 1.0, 0.55),
    "LThumb": (0.015, 0.012, 1.0, 1.0),
}
_MIN_SEGMENT_M = 0.02


def _mirrored_table(table):
    out = dict(table)
    for name, value in table.items():
        twin = mirror_name(name)
        if twin is not None and twin not in out:
            out[twin] = value
    return out


def mannequin(skeleton, radii_m=None, left_joint="LeftUpLeg", right_joint="RightUpLeg", n_segments=10,
              n_rings=4, up_world=(0.0, 0.0, 1.0)):
    """A body of tapered capsules, one per bone long enough to carry one.

    A bone's segment runs from its head to its tail, or to the mean of its children's
    heads when the bone itself is shorter than 2 cm (CMU files have such bones).
    Radii scale with the skeleton's rest height (table values are for 1.7 m).
    """
    table = _mirrored_table(CMU_MANNEQUIN_RADII_M if radii_m is None else radii_m)
    left, _, forward = body_axes(skeleton, left_joint, right_joint, up_world)
    rest_r = rest_world_rotations(skeleton)
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    pts = np.concatenate([rest.joint_xyz_m[0], rest.tail_xyz_m[0]])
    height = float(np.ptp(pts @ np.asarray(up_world, dtype=float)))
    size = height / 1.7 if height > 0 else 1.0
    verts, vparts, tris, tparts, names, joints = [], [], [], [], [], []
    n_verts = 0
    for j, name in enumerate(skeleton.joint_names):
        end = skeleton.rest_tail_offsets_m[j]
        if np.linalg.norm(end) < _MIN_SEGMENT_M:
            kids = skeleton.children(j)
            end = skeleton.rest_offsets_m[kids].mean(axis=0) if kids else end
        length = float(np.linalg.norm(end))
        if length < _MIN_SEGMENT_M:
            continue
        axis = end / length
        r_head, r_tail, k_lat, k_depth = table.get(name, (0.2 * length / size, 0.2 * length / size, 1.0, 1.0))
        v, t = _capsule(length, r_head * size, r_tail * size, n_segments, n_rings)
        lat = rest_r[j].T @ left
        if abs(lat @ axis) > 0.8:
            lat = rest_r[j].T @ forward
        a = lat - axis * (lat @ axis)
        a /= np.linalg.norm(a)
        b = np.cross(a, axis)
        # Capsule X -> lateral, Y -> segment axis, Z -> depth: (a, axis, b) is right-handed, so the
        # capsule's outward winding is kept.
        basis = np.column_stack([a * k_lat, axis, b * k_depth])
        part = len(names)
        verts.append(v @ basis.T)
        tris.append(t + n_verts)
        vparts.append(np.full(len(v), part))
        tparts.append(np.full(len(t), part))
        names.append(name)
        joints.append(j)
        n_verts += len(v)
    if not names:
        raise ParameterError("`skeleton` has no bone long enough (2 cm) to carry a mannequin part.")
    return BodyModel(tuple(names), np.array(joints), np.vstack(verts), np.concatenate(vparts), np.vstack(tris),
                     np.concatenate(tparts), name="mannequin")
