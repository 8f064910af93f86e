"""Joint-angle limits: swing-twist ranges in an anatomical frame per joint.

Representation
--------------
A joint's local rotation q (relative to its rest frame) is split as
``q = swing * twist``: *twist* about the bone's own axis ``t`` (rest direction
head -> tail) and *swing* about an axis perpendicular to it. The swing rotation
vector is written in two components along axes ``a`` and ``b``, with

* ``a`` = the body's lateral axis (towards the body's left) made perpendicular
  to ``t``, or the body's forward axis where the bone itself is lateral (arms);
* ``b`` = ``t x a``.

Each joint has ranges ``[lo, hi]`` in degrees for (swing_a, twist, swing_b),
measured from the skeleton's rest pose. A posture is within limits when all
three components are; projection clips each component to its range (the
Euclidean projection in these coordinates) and recomposes the rotation.

Right-side limits are mirrored from the left by the body's sagittal plane, with
signs worked out from the actual rest frames, so both sides mean the same
anatomical range.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError, SkeletonMismatchError
from .rotations import from_swing_twist, matrix_swing_twist, swing_twist
from .skeleton import PostureSequence, rest_world_rotations, forward_kinematics

COMPONENTS = ("swing_a", "twist", "swing_b")


@dataclass(frozen=True)
class JointLimits:
    joint_names: tuple
    frames_local: np.ndarray  # (J, 3, 3) rows a, t, b in each joint's rest frame
    lower_deg: np.ndarray  # (J, 3) for (swing_a, twist, swing_b)
    upper_deg: np.ndarray  # (J, 3)

    def __post_init__(self):
        lo = np.asarray(self.lower_deg, dtype=float)
        hi = np.asarray(self.upper_deg, dtype=float)
        if lo.shape != hi.shape or lo.shape != (len(self.joint_names), 3):
            raise ParameterError("`lower_deg`/`upper_deg` must have shape (J, 3).")
        if np.any(lo > hi):
            bad = [self.joint_names[j] for j in np.nonzero(np.any(lo > hi, axis=1))[0]]
            raise ParameterError(f"lower limit above upper limit for {bad}.")
        object.__setattr__(self, "lower_deg", lo)
        object.__setattr__(self, "upper_deg", hi)

    def components_deg(self, local_rotations_wxyz):
        """(..., J, 4) local rotations -> (..., J, 3) (swing_a, twist, swing_b) in degrees."""
        q = np.asarray(local_rotations_wxyz, dtype=float)
        frames = self.frames_local
        t = np.broadcast_to(frames[:, 1], q.shape[:-1] + (3,))
        swing, twist_rad = swing_twist(q, t)
        sa = np.sum(swing * frames[:, 0], axis=-1)
        sb = np.sum(swing * frames[:, 2], axis=-1)
        return np.degrees(np.stack([sa, twist_rad, sb], axis=-1))

    def violation_deg(self, local_rotations_wxyz):
        """(..., J) largest excess over any range, 0 where the joint is within limits."""
        c = self.components_deg(local_rotations_wxyz)
        excess = np.maximum(self.lower_deg - c, 0) + np.maximum(c - self.upper_deg, 0)
        return excess.max(axis=-1)

    def joint_violation_deg(self, local_rotations_wxyz, joint):
        """(...,) excess over the limits of one joint, for (..., 4) local rotations of that joint; ``joint``
        an index, or an integer array of the rotations' leading shape (one joint per rotation)."""
        q = np.asarray(local_rotations_wxyz, dtype=float)
        frame = np.broadcast_to(self.frames_local[joint], q.shape[:-1] + (3, 3))
        return self._joint_excess(*swing_twist(q, frame[..., 1, :]), frame, joint)

    def matrix_violation_deg(self, local_rotations, joint):
        """``joint_violation_deg`` of (..., 3, 3) local rotation matrices (numpy, no scipy: the BP hot path)."""
        m = np.asarray(local_rotations, dtype=float)
        frame = np.broadcast_to(self.frames_local[joint], m.shape[:-2] + (3, 3))
        return self._joint_excess(*matrix_swing_twist(m, frame[..., 1, :]), frame, joint)

    def _joint_excess(self, swing, twist_rad, frame, joint):
        c = np.degrees(np.stack([np.einsum("...i,...i->...", swing, frame[..., 0, :]), twist_rad,
                                 np.einsum("...i,...i->...", swing, frame[..., 2, :])], axis=-1))
        excess = np.maximum(self.lower_deg[joint] - c, 0) + np.maximum(c - self.upper_deg[joint], 0)
        return excess.max(axis=-1)

    def within(self, local_rotations_wxyz, tolerance_deg=1e-6):
        return self.violation_deg(local_rotations_wxyz) <= tolerance_deg

    def from_components_deg(self, components_deg):
        """Inverse of :meth:`components_deg`: (..., J, 3) degrees -> (..., J, 4) wxyz."""
        rad = np.radians(np.asarray(components_deg, dtype=float))
        frames = self.frames_local
        swing = rad[..., 0:1] * frames[:, 0] + rad[..., 2:3] * frames[:, 2]
        t = np.broadcast_to(frames[:, 1], rad.shape[:-1] + (3,))
        return from_swing_twist(swing, rad[..., 1], t)

    def project(self, local_rotations_wxyz):
        """Clip every component to its range; rotations already within limits are returned unchanged."""
        q = np.asarray(local_rotations_wxyz, dtype=float)
        c = self.components_deg(q)
        clipped = np.clip(c, self.lower_deg, self.upper_deg)
        inside = np.all(np.isclose(c, clipped), axis=-1)
        return np.where(inside[..., None], q, self.from_components_deg(clipped))

    def project_postures(self, postures):
        return PostureSequence(postures.root_translation_m, self.project(postures.local_rotations_wxyz),
                               postures.fps, postures.start_frame)


def body_axes(skeleton, left_joint, right_joint, up_world=(0.0, 0.0, 1.0)):
    """(left, up, forward) unit vectors in world at rest, from a left/right joint pair.

    ``forward = left x up``: a body facing -Y with +Z up has its left at +X.
    """
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1)).joint_xyz_m[0]
    up = np.asarray(up_world, dtype=float)
    up /= np.linalg.norm(up)
    left = rest[skeleton.index(left_joint)] - rest[skeleton.index(right_joint)]
    left -= up * (left @ up)
    if np.linalg.norm(left) < 1e-6:
        raise SkeletonMismatchError(f"'{left_joint}' and '{right_joint}' coincide at rest; no lateral axis.")
    left /= np.linalg.norm(left)
    return left, up, np.cross(left, up)


def limit_frames(skeleton, left, forward):
    """(J, 3, 3) rows (a, t, b) in each joint's rest frame (see module docstring)."""
    rest_r = rest_world_rotations(skeleton)
    tails = skeleton.rest_tail_offsets_m
    frames = np.empty((skeleton.n_joints, 3, 3))
    for j in range(skeleton.n_joints):
        n = np.linalg.norm(tails[j])
        t = tails[j] / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
        lat = rest_r[j].T @ left
        if abs(lat @ t) > 0.8:
            lat = rest_r[j].T @ forward
        a = lat - t * (lat @ t)
        a /= np.linalg.norm(a)
        frames[j] = np.stack([a, t, np.cross(t, a)])
    return frames


def mirror_name(name):
    for a, b in (("Left", "Right"), ("Right", "Left")):
        if name.startswith(a):
            return b + name[len(a):]
    if len(name) > 1 and name[0] in "LR" and name[1].isupper():
        return {"L": "R", "R": "L"}[name[0]] + name[1:]
    return None


def build_limits(skeleton, left_side_deg, default_deg=(-180.0, 180.0), left_joint="LeftUpLeg",
                 right_joint="RightUpLeg", up_world=(0.0, 0.0, 1.0)):
    """Limits from a table ``{joint: ((lo, hi) swing_a, (lo, hi) twist, (lo, hi) swing_b)}``.

    Entries for left-side joints are mirrored onto their right-side twins; joints
    with no entry get ``default_deg`` on every component.
    """
    left, up, forward = body_axes(skeleton, left_joint, right_joint, up_world)
    frames = limit_frames(skeleton, left, forward)
    rest_r = rest_world_rotations(skeleton)
    lo = np.full((skeleton.n_joints, 3), float(default_deg[0]))
    hi = np.full((skeleton.n_joints, 3), float(default_deg[1]))
    mirror = np.eye(3) - 2 * np.outer(left, left)
    for name, ranges in left_side_deg.items():
        if name not in skeleton.joint_names:
            continue
        j = skeleton.index(name)
        rng = np.asarray(ranges, dtype=float)
        lo[j], hi[j] = rng[:, 0], rng[:, 1]
        twin = mirror_name(name)
        if twin is None or twin not in skeleton.joint_names or twin in left_side_deg:
            continue
        k = skeleton.index(twin)
        for c in range(3):
            e_left = rest_r[j] @ frames[j, c]
            e_right = rest_r[k] @ frames[k, c]
            # Axial vectors mirror as -M v, so the right axis matching the left one is -M e_left.
            sign = float(np.sign(e_right @ (-mirror @ e_left)))
            if sign >= 0:
                lo[k, c], hi[k, c] = lo[j, c], hi[j, c]
            else:
                lo[k, c], hi[k, c] = -hi[j, c], -lo[j, c]
    return JointLimits(skeleton.joint_names, frames, lo, hi)


# Human ranges for the CMU mocap skeleton, degrees from its rest pose (a T-pose with the legs
# ~20 deg apart), left side; the right side is mirrored. Rows: (swing_a, twist, swing_b).
# Legs and trunk: swing_a > 0 bends the bone backwards for legs (knee flexion, hip extension)
# and forwards for the trunk and neck; legs: swing_b > 0 abducts. Arms (bone lateral):
# swing_a > 0 raises the arm, swing_b > 0 brings it forwards. Hands and fingers have
# near-zero-length bones in CMU files, so their axes are ill-defined: wide ranges.
CMU_LEFT_LIMITS_DEG = {
    "LHipJoint": ((-15, 15), (-15, 15), (-15, 15)),
    "LeftUpLeg": ((-125, 35), (-50, 45), (-45, 55)),
    "LeftLeg": ((-5, 155), (-30, 30), (-15, 15)),
    "LeftFoot": ((-45, 60), (-35, 35), (-40, 40)),
    "LeftToeBase": ((-60, 60), (-20, 20), (-30, 30)),
    "LowerBack": ((-30, 50), (-40, 40), (-35, 35)),
    "Spine": ((-30, 50), (-40, 40), (-35, 35)),
    "Spine1": ((-30, 50), (-40, 40), (-35, 35)),
    "Neck": ((-50, 60), (-70, 70), (-45, 45)),
    "Neck1": ((-50, 60), (-70, 70), (-45, 45)),
    "Head": ((-50, 60), (-70, 70), (-45, 45)),
    "LeftShoulder": ((-20, 40), (-30, 30), (-30, 30)),
    "LeftArm": ((-110, 100), (-135, 135), (-60, 150)),
    "LeftForeArm": ((-20, 100), (-90, 90), (-20, 160)),
    "LeftHand": ((-90, 90), (-90, 90), (-90, 90)),
}


def cmu_default_limits(skeleton, up_world=(0.0, 0.0, 1.0)):
    """Human joint limits for a skeleton with CMU joint names (root and fingers unconstrained)."""
    return build_limits(skeleton, CMU_LEFT_LIMITS_DEG, left_joint="LeftUpLeg", right_joint="RightUpLeg",
                        up_world=up_world)
