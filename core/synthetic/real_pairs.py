"""Real expert-vs-performer pairs: two real performances of one motion, the performer's own capture as the truth.

No generator gives the true C between two different performances. ``oracle_correspondence`` defines it:
C_oracle is the monotone path through the (performer frame, expert frame) matrix of d_B (``posture_error``:
the mean angle between bone directions, each posture in its own heading frame, so where either stands
or faces does not count) with the least total d_B, holds allowed (a step of 0), steps of at most
w + 1 reference frames (w = ceil(k L / L'), k = ``ORACLE_WINDOW_FACTOR``), and open ends (the clip may
start and end anywhere in the expert's motion). Where the expert stands still (the address), or turns
(the top of a backswing), every frame there is as good by d_B; there a small step penalty,
``ORACLE_STEP_PENALTY_DEG`` per mean step of a step's departure from the mean pace (``temporal``'s
``step_penalty``), picks the evenly paced path. It is a tenth of a typical d_B change between moving
expert frames (2-5 deg), so it decides only where d_B cannot.

``expert_speed_mm_per_frame`` says where the expert stands still: the mean joint speed around each
expert frame; frames under ``STILL_MM_PER_FRAME`` are "still" (C cannot be observed there, by any method).

``with_faults`` adds coaching faults (``JointFault``: one joint's anatomical angle changed over a window)
to a real performance, so a retimed copy of the expert's own trial still differs from it.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..body.joint_limits import COMPONENTS, cmu_default_limits
from ..body.posture_error import pairwise_posture_error_deg
from ..body.skeleton import PostureSequence, forward_kinematics, sample_postures
from ..temporal.dp import correspondence_dp

ORACLE_WINDOW_FACTOR = 3.0
ORACLE_STEP_PENALTY_DEG = 0.3
STILL_MM_PER_FRAME = 5.0  # mean joint speed; below it expert frames cannot be told apart


def oracle_correspondence(skeleton, expert, performer, k=ORACLE_WINDOW_FACTOR,
                          step_penalty_deg=ORACLE_STEP_PENALTY_DEG):
    """C_oracle (see the module docstring): a ``temporal.TemporalResult`` whose ``frame_cost`` is d_B in degrees."""
    cost = pairwise_posture_error_deg(skeleton, expert, performer)
    return correspondence_dp(cost, k, open_begin=True, open_end=True, allow_repeats=True,
                             step_penalty=step_penalty_deg)


def expert_speed_mm_per_frame(skeleton, postures):
    """(F,) mean joint speed at each frame, the larger of the steps before and after it, in mm per frame."""
    x = forward_kinematics(skeleton, postures).joint_xyz_m
    if len(x) < 2:
        return np.zeros(len(x))
    step = np.linalg.norm(np.diff(x, axis=0), axis=-1).mean(axis=1) * 1e3
    return np.maximum(np.concatenate([[step[0]], step]), np.concatenate([step, [step[-1]]]))


def warped_motion(postures, knots_out, knots_src, n_out=None):
    """A real motion retimed: output frame ``knots_out[i]`` shows source frame ``knots_src[i]``, piecewise linear
    between knots (equal source frames on two knots make a hold). Returns (PostureSequence, (n_out,) source times).
    """
    knots_out = np.asarray(knots_out, dtype=float)
    knots_src = np.asarray(knots_src, dtype=float)
    if knots_out.shape != knots_src.shape or len(knots_out) < 2:
        raise ParameterError("`knots_out` and `knots_src` must be equally long, with at least 2 knots.")
    if np.any(np.diff(knots_out) <= 0) or np.any(np.diff(knots_src) < 0):
        raise ParameterError("`knots_out` must increase and `knots_src` must not decrease (a time warp).")
    n_out = int(knots_out[-1]) + 1 if n_out is None else int(n_out)
    times = np.interp(np.arange(n_out), knots_out, knots_src)
    return sample_postures(postures, times), times


@dataclass(frozen=True)
class JointFault:
    """A coaching fault as one joint's change: ``delta_deg`` added to one swing-twist component (``joint_limits``:
    "swing_a", "twist" or "swing_b", in the joint's anatomical frame) on frames first..last, ramped in and out
    over ``ramp_frames`` by a raised cosine; the result is kept within the joint's human limits."""

    name: str
    joint: str
    component: str
    delta_deg: float
    first: int
    last: int
    ramp_frames: int = 5

    def __post_init__(self):
        if self.component not in COMPONENTS:
            raise ParameterError(f"`component` must be one of {COMPONENTS}, got {self.component!r}.")
        if not 0 <= self.first <= self.last or self.ramp_frames < 0:
            raise ParameterError(f"fault '{self.name}': needs 0 <= first <= last and ramp_frames >= 0.")


def fault_profile(n_frames, first, last, ramp_frames):
    """(n_frames,) weights: 1 on first..last, raised-cosine ramps of ``ramp_frames`` outside, 0 elsewhere."""
    t = np.arange(n_frames, dtype=float)
    gap = np.maximum(np.maximum(first - t, t - last), 0.0)
    if ramp_frames == 0:
        return (gap == 0).astype(float)
    return np.where(gap < ramp_frames, 0.5 * (1 + np.cos(np.pi * gap / ramp_frames)), 0.0)


def with_faults(skeleton, postures, faults, limits=None):
    """``postures`` with the ``faults`` (JointFault) applied; the root's placement is kept (contacts are not)."""
    limits = cmu_default_limits(skeleton) if limits is None else limits
    comps = limits.components_deg(postures.local_rotations_wxyz)
    for f in faults:
        if f.last >= postures.n_frames:
            raise ParameterError(f"fault '{f.name}' ends at frame {f.last}, after the motion's {postures.n_frames}.")
        comps[:, skeleton.index(f.joint), COMPONENTS.index(f.component)] += f.delta_deg * fault_profile(
            postures.n_frames, f.first, f.last, f.ramp_frames)
    changed = sorted({skeleton.index(f.joint) for f in faults})
    recomposed = limits.from_components_deg(np.clip(comps, limits.lower_deg, limits.upper_deg))
    local = np.array(postures.local_rotations_wxyz)
    local[:, changed] = recomposed[:, changed]  # the other joints keep their rotations exactly
    return PostureSequence(postures.root_translation_m, local, postures.fps, postures.start_frame)
