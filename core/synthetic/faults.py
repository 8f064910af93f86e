"""Coaching faults on real motion: named sets of joint changes over a window tied to the motion's phases.

A fault (``FaultSpec``) changes anatomical swing-twist components (``body.joint_limits``: swing_a, twist,
swing_b in each joint's anatomical frame, as ``real_pairs.JointFault``) by ``weight x amplitude_deg`` on a window
between two phase events (``core.phases``), full amplitude from ``start`` to ``end`` and raised-cosine ramps of
``ramp_s`` outside. Joints are named by side: "Lead..." is the left for a right-handed golfer or pitcher (the
golfer's target side, the pitcher's glove and stride side), "Trail..." the other; central joints (trunk, neck)
get their lateral bend (swing_b) and turn (twist) mirrored for a left-hander, so "towards the target" holds.

Contacts are kept (``apply_fault``), in this order:
* planted feet (the clean motion's ankle under ``FootContact.speed_m_per_s`` and within ``height_m`` of its
  lowest): when the fault changes a leg, the root shifts so that leg's planted ankle stays; every other planted
  leg is re-solved by two-bone IK (``body.ik``) with the foot's world orientation kept;
* both hands on the club (golf): the arm the fault does not change follows the other, by two-bone IK, so its
  hand keeps its offset and orientation in the other hand's frame.
The fault's own joints keep their asked change exactly; compensating joints may leave the human joint limits,
which ``info.limit_excess_deg`` reports (degrees beyond the clean motion's own excess).

Visibility (``fault_visibility_px``): the largest change of any joint's projection over the frames, in pixels;
``standard_views`` gives face-on, down-the-line and oblique (45 deg) cameras around the performer.
"""

from dataclasses import dataclass

import numpy as np

from ..body.ik import local_from_world, two_bone_ik
from ..body.joint_limits import COMPONENTS, cmu_default_limits, mirror_name
from ..body.skeleton import PostureSequence, facing_azimuth_rad, forward_kinematics
from ..camera.pinhole import look_at_camera
from ..errors import ParameterError
from .real_pairs import fault_profile

CENTRAL_MIRRORED = ("twist", "swing_b")  # a central joint's turn and side bend change sign for a left-hander


@dataclass(frozen=True, kw_only=True)
class JointChange:
    joint: str  # "LeadForeArm", "TrailUpLeg", "Spine1", ...
    component: str
    weight: float = 1.0  # the change is weight x amplitude_deg

    def __post_init__(self):
        if self.component not in COMPONENTS:
            raise ParameterError(f"`component` must be one of {COMPONENTS}, got {self.component!r}.")


@dataclass(frozen=True, kw_only=True)
class FaultSpec:
    """A named fault. ``start`` / ``end``: an event name, or (event_a, event_b, fraction) for a time between."""

    name: str
    description: str
    changes: tuple
    start: object
    end: object
    amplitude_range_deg: tuple = (5.0, 20.0)
    ramp_s: float = 0.1
    hands_on_club: bool = False
    angle: str | None = None  # the joint angle it changes (``body.joint_angles``; "lead_"/"trail_" for the side)

    def __post_init__(self):
        if not self.changes:
            raise ParameterError(f"fault '{self.name}': `changes` is empty.")
        lo, hi = self.amplitude_range_deg
        if not 0 < lo <= hi:
            raise ParameterError(f"fault '{self.name}': `amplitude_range_deg` needs 0 < low <= high.")
        if self.ramp_s < 0:
            raise ParameterError(f"fault '{self.name}': `ramp_s` must be >= 0.")


@dataclass(frozen=True, kw_only=True)
class FootContact:
    speed_m_per_s: float = 0.3
    height_m: float = 0.10  # a golfer's lead foot rolls: its toe and ankle rise 5-9 cm while it stays down

    def __post_init__(self):
        if not (self.speed_m_per_s > 0 and self.height_m > 0):
            raise ParameterError("`speed_m_per_s` and `height_m` must be positive.")


@dataclass(frozen=True, kw_only=True)
class FaultInfo:
    fault: str
    amplitude_deg: float
    window: tuple  # (first, last) frames at full amplitude
    ramp_frames: int
    segments: tuple  # the bones the fault changes
    compensating: tuple  # the bones moved to keep contacts
    max_hand_drift_m: float  # change of the trail hand's offset from the lead hand (0 without hands on club)
    max_foot_drift_m: float  # largest move of a planted ankle
    limit_excess_deg: dict  # joint -> degrees beyond its limits (beyond the clean motion's own excess)


def _c(joint, component, weight=1.0):
    return JointChange(joint=joint, component=component, weight=weight)


GOLF_FAULTS = {f.name: f for f in (
    FaultSpec(name="chicken_wing", description="lead elbow flexed through impact",
              changes=(_c("LeadForeArm", "swing_b"),), start=("downswing_start", "impact", 0.6),
              end=("impact", "finish", 0.3), hands_on_club=True, angle="lead_elbow.flexion_deg"),
    FaultSpec(name="early_extension", description="pelvis towards the ball, trunk rising in the downswing",
              changes=(_c("LowerBack", "swing_a", -1.0), _c("LeadUpLeg", "swing_a", 0.7)),
              start="downswing_start", end="impact", hands_on_club=True, angle="trunk.tilt_deg"),
    FaultSpec(name="straight_trail_knee", description="trail knee straightened in the backswing",
              changes=(_c("TrailLeg", "swing_a", -1.0),), start=("takeaway", "top", 0.5), end="top",
              hands_on_club=True, angle="trail_knee.flexion_deg"),
    FaultSpec(name="reverse_spine", description="upper body leaning towards the target at the top",
              changes=(_c("Spine", "swing_b", 0.5), _c("Spine1", "swing_b", 0.5)),
              start=("takeaway", "top", 0.7), end="downswing_start", hands_on_club=True,
              angle="trunk.side_bend_deg"),
    FaultSpec(name="sway", description="pelvis away from the target in the backswing",
              changes=(_c("LeadUpLeg", "swing_b", 1.0),), start=("takeaway", "top", 0.5), end="top",
              amplitude_range_deg=(3.0, 10.0), hands_on_club=True, angle="lead_hip.abduction_deg"),
    FaultSpec(name="over_the_top", description="trail elbow out and shoulders open early in the downswing",
              changes=(_c("TrailArm", "swing_a", 1.0), _c("Spine1", "twist", 0.5)), start="downswing_start",
              end=("downswing_start", "impact", 0.6), hands_on_club=True, angle="trail_shoulder.abduction_deg"),
    FaultSpec(name="early_release", description="lead wrist uncocked before impact",
              changes=(_c("LeadHand", "swing_a", -1.0),), start=("downswing_start", "impact", 0.3), end="impact",
              hands_on_club=True, angle="lead_wrist.flexion_deg"),
    FaultSpec(name="head_lift", description="head up before impact",
              changes=(_c("Neck", "swing_a", -0.5), _c("Head", "swing_a", -0.5)),
              start=("downswing_start", "impact", 0.6), end="impact", hands_on_club=True,
              angle="neck.flexion_deg"),
)}

PITCH_FAULTS = {f.name: f for f in (
    FaultSpec(name="early_trunk_rotation", description="trunk turned towards the plate before foot plant",
              changes=(_c("LowerBack", "twist", 0.3), _c("Spine", "twist", 0.35), _c("Spine1", "twist", 0.35)),
              start=("leg_lift", "foot_plant", 0.5), end="foot_plant", angle="trunk.rotation_deg"),
    FaultSpec(name="low_elbow", description="throwing elbow low at foot plant",
              changes=(_c("TrailArm", "swing_a", -1.0),), start=("leg_lift", "foot_plant", 0.7),
              end=("foot_plant", "release", 0.5), angle="trail_shoulder.abduction_deg"),
    FaultSpec(name="collapsing_front_knee", description="front knee flexing after foot plant",
              changes=(_c("LeadLeg", "swing_a", 1.0),), start=("foot_plant", "release", 0.5), end="follow_through",
              angle="lead_knee.flexion_deg"),
)}


def side_joint(name, handedness="right"):
    """'LeadArm' -> 'LeftArm' for a right-hander ('RightArm' for a left-hander); other names unchanged."""
    for prefix, sides in (("Lead", ("Left", "Right")), ("Trail", ("Right", "Left"))):
        if name.startswith(prefix):
            return sides[handedness == "left"] + name[len(prefix):]
    return name


def side_angle(name, handedness="right"):
    """'lead_elbow.flexion_deg' -> 'left_elbow.flexion_deg' for a right-hander; other names unchanged."""
    for prefix, sides in (("lead_", ("left_", "right_")), ("trail_", ("right_", "left_"))):
        if name.startswith(prefix):
            return sides[handedness == "left"] + name[len(prefix):]
    return name


def fault_window(fault, phases):
    """(first, last) integer frames of full amplitude, from the phase events (a ``PhaseResult``)."""
    def edge(spec):
        if isinstance(spec, str):
            return phases.frame(spec)
        a, b, frac = spec
        return (1 - frac) * phases.frame(a) + frac * phases.frame(b)
    first, last = int(round(edge(fault.start))), int(round(edge(fault.end)))
    if last < first:
        raise ParameterError(f"fault '{fault.name}': its window ends (frame {last}) before it starts ({first}).")
    return first, last


def _planted(x_ankle, fps, contact):
    """(F,) bool: the ankle rests on the ground (slow and near its lowest)."""
    speed = np.linalg.norm(np.gradient(x_ankle, axis=0), axis=-1) * fps
    return (speed < contact.speed_m_per_s) & (x_ankle[:, 2] < x_ankle[:, 2].min() + contact.height_m)


def apply_fault(skeleton, postures, fault, amplitude_deg, phases, handedness=None, contact=None, limits=None):
    """``postures`` with ``fault`` at ``amplitude_deg``, contacts kept (module docstring): (PostureSequence, FaultInfo).

    ``phases``: ``core.phases.detect_phases``'s result for ``postures`` (its handedness is used unless given).
    """
    if not np.isfinite(amplitude_deg):
        raise ParameterError(f"`amplitude_deg` must be finite, got {amplitude_deg}.")
    hand = handedness or phases.handedness or "right"
    contact = FootContact() if contact is None else contact
    limits = cmu_default_limits(skeleton) if limits is None else limits
    first, last = fault_window(fault, phases)
    ramp = int(round(fault.ramp_s * postures.fps))
    n = postures.n_frames
    if last >= n:
        raise ParameterError(f"fault '{fault.name}' ends at frame {last}, after the motion's {n}.")
    w = fault_profile(n, first, last, ramp)
    on = np.nonzero(w > 0)[0]
    comps = limits.components_deg(postures.local_rotations_wxyz[on])
    joints = []
    for ch in fault.changes:
        j = skeleton.index(side_joint(ch.joint, hand))
        sign = -1.0 if hand == "left" and ch.component in CENTRAL_MIRRORED and mirror_name(
            skeleton.joint_names[j]) is None else 1.0
        comps[:, j, COMPONENTS.index(ch.component)] += sign * ch.weight * amplitude_deg * w[on]
        joints.append(j)
    local = np.array(postures.local_rotations_wxyz)
    local[np.ix_(on, sorted(set(joints)))] = limits.from_components_deg(comps)[:, sorted(set(joints))]
    faulty = PostureSequence(postures.root_translation_m, local, postures.fps, postures.start_frame)
    clean_fk = forward_kinematics(skeleton, postures)
    faulty, compensating, foot_drift = _keep_feet(skeleton, clean_fk, faulty, set(joints), on, hand, contact)
    hand_drift = 0.0
    if fault.hands_on_club:
        faulty, arm, hand_drift = _keep_hands(skeleton, clean_fk, faulty, set(joints), on, hand)
        compensating += arm
    excess = limits.violation_deg(faulty.local_rotations_wxyz) - limits.violation_deg(postures.local_rotations_wxyz)
    worst = excess.max(axis=0)
    info = FaultInfo(fault=fault.name, amplitude_deg=float(amplitude_deg), window=(first, last), ramp_frames=ramp,
                     segments=tuple(skeleton.joint_names[j] for j in dict.fromkeys(joints)),
                     compensating=tuple(compensating), max_hand_drift_m=hand_drift, max_foot_drift_m=foot_drift,
                     limit_excess_deg={skeleton.joint_names[j]: float(worst[j]) for j in np.nonzero(worst > 0.5)[0]})
    return faulty, info


def _legs(skeleton, hand):
    out = []
    for side in ("Lead", "Trail"):
        names = [side_joint(side + s, hand) for s in ("UpLeg", "Leg", "Foot", "ToeBase")]
        out.append([skeleton.index(nm) for nm in names if nm in skeleton.joint_names])
    return out


def _keep_feet(skeleton, clean_fk, faulty, changed, on, hand, contact):
    """Planted ankles back where they were: the root shifts for a changed leg, IK for the other planted legs."""
    fk = forward_kinematics(skeleton, faulty)
    legs = _legs(skeleton, hand)
    # A foot rests when its ankle or its toe does (a golfer's lead heel comes up, the ball of the foot stays).
    planted = [np.logical_or.reduce([_planted(clean_fk.joint_xyz_m[:, j], faulty.fps, contact) for j in leg[2:]])
               for leg in legs]
    moved_legs = [k for k, leg in enumerate(legs) if changed & set(leg)]
    root = np.array(faulty.root_translation_m)
    shift = np.zeros((len(on), 3))
    count = np.zeros(len(on))
    for k in moved_legs:
        p = planted[k][on]
        shift[p] += (clean_fk.joint_xyz_m[on, legs[k][2]] - fk.joint_xyz_m[on, legs[k][2]])[p]
        count[p] += 1
    shift /= np.maximum(count, 1)[:, None]
    root[on] += shift
    x = np.array(fk.joint_xyz_m)
    x[on] += shift[:, None, :]
    world_r = np.array(fk.rotation_matrices)
    local = np.array(faulty.local_rotations_wxyz)
    compensating = [f"{skeleton.joint_names[0]} (shifted)"] if np.abs(shift).max() > 1e-6 else []
    for k, leg in enumerate(legs):
        frames = on[planted[k][on]]
        if len(frames) == 0 or np.abs(x[frames, leg[2]] - clean_fk.joint_xyz_m[frames, leg[2]]).max() < 1e-6 and (
                k not in moved_legs):
            continue
        keep_r = clean_fk.rotation_matrices[frames][:, leg[2:]]  # the foot keeps its world orientation
        if k not in moved_legs:
            two_bone_ik(x, world_r, leg, clean_fk.joint_xyz_m[frames, leg[2]], frames)
        world_r[np.ix_(frames, leg[2:])] = keep_r
        local[np.ix_(frames, leg[:3])] = local_from_world(skeleton, world_r[frames], leg[:3])
        compensating += [skeleton.joint_names[j] for j in (leg[:2] if k not in moved_legs else leg[2:3])]
    out = PostureSequence(root, local, faulty.fps, faulty.start_frame)
    new_x = forward_kinematics(skeleton, out).joint_xyz_m
    drift = 0.0
    for k, leg in enumerate(legs):
        p = planted[k]
        if p.any():
            moved = np.linalg.norm(new_x[p][:, leg[2:]] - clean_fk.joint_xyz_m[p][:, leg[2:]], axis=-1)
            drift = max(drift, float(moved.max()))
    return out, compensating, drift


def _club_offset(x, r, lead, trail):
    """The trail hand's place and frame in the lead hand's frame: ((F, 3), (F, 3, 3))."""
    rt = np.swapaxes(r[:, lead], -1, -2)
    return np.einsum("fab,fb->fa", rt, x[:, trail] - x[:, lead]), rt @ r[:, trail]


def _keep_hands(skeleton, clean_fk, faulty, changed, on, hand):
    """The arm the fault leaves alone follows the other so both hands stay on the club."""
    arms = [[skeleton.index(side_joint(side + s, hand)) for s in ("Arm", "ForeArm", "Hand")]
            for side in ("Lead", "Trail")]
    driver = 1 if (changed & set(arms[1])) and not (changed & set(arms[0])) else 0
    follower = 1 - driver
    drv, fol = arms[driver][2], arms[follower][2]
    off, off_r = _club_offset(clean_fk.joint_xyz_m, clean_fk.rotation_matrices, drv, fol)
    fk = forward_kinematics(skeleton, faulty)
    x, world_r = np.array(fk.joint_xyz_m), np.array(fk.rotation_matrices)
    target = x[on, drv] + np.einsum("fab,fb->fa", world_r[on, drv], off[on])
    if np.abs(target - x[on, fol]).max() < 1e-6:  # the fault moved neither hand relative to the other
        return faulty, [], 0.0
    two_bone_ik(x, world_r, arms[follower], target, on)
    world_r[on, fol] = world_r[on, drv] @ off_r[on]
    local = np.array(faulty.local_rotations_wxyz)
    local[np.ix_(on, arms[follower])] = local_from_world(skeleton, world_r[on], arms[follower])
    out = PostureSequence(faulty.root_translation_m, local, faulty.fps, faulty.start_frame)
    new = forward_kinematics(skeleton, out)
    before = np.linalg.norm(clean_fk.joint_xyz_m[:, arms[1][2]] - clean_fk.joint_xyz_m[:, arms[0][2]], axis=-1)
    after = np.linalg.norm(new.joint_xyz_m[:, arms[1][2]] - new.joint_xyz_m[:, arms[0][2]], axis=-1)
    return out, [skeleton.joint_names[j] for j in arms[follower][:2]], float(np.abs(after - before).max())


def fault_visibility_px(skeleton, clean, faulty, camera, frames=None):
    """The largest change of a joint's projection (px) over ``frames`` (default: all) between two motions."""
    frames = np.arange(clean.n_frames) if frames is None else np.asarray(frames, dtype=int)
    a = camera.project(forward_kinematics(skeleton, clean.select(frames)).joint_xyz_m)[0]
    b = camera.project(forward_kinematics(skeleton, faulty.select(frames)).joint_xyz_m)[0]
    return float(np.nanmax(np.linalg.norm(a - b, axis=-1)))


def standard_views(skeleton, postures, handedness="right", width_px=160, height_px=120, distance_m=5.5,
                   elevation_deg=5.0, fov_x_deg=40.0):
    """{"face_on", "down_the_line", "oblique"}: cameras around the performer at the first frame's facing (the
    address), the last two on the trail side (behind the hands, looking along the target line)."""
    first = postures.select([0])
    x = forward_kinematics(skeleton, postures).joint_xyz_m
    centre = x[:, 0].mean(axis=0)
    target = np.array([centre[0], centre[1], 0.5 * (x[..., 2].min() + x[..., 2].max())])
    front = facing_azimuth_rad(skeleton, first)
    trail = -1.0 if handedness == "right" else 1.0  # the right side is at front - 90 deg
    el = np.radians(elevation_deg)
    views = {}
    for name, turn_deg in (("face_on", 0.0), ("down_the_line", 90.0), ("oblique", 45.0)):
        az = front + trail * np.radians(turn_deg)
        eye = target + distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        views[name] = look_at_camera(eye, target, fov_x_deg=fov_x_deg, width_px=width_px, height_px=height_px)
    return views
