"""Key events of a motion found from the motion itself: golf swing, baseball pitch, or the still poses of any motion.

``detect_phases(skeleton, postures, motion=...)`` runs forward kinematics (world Z up, metres) and reads a few
curves: joint heights and speeds (central differences, Gaussian-smoothed over ``PhaseParams.smoothing_frames``).
Frames are fractional where an event lies between two frames (a threshold crossing is interpolated linearly, an
extremum by a parabola through the three frames around it).

Events (lead = the left side for a right-handed golfer; the stride leg = the left for a right-handed pitcher,
the throwing hand the right; the parameters are ``PhaseParams``'s):

* golf ``address``: the last frame of the still hold before the takeaway (the set-up pose just before the club
  moves); ``takeaway``: the lead hand's speed crosses ``hand_still_m_per_s`` upwards, the last time before the
  backswing's fastest; ``top``: the lead hand's highest point before its fastest (the downswing);
  ``downswing_start``: the lead hand has dropped ``downswing_drop_m`` below its height at the top (the hands
  clearly on their way down; the pelvis turns back a few frames earlier, given in the event's evidence);
  ``impact``: the lead hand's lowest point between the top and 0.2 s after its fastest (it comes back to about its
  address place); ``finish``: the first local minimum of the lead hand's speed after impact that is under
  ``finish_speed_fraction`` of its speed at impact (the swing comes to rest).
* pitch ``set``: the last still frame (mean joint speed under ``still_m_per_s``) before the leg lift;
  ``leg_lift``: the stride knee's highest point; ``foot_plant``: after the leg lift, the stride ankle is back
  within ``plant_height_m`` of its stance height and its speed falls under ``plant_speed_m_per_s``; ``release``:
  the throwing hand's fastest after the leg lift; ``follow_through``: the first local minimum of the mean joint
  speed after release (the end of the follow-through).
* generic ``still_k``: local minima of the mean joint speed, at least ``min_separation_s`` apart and
  ``min_prominence_m_per_s`` deep.

Handedness: a right-handed golfer's hands go to their right on the backswing (measured in the address frame's
left-right axis, from the hips); a right-handed pitcher lifts the left knee. ``handedness`` overrides it.
"auto" tries golf, then pitch (each needs its signature: hands together that rise and come back for golf; a
knee lift then a fast hand for a pitch), else generic. A motion with no event gives ``PhaseStatus.NO_PHASE``
and a message, never invented times. ``user_frames`` (event name -> frame) win over detection.
"""

import logging
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from .body.skeleton import forward_kinematics, match_joint_names
from .errors import ParameterError
from .status import PhaseStatus

log = logging.getLogger(__name__)

MOTIONS = ("auto", "golf", "pitch", "generic")
GOLF_EVENTS = ("address", "takeaway", "top", "downswing_start", "impact", "finish")
PITCH_EVENTS = ("set", "leg_lift", "foot_plant", "release", "follow_through")
NEEDED_JOINTS = ("LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg", "LeftFoot", "RightFoot", "LeftHand", "RightHand")


@dataclass(frozen=True, kw_only=True)
class PhaseParams:
    """Thresholds of the event definitions (module docstring); speeds in m/s, so they do not depend on fps."""

    smoothing_frames: float = 1.0  # Gaussian std on the speed curves: one frame of capture jitter
    still_m_per_s: float = 0.15  # mean joint speed under it: still (5 mm per frame at 30 fps, ``real_pairs``)
    hand_still_m_per_s: float = 0.15  # lead hand speed under it: the club has not left the ball
    downswing_drop_m: float = 0.03
    finish_speed_fraction: float = 0.25
    plant_speed_m_per_s: float = 0.5
    plant_height_m: float = 0.03
    min_separation_s: float = 0.33
    min_prominence_m_per_s: float = 0.1
    moving_m_per_s: float = 0.3  # a motion whose mean joint speed never reaches it has no phase
    golf_hands_apart_m: float = 0.3  # both hands on the club: 95th percentile of their distance under it
    golf_rise_m: float = 0.35  # the lead hand's rise from address to the top, at least
    pitch_knee_rise_m: float = 0.3
    pitch_hand_speed_m_per_s: float = 5.0

    def __post_init__(self):
        for name in ("still_m_per_s", "hand_still_m_per_s", "downswing_drop_m", "plant_speed_m_per_s",
                     "plant_height_m", "min_separation_s", "moving_m_per_s", "golf_hands_apart_m", "golf_rise_m",
                     "pitch_knee_rise_m", "pitch_hand_speed_m_per_s"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"`{name}` must be positive, got {getattr(self, name)}.")
        if self.smoothing_frames < 0 or self.min_prominence_m_per_s < 0:
            raise ParameterError("`smoothing_frames` and `min_prominence_m_per_s` must be >= 0.")
        if not 0 < self.finish_speed_fraction < 1:
            raise ParameterError(f"`finish_speed_fraction` must be in (0, 1), got {self.finish_speed_fraction}.")


@dataclass(frozen=True, kw_only=True)
class PhaseEvent:
    name: str
    frame: float  # fractional frame index into the postures (0 = the first posture)
    source: str  # "detected" or "user"
    evidence: str  # the curve value that placed it, for a reader to check


@dataclass(frozen=True, kw_only=True)
class PhaseResult:
    status: PhaseStatus
    message: str
    motion: str  # "golf", "pitch", "generic", or the asked motion when none was found
    handedness: str | None  # "right" / "left" for golf and pitch
    events: tuple = ()  # PhaseEvent, in time order

    def names(self):
        return tuple(e.name for e in self.events)

    def frame(self, name):
        for e in self.events:
            if e.name == name:
                return e.frame
        raise ParameterError(f"no phase event {name!r}; found: {', '.join(self.names()) or 'none'}.")

    def frames(self):
        return {e.name: e.frame for e in self.events}


class _Curves:
    """Joint positions and smoothed speeds of one motion."""

    def __init__(self, skeleton, postures, params):
        self.skeleton = skeleton
        self.fps = postures.fps
        self.x = forward_kinematics(skeleton, postures).joint_xyz_m
        self.n = len(self.x)
        self.params = params

    def smooth(self, y):
        s = self.params.smoothing_frames
        return gaussian_filter1d(y, s, mode="nearest") if s > 0 and len(y) > 1 else y

    def pos(self, name):
        return self.x[:, self.skeleton.index(name)]

    def speed(self, name):
        return self.smooth(self._speed(self.pos(name)))

    def mean_speed(self):
        return self.smooth(self._speed(self.x).mean(axis=1))

    def _speed(self, p):
        if self.n < 2:
            return np.zeros(p.shape[:-1])
        return np.linalg.norm(np.gradient(p, axis=0), axis=-1) * self.fps


def _parabolic(y, i):
    """Sub-frame position of the extremum at integer ``i`` of ``y`` (a parabola through i-1, i, i+1)."""
    if i <= 0 or i >= len(y) - 1:
        return float(i)
    a, b, c = y[i - 1], y[i], y[i + 1]
    den = a - 2 * b + c
    return float(i) if den == 0 else float(i + np.clip(0.5 * (a - c) / den, -0.5, 0.5))


def _crossing(y, i, level):
    """Sub-frame where ``y`` crosses ``level`` between frames i-1 and i."""
    if i <= 0 or y[i] == y[i - 1]:
        return float(i)
    return float(i - 1 + np.clip((level - y[i - 1]) / (y[i] - y[i - 1]), 0.0, 1.0))


def _local_minima(y, start, distance=1, prominence=None):
    """Indices >= ``start`` of the local minima of ``y`` (plateaus at their middle)."""
    idx, _ = find_peaks(-np.asarray(y), distance=max(int(distance), 1), prominence=prominence)
    return idx[idx >= start]


def _event(name, frame, evidence):
    return PhaseEvent(name=name, frame=float(frame), source="detected", evidence=evidence)


def _side(handedness, right_value, left_value):
    return right_value if handedness == "right" else left_value


def _golf(c, handedness):
    """(events, handedness, why-not message)."""
    p = c.params
    hands = np.linalg.norm(c.pos("LeftHand") - c.pos("RightHand"), axis=1)
    if np.percentile(hands, 95) > p.golf_hands_apart_m:
        return (), None, f"the hands are apart (95th percentile {np.percentile(hands, 95):.2f} m): no club held"
    if handedness is None:  # the hands go to the golfer's right on a right-hander's backswing
        left_axis = c.pos("LeftUpLeg")[0] - c.pos("RightUpLeg")[0]
        left_axis[2] = 0.0
        mid = 0.5 * (c.pos("LeftHand") + c.pos("RightHand"))
        top0 = int(np.argmax(mid[:int(np.argmax(c.smooth(c._speed(mid)))) + 1, 2]))
        handedness = "right" if (mid[top0] - mid[0]) @ left_axis < 0 else "left"
    lead = _side(handedness, "LeftHand", "RightHand")
    z, v = c.pos(lead)[:, 2], c.speed(lead)
    fastest = int(np.argmax(v))  # the downswing is the swing's fastest part
    if fastest < 2:
        return (), handedness, "the lead hand is fastest at the start: no backswing"
    top_i = int(np.argmax(z[:fastest + 1]))
    back_i = int(np.argmax(v[:top_i + 1]))  # the backswing's fastest: the address hold is before it
    hold = np.nonzero(v[:back_i + 1] < p.hand_still_m_per_s)[0]
    if len(hold) == 0:
        return (), handedness, "the lead hand never holds still before the top: no address"
    last_still = int(hold[-1])
    rise = z[top_i] - z[last_still]
    if rise < p.golf_rise_m:
        return (), handedness, f"the lead hand rises {rise:.2f} m from address to the top (< {p.golf_rise_m} m)"
    end = min(c.n, fastest + int(round(0.2 * c.fps)) + 1)
    impact_i = top_i + int(np.argmin(z[top_i:end]))
    if z[impact_i] - z[last_still] > p.golf_rise_m / 2:
        return (), handedness, "the lead hand does not come back down to the ball after the top"
    below = np.nonzero(z[top_i:impact_i + 1] < z[top_i] - p.downswing_drop_m)[0]
    down_i = top_i + int(below[0]) if len(below) else impact_i
    hold_start = last_still
    while hold_start > 0 and v[hold_start - 1] < p.hand_still_m_per_s:
        hold_start -= 1
    minima = [i for i in _local_minima(v, impact_i + 1) if v[i] < p.finish_speed_fraction * v[impact_i]]
    hips = c.pos("LeftUpLeg") - c.pos("RightUpLeg")
    yaw = np.unwrap(np.arctan2(hips[:, 1], hips[:, 0]))
    turn = np.sign(yaw[top_i] - yaw[last_still])
    pelvis_back = last_still + int(np.argmax(turn * yaw[last_still:impact_i + 1]))
    events = [
        _event("address", last_still, f"lead hand still (< {p.hand_still_m_per_s} m/s) on frames "
                                      f"{hold_start}-{last_still}"),
        _event("takeaway", _crossing(v, last_still + 1, p.hand_still_m_per_s),
               f"lead hand speed crosses {p.hand_still_m_per_s} m/s"),
        _event("top", _parabolic(z, top_i), f"lead hand highest before impact, {z[top_i]:.2f} m"),
        _event("downswing_start", _crossing(z, down_i, z[top_i] - p.downswing_drop_m),
               f"lead hand {p.downswing_drop_m * 100:.0f} cm below the top; the pelvis turned back at frame "
               f"{pelvis_back}"),
        _event("impact", _parabolic(z, impact_i), f"lead hand lowest after the top, {z[impact_i]:.2f} m, "
                                                  f"{v[impact_i]:.1f} m/s"),
    ]
    if minima:
        f = minima[0]
        events.append(_event("finish", _parabolic(v, f), f"lead hand speed at rest, {v[f]:.2f} m/s"))
    return tuple(events), handedness, ""


def _pitch(c, handedness):
    p = c.params
    knee_rise = {s: c.pos(f"{s}Leg")[:, 2] - np.median(c.pos(f"{s}Leg")[:, 2]) for s in ("Left", "Right")}
    if handedness is None:
        handedness = "right" if knee_rise["Left"].max() >= knee_rise["Right"].max() else "left"
    stride, throw = _side(handedness, ("Left", "RightHand"), ("Right", "LeftHand"))
    knee = c.pos(f"{stride}Leg")[:, 2]
    lift_i = int(np.argmax(knee))
    if knee_rise[stride][lift_i] < p.pitch_knee_rise_m:
        return (), handedness, f"no leg lift (the stride knee rises {knee_rise[stride][lift_i]:.2f} m)"
    hand_v = c.speed(throw)
    if lift_i >= c.n - 2:
        return (), handedness, "the motion ends at the leg lift"
    release_i = lift_i + int(np.argmax(hand_v[lift_i:]))
    if hand_v[release_i] < p.pitch_hand_speed_m_per_s:
        return (), handedness, f"no throw (the hand's fastest after the leg lift is {hand_v[release_i]:.1f} m/s)"
    ankle_z, ankle_v = c.pos(f"{stride}Foot")[:, 2], c.speed(f"{stride}Foot")
    stance = np.min(ankle_z)
    planted = np.nonzero((ankle_z[lift_i:] < stance + p.plant_height_m) & (ankle_v[lift_i:] < p.plant_speed_m_per_s))[0]
    if len(planted) == 0:
        return (), handedness, "the stride foot never comes to rest after the leg lift"
    plant_i = lift_i + int(planted[0])
    mean_v = c.mean_speed()
    still = np.nonzero(mean_v[:lift_i] < p.still_m_per_s)[0]
    events = []
    if len(still):
        events.append(_event("set", still[-1], f"mean joint speed under {p.still_m_per_s} m/s until here"))
    events += [
        _event("leg_lift", _parabolic(knee, lift_i), f"stride knee highest, {knee[lift_i]:.2f} m"),
        _event("foot_plant", _crossing(ankle_v, plant_i, p.plant_speed_m_per_s),
               f"stride ankle {ankle_z[plant_i]:.2f} m high, speed under {p.plant_speed_m_per_s} m/s"),
        _event("release", _parabolic(hand_v, release_i), f"throwing hand fastest, {hand_v[release_i]:.1f} m/s"),
    ]
    after = _local_minima(mean_v, release_i + 1)
    if len(after):
        events.append(_event("follow_through", _parabolic(mean_v, after[0]),
                             f"mean joint speed lowest after release, {mean_v[after[0]]:.2f} m/s"))
    return tuple(events), handedness, ""


def _generic(c):
    p = c.params
    v = c.mean_speed()
    minima = _local_minima(v, 0, distance=p.min_separation_s * c.fps, prominence=p.min_prominence_m_per_s)
    return tuple(_event(f"still_{k}", _parabolic(v, i), f"mean joint speed {v[i]:.2f} m/s")
                 for k, i in enumerate(minima))


def _with_user_frames(events, user_frames, n_frames):
    if not user_frames:
        return tuple(events)
    merged = {e.name: e for e in events}
    for name, frame in user_frames.items():
        f = float(frame)
        if not (np.isfinite(f) and 0 <= f <= n_frames - 1):
            raise ParameterError(f"`user_frames`[{name!r}] = {frame} is outside the motion's frames 0..{n_frames - 1}.")
        merged[str(name)] = PhaseEvent(name=str(name), frame=f, source="user", evidence="given by the user")
    return tuple(sorted(merged.values(), key=lambda e: e.frame))


def detect_phases(skeleton, postures, motion="auto", handedness=None, user_frames=None, params=None):
    """The key events of ``postures`` (see the module docstring) as a ``PhaseResult``.

    ``motion``: "auto", "golf", "pitch" or "generic"; ``handedness``: None (from the motion), "right" or "left";
    ``user_frames``: {event name: frame} that replace (or add to) the detected events.
    """
    if motion not in MOTIONS:
        raise ParameterError(f"`motion` must be one of {MOTIONS}, got {motion!r}.")
    if handedness not in (None, "right", "left"):
        raise ParameterError(f"`handedness` must be None, 'right' or 'left', got {handedness!r}.")
    params = PhaseParams() if params is None else params
    c = _Curves(skeleton, postures, params)
    if c.n < 3 or c.mean_speed().max() < params.moving_m_per_s:
        top = c.mean_speed().max() if c.n else 0.0
        why = f"the motion is still: its mean joint speed never reaches {params.moving_m_per_s} m/s (max {top:.2f})"
        return _result(motion, None, (), why, user_frames, c.n)
    reasons = []
    for kind, detect in (("golf", _golf), ("pitch", _pitch)):
        missing = [j for j in NEEDED_JOINTS if j not in skeleton.joint_names]
        if motion == "auto" and missing:
            reasons.append(f"{kind}: the skeleton has no {missing[0]!r}")
            continue
        if motion in ("auto", kind):
            match_joint_names(skeleton, NEEDED_JOINTS, what=f"{kind} phase detection")
            events, hand, why = detect(c, handedness)
            if events:
                return _result(kind, hand, events, "", user_frames, c.n)
            reasons.append(f"{kind}: {why}")
    if motion in ("auto", "generic"):
        events = _generic(c)
        why = "" if events else "no local minimum of the mean joint speed"
        return _result("generic", None, events, "; ".join(reasons + [why] if why else reasons), user_frames, c.n)
    return _result(motion, None, (), "; ".join(reasons), user_frames, c.n)


def _result(motion, handedness, events, why, user_frames, n_frames):
    merged = _with_user_frames(events, user_frames, n_frames)
    if not merged:
        log.info("no phase found: %s", why)
        return PhaseResult(status=PhaseStatus.NO_PHASE, message=f"no phase found ({motion}): {why}.",
                           motion=motion, handedness=handedness)
    names = ", ".join(f"{e.name} {e.frame:.1f}" for e in merged)
    note = f" (not {why})" if why and events else ""
    return PhaseResult(status=PhaseStatus.OK, message=f"{motion}{note}: {names}", motion=motion,
                       handedness=handedness, events=merged)
