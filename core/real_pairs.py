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

``expert_speed_mm_per_frame`` says where that is: the mean joint speed around each expert frame;
frames under ``STILL_MM_PER_FRAME`` are "still" (C cannot be observed there, by any method).
"""

import numpy as np

from .errors import ParameterError
from .posture_error import pairwise_posture_error_deg
from .skeleton import forward_kinematics, sample_postures
from .temporal import correspondence_dp

ORACLE_WINDOW_FACTOR = 3.0
ORACLE_STEP_PENALTY_DEG = 0.3
STILL_MM_PER_FRAME = 5.0  # mean joint speed; below it expert frames cannot be told apart


def oracle_correspondence(skeleton, expert, performer, k=ORACLE_WINDOW_FACTOR, step_penalty_deg=ORACLE_STEP_PENALTY_DEG):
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
