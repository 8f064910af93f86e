"""Joint angles in anatomical terms (flexion, abduction, rotation; trunk and pelvis tilt, bend, rotation).

For CMU-named skeletons (``skeleton``'s conventions: world Z up, metres, quaternions wxyz). The conventions,
and where they differ from the ISB recommendations (Wu et al. 2002, 2005), are in ``docs/joint_angles.md``.

Segment frames follow ISB's axes: X anterior, Y superior (along the segment, distal -> proximal), Z to the
right, for both sides. Each is built once on the rest pose and then carried by its bone's world rotation, so it
turns with the bone (twist included) and needs no landmark the skeleton lacks (CMU hands are 6 mm bones):

* the body frame N of the rest pose: Z = right (the hip joints' line, horizontal), Y = world up, X = Y x Z;
* pelvis (bone Hips) = N; thorax (Spine1; long axis hips -> neck), head (Head; neck -> head), thigh (UpLeg),
  shank (Leg), upper arm (Arm), forearm (ForeArm):
  N turned by the smallest rotation taking "up" onto the segment's rest long axis (distal joint -> proximal
  joint), i.e. the segment in anatomical neutral swung to where the rest pose has it; foot = the shank's rest
  frame (the rest pose's ankle is neutral); hand: Y = the forearm's rest axis, Z across the palm towards the
  right (the thumb's side for the right hand), X = Y x Z (the palm's normal): the wrist's rest is neutral, and
  its flexion axis is the palm's, whatever way the rest pose turns the palm.

Joint angles are Cardan angles of the distal frame in the proximal one, in ISB's order Z-X'-Y''
(flexion, ab/adduction about the floating axis, axial rotation), signs set so that the named direction is
positive on both sides; pelvis and thorax relative to the world (the rest pose's N with Y vertical) use
Y-X'-Z'' (rotation, obliquity or side bend, tilt: Baker 2001's order for the pelvis). Knee and elbow flexion
are the angle between the two segments' long axes (0 = straight): it does not depend on the upper segment's
twist, which one view barely shows.
"""

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import SkeletonMismatchError
from .rotations import min_rotation_matrix
from .skeleton import forward_kinematics, match_joint_names

SIDES = ("left", "right")
UP = np.array([0.0, 0.0, 1.0])
NEEDED = ("Hips", "LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg", "LeftFoot", "RightFoot", "Spine1", "Neck", "Head",
          "LeftArm", "RightArm", "LeftForeArm", "RightForeArm", "LeftHand", "RightHand")


def _bones(side):
    s = side.capitalize()
    return {"thigh": f"{s}UpLeg", "shank": f"{s}Leg", "foot": f"{s}Foot", "upper_arm": f"{s}Arm",
            "forearm": f"{s}ForeArm", "hand": f"{s}Hand"}


def _unit(v):
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise SkeletonMismatchError("a segment of the rest pose has no direction (two joints coincide): its "
                                    "anatomical frame is undefined.")
    return v / n


def _rest_frames(skeleton, rest):
    """{segment: (bone index, (3, 3) anatomical frame at rest, columns X Y Z in world)} from the rest pose's
    forward kinematics ``rest``."""
    ix = skeleton.index
    rest_x = rest.joint_xyz_m[0]
    right = rest_x[ix("RightUpLeg")] - rest_x[ix("LeftUpLeg")]
    right[2] = 0.0
    z = _unit(right)
    n_frame = np.column_stack([np.cross(UP, z), UP, z])

    def swung(distal, proximal):
        axis = _unit(rest_x[ix(proximal)] - rest_x[ix(distal)])
        return min_rotation_matrix(UP, axis) @ n_frame
    frames = {"pelvis": (ix("Hips"), n_frame), "thorax": (ix("Spine1"), swung("Hips", "Neck")),
              "head": (ix("Head"), swung("Neck", "Head"))}
    for side in SIDES:
        b = _bones(side)
        hip, knee, ankle = (f"{side.capitalize()}{n}" for n in ("UpLeg", "Leg", "Foot"))
        shoulder, elbow, wrist = (f"{side.capitalize()}{n}" for n in ("Arm", "ForeArm", "Hand"))
        shank = swung(ankle, knee)
        forearm = swung(wrist, elbow)
        frames[f"{side}_thigh"] = (ix(b["thigh"]), swung(knee, hip))
        frames[f"{side}_shank"] = (ix(b["shank"]), shank)
        frames[f"{side}_foot"] = (ix(b["foot"]), shank)
        frames[f"{side}_upper_arm"] = (ix(b["upper_arm"]), swung(elbow, shoulder))
        frames[f"{side}_forearm"] = (ix(b["forearm"]), forearm)
        hand = _hand_frame(skeleton, rest, side, forearm)
        frames[f"{side}_hand"] = (ix(b["hand"]), hand)
        frames[f"{side}_forearm_at_wrist"] = (ix(b["forearm"]), hand)  # the wrist's proximal frame
    return frames


def _hand_frame(skeleton, rest, side, forearm):
    """The hand at rest: Y along the forearm, Z across the palm towards the body's right (the forearm's frame
    where the skeleton has no thumb)."""
    thumb = "LThumb" if side == "left" else "RThumb"
    if thumb not in skeleton.joint_names:
        return forearm
    y = forearm[:, 1]
    k = skeleton.index(thumb)
    across = rest.tail_xyz_m[0, k] - rest.joint_xyz_m[0, k]
    across = across - y * (across @ y)
    if np.linalg.norm(across) < 1e-6:
        return forearm
    z = _unit(across) * (1.0 if side == "right" else -1.0)
    return np.column_stack([np.cross(y, z), y, z])


def segment_frames(skeleton, postures):
    """{segment: (F, 3, 3) anatomical frame per frame (columns X anterior, Y superior, Z right, in world)}, and
    the rest pose's body frame N (3, 3)."""
    match_joint_names(skeleton, NEEDED, what="joint-angle computation")
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    rest_frames = _rest_frames(skeleton, rest)
    fk = forward_kinematics(skeleton, postures)
    out = {}
    for name, (bone, frame) in rest_frames.items():
        offset = rest.rotation_matrices[0, bone].T @ frame
        out[name] = fk.rotation_matrices[:, bone] @ offset
    return out, rest_frames["pelvis"][1], fk


def _cardan_deg(proximal, distal, order):
    """(F, 3) Cardan angles (degrees, in ``order``) of ``distal`` in ``proximal``. Of the two equivalent answers,
    (a, b, c) with |b| <= 90 and (a + 180, 180 - b, c + 180), the one with the smaller first and last angles: an
    arm raised past 90 deg of abduction reads as that, not as 180 deg of flexion and -180 of rotation."""
    rel = np.swapaxes(proximal, -1, -2) @ distal
    with warnings.catch_warnings():  # gimbal lock (e.g. a T-pose shoulder): scipy's defined answer is kept
        warnings.simplefilter("ignore", UserWarning)
        a = np.degrees(Rotation.from_matrix(rel).as_euler(order))
    alt = angle_difference_deg(np.stack([a[:, 0] + 180.0, 180.0 - a[:, 1], a[:, 2] + 180.0], axis=1), 0.0)
    use = np.abs(alt[:, [0, 2]]).sum(axis=1) < np.abs(a[:, [0, 2]]).sum(axis=1) - 1e-9
    return np.where(use[:, None], alt, a)


def _included_deg(fk, skeleton, a, b, c):
    """Angle (deg) between the segments a->b and b->c: 0 when straight."""
    x = fk.joint_xyz_m
    u = x[:, skeleton.index(b)] - x[:, skeleton.index(a)]
    v = x[:, skeleton.index(c)] - x[:, skeleton.index(b)]
    cos = np.einsum("fi,fi->f", u, v) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def joint_angles_deg(skeleton, postures):
    """{"<joint>.<angle>_deg": (n_frames,) degrees}: hips, knees, ankles, shoulders, elbows, wrists (left_ and
    right_), the trunk (thorax in the pelvis), the neck (head in the thorax), the trunk in the world and the
    pelvis in the world; names, axes and signs in ``docs/joint_angles.md``."""
    seg, world, fk = segment_frames(skeleton, postures)
    world = np.broadcast_to(world, seg["pelvis"].shape)
    out = {}
    for side in SIDES:
        m = 1.0 if side == "left" else -1.0  # ab/adduction and rotation about X and Y flip for the right side
        s = side.capitalize()
        z, x, y = _cardan_deg(seg["pelvis"], seg[f"{side}_thigh"], "ZXY").T
        out.update({f"{side}_hip.flexion_deg": z, f"{side}_hip.abduction_deg": m * x,
                    f"{side}_hip.internal_rotation_deg": -m * y})
        z, x, y = _cardan_deg(seg[f"{side}_thigh"], seg[f"{side}_shank"], "ZXY").T
        out.update({f"{side}_knee.flexion_deg": _included_deg(fk, skeleton, f"{s}UpLeg", f"{s}Leg", f"{s}Foot"),
                    f"{side}_knee.abduction_deg": m * x, f"{side}_knee.internal_rotation_deg": -m * y})
        z, x, y = _cardan_deg(seg[f"{side}_shank"], seg[f"{side}_foot"], "ZXY").T
        out.update({f"{side}_ankle.dorsiflexion_deg": z, f"{side}_ankle.inversion_deg": -m * x,
                    f"{side}_ankle.internal_rotation_deg": -m * y})
        z, x, y = _cardan_deg(seg["thorax"], seg[f"{side}_upper_arm"], "ZXY").T
        out.update({f"{side}_shoulder.flexion_deg": z, f"{side}_shoulder.abduction_deg": m * x,
                    f"{side}_shoulder.internal_rotation_deg": -m * y})
        z, x, y = _cardan_deg(seg[f"{side}_upper_arm"], seg[f"{side}_forearm"], "ZXY").T
        out.update({f"{side}_elbow.flexion_deg": _included_deg(fk, skeleton, f"{s}Arm", f"{s}ForeArm", f"{s}Hand"),
                    f"{side}_elbow.pronation_deg": -m * y})
        z, x, y = _cardan_deg(seg[f"{side}_forearm_at_wrist"], seg[f"{side}_hand"], "ZXY").T
        out.update({f"{side}_wrist.flexion_deg": z, f"{side}_wrist.ulnar_deviation_deg": -m * x})
    z, x, y = _cardan_deg(seg["pelvis"], seg["thorax"], "ZXY").T
    out.update({"trunk.tilt_deg": -z, "trunk.side_bend_deg": x, "trunk.rotation_deg": y})
    z, x, y = _cardan_deg(seg["thorax"], seg["head"], "ZXY").T
    out.update({"neck.flexion_deg": -z, "neck.side_bend_deg": x, "neck.rotation_deg": y})
    y, x, z = _cardan_deg(world, seg["thorax"], "YXZ").T
    out.update({"trunk_world.tilt_deg": -z, "trunk_world.side_bend_deg": x, "trunk_world.rotation_deg": y})
    y, x, z = _cardan_deg(world, seg["pelvis"], "YXZ").T
    out.update({"pelvis.tilt_deg": -z, "pelvis.obliquity_deg": x, "pelvis.rotation_deg": y})
    return out


def angle_difference_deg(a, b):
    """a - b wrapped to (-180, 180] (angles near +-180 stay close)."""
    d = (np.asarray(a, float) - np.asarray(b, float) + 180.0) % 360.0 - 180.0
    return np.where(d == -180.0, 180.0, d)


def compare_joint_angles(skeleton, performer, expert, measured=None):
    """{"performer", "expert", "difference"}: ``joint_angles_deg`` of both (F frames each) and performer minus
    expert (``angle_difference_deg``). ``measured`` (F,) bool: frames whose performer posture was measured; the
    others (held from a neighbour) are NaN."""
    perf = joint_angles_deg(skeleton, performer)
    exp = joint_angles_deg(skeleton, expert)
    if measured is not None:
        for values in perf.values():
            values[~np.asarray(measured, bool)] = np.nan
    return {"performer": perf, "expert": exp, "difference": {k: angle_difference_deg(perf[k], exp[k]) for k in perf}}
