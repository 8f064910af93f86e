"""Stage 2 dynamic programming: temporal correspondence C (paper section 5, eq. 5-6).

Paper symbols -> names: L' + 1 -> ``n_video_frames`` (rows, t'), L + 1 -> ``n_ref_frames``
(columns, t), C(t') -> ``correspondence``, w = ceil(k L / L') -> ``window``,
d(t', t) -> ``cost``, D(t', t) -> accumulated cost.

A path gives one reference frame t = C(t') per video frame. The predecessor of
(t', t) is one of (t' - 1, t - 1 - i), i = 0..w, so C strictly increases by 1 to
w + 1 frames per video frame. Closed ends: C(0) = 0 and C(L') = L; with
``open_begin`` / ``open_end`` the first / last video frame may match any reference
frame. When the video has more frames than the reference (L' > L) no strictly
increasing path exists; then ``allow_repeats`` (on by default in that case only)
also admits i = -1 (C(t') = C(t' - 1)).

``step_penalty`` (0 by default: eq. 6 exactly) adds lambda * |s - r| / r to each step of
s reference frames, with r = L / L' the mean step. Where the reference holds still
(a golfer at address) every path through it costs the same and C is unobservable;
a small penalty makes the path advance evenly there and changes nothing where the
silhouettes tell frames apart.

``curvature_penalty`` (0 by default) adds lambda_c * ((s - s_prev) / r)^2 for each change of step
between consecutive video frames (the path's acceleration; the first step is free). A time warp of
a human motion is smooth: where the reference holds still at the start or end of a run of frames,
the L1 step penalty lets the path take mean steps and then make up the rest in a few long ones
(every split into steps on one side of r costs the same), while this term spreads the frames evenly
between the observed ends. The DP state becomes (t, last step): O(L' L w^2).

``end_penalty`` (0 by default) makes an open end pay lambda_e * (reference frames left out) / r: a clip
that starts late or ends early leaves moving reference frames out and gains far more than that, while
where the reference holds still (a golfer's address) leaving frames out gains nothing and the path keeps
the end.

Ties: among equal predecessors the later reference frame (smallest i) wins, and
with an open end the later final frame wins; so of all least-cost paths the one
returned is the largest when compared from its last frame backwards.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import minimum_filter1d

from ..errors import ParameterError
from ..status import PathStatus

DEFAULT_WINDOW_FACTOR = 1.5  # k of w = ceil(k L / L'), stages 2 and 4


@dataclass(kw_only=True)
class TemporalResult:
    status: PathStatus
    message: str
    correspondence: np.ndarray  # (n_video,) reference frame index per video frame
    frame_cost: np.ndarray  # (n_video,) d(t', C(t'))
    total_cost: float
    mean_cost: float  # E_C, eq. 5
    window: int
    timings_s: dict = field(default_factory=dict)

    def __post_init__(self):
        self.status = PathStatus(self.status)  # also checks it


def window_size(n_ref_frames, n_video_frames, k):
    """w = ceil(k L / L') with L = n_ref - 1, L' = n_video - 1."""
    if not k > 0:
        raise ParameterError(f"`k` must be positive (the paper uses k >= 1), got {k}.")
    big_l, small_l = n_ref_frames - 1, n_video_frames - 1
    return int(math.ceil(k * big_l / small_l)) if small_l > 0 else big_l


def reachable_band(n_video, n_ref, w, repeats, open_begin, open_end):
    """Per video frame, the range [lo, hi] of reference frames some admissible path can visit.

    Everything outside it is pruned: it cannot lie on a path that starts and ends as required.
    """
    tv = np.arange(n_video)
    step_min, step_max = (0 if repeats else 1), w + 1
    last = n_ref - 1
    lo = np.zeros(n_video, dtype=int) if open_begin else np.minimum(tv * step_min, last)
    hi = np.full(n_video, last) if open_begin else np.minimum(tv * step_max, last)
    if not open_end:
        lo = np.maximum(lo, last - (n_video - 1 - tv) * step_max)
        hi = np.minimum(hi, last - (n_video - 1 - tv) * step_min)
    return np.maximum(lo, 0), hi


def correspondence_dp(cost, k=DEFAULT_WINDOW_FACTOR, open_begin=False, open_end=False, allow_repeats=None,
                      step_penalty=0.0, curvature_penalty=0.0, end_penalty=0.0):
    """Least-cost monotone path through ``cost`` (n_video, n_ref); see the module docstring."""
    t_start = time.perf_counter()
    d = np.asarray(cost, dtype=float)
    if d.ndim != 2 or d.shape[0] < 1 or d.shape[1] < 1:
        raise ParameterError(f"`cost` must be a non-empty (n_video, n_ref) matrix, got shape {d.shape}.")
    if np.isnan(d).any():
        raise ParameterError("`cost` contains NaN; use +inf for impossible correspondences.")
    n_video, n_ref = d.shape
    repeats = (n_video > n_ref) if allow_repeats is None else bool(allow_repeats)
    w = window_size(n_ref, n_video, k)
    if n_video == 1:
        t = int(np.flatnonzero(d[0] == d[0].min())[-1]) if (open_begin or open_end) else 0
        return TemporalResult(status=PathStatus.DEGENERATE, message="one video frame: matched on its own",
                              correspondence=np.array([t]), frame_cost=d[0, [t]], total_cost=float(d[0, t]),
                              mean_cost=float(d[0, t]), window=w, timings_s={"dp": time.perf_counter() - t_start})
    reach = (n_video - 1) * (w + 1)
    if not (open_begin or open_end) and not repeats and n_ref - 1 < n_video - 1:
        raise ParameterError(f"the video has {n_video} frames but the reference only {n_ref}: no strictly "
                             "increasing correspondence exists; pass `allow_repeats=True`.")
    if not (open_begin or open_end) and reach < n_ref - 1:
        w_min = math.ceil((n_ref - 1) / (n_video - 1)) - 1
        k_min = w_min * (n_video - 1) / (n_ref - 1)
        raise ParameterError(
            f"`k` = {k} gives a window w = {w}: {n_video} video frames can advance at most {reach} reference "
            f"frames, fewer than the {n_ref - 1} needed; raise `k` to at least {k_min:.3g} (k >= 1 always works).")
    if step_penalty < 0:
        raise ParameterError(f"`step_penalty` must be >= 0, got {step_penalty}.")
    if curvature_penalty < 0:
        raise ParameterError(f"`curvature_penalty` must be >= 0, got {curvature_penalty}.")
    if not end_penalty >= 0:
        raise ParameterError(f"`end_penalty` must be >= 0, got {end_penalty}.")
    size = w + (2 if repeats else 1)
    shift = 0 if repeats else 1  # predecessors end at t (repeats) or t - 1
    # Penalty of the predecessor at offset o = t - t_prev (o = shift .. shift + size - 1).
    mean_step = (n_ref - 1) / max(n_video - 1, 1)
    offsets = np.arange(shift, shift + size)
    penalty = step_penalty * np.abs(offsets - mean_step) / max(mean_step, 1e-9)
    lo, hi = reachable_band(n_video, n_ref, w, repeats, open_begin, open_end)
    # An open end pays end_penalty per mean step of reference motion it leaves out.
    skipped_begin = end_penalty * np.arange(n_ref) / max(mean_step, 1e-9)
    skipped_end = skipped_begin[::-1]
    first = d[0] + skipped_begin if open_begin else np.where(np.arange(n_ref) == 0, d[0, 0], np.inf)
    if curvature_penalty > 0:
        path, t_dp = _curvature_dp(d, first, lo, hi, offsets, penalty, curvature_penalty, mean_step, open_end,
                                   skipped_end)
        return _result(d, path, w, t_start, t_dp)
    acc = np.full((n_video, n_ref), np.inf)
    acc[0] = first
    for tv in range(1, n_video):
        a, b = lo[tv], hi[tv] + 1
        # Predecessors of t in [a, b) lie in [a - shift - size + 1, b - shift): take that slice of the
        # previous row (infinity outside it) and a trailing-window minimum.
        src0 = a - shift - size + 1
        prev = acc[tv - 1, max(src0, 0):b - shift]
        if src0 < 0:
            prev = np.concatenate([np.full(-src0, np.inf), prev])
        if step_penalty == 0:
            # origin (size - 1) // 2 makes scipy's window trailing: [x - size + 1, x], odd and even sizes.
            m = minimum_filter1d(prev, size, mode="constant", cval=np.inf, origin=(size - 1) // 2)[size - 1:]
        else:
            n_out = b - a
            m = np.full(n_out, np.inf)
            for o_index in range(size):  # predecessor t - shift - o_index sits at prev[t - a + lag]
                lag = size - 1 - o_index
                np.minimum(m, prev[lag:lag + n_out] + penalty[o_index], out=m)
        acc[tv, a:b] = d[tv, a:b] + m
    t_dp = time.perf_counter()
    last = acc[-1] + skipped_end if open_end else np.where(np.arange(n_ref) == n_ref - 1, acc[-1, -1], np.inf)
    if not np.isfinite(last.min()):
        return _no_path(n_video, w, t_start, t_dp)
    path = np.empty(n_video, dtype=int)
    path[-1] = int(np.flatnonzero(last == last.min())[-1])
    for tv in range(n_video - 1, 0, -1):
        t = path[tv]
        hi = t - shift
        lo = max(t - shift - size + 1, 0)
        window_vals = acc[tv - 1, lo:hi + 1]
        if step_penalty:
            window_vals = window_vals + penalty[t - np.arange(lo, hi + 1) - shift]
        path[tv - 1] = hi - int(np.argmin(window_vals[::-1]))  # the last minimum: the later frame
    return _result(d, path, w, t_start, t_dp)


def _no_path(n_video, w, t_start, t_dp):
    return TemporalResult(status=PathStatus.NO_PATH, message="every admissible path has infinite cost",
                          correspondence=np.full(n_video, -1), frame_cost=np.full(n_video, np.inf), total_cost=np.inf,
                          mean_cost=np.inf, window=w, timings_s={"dp": t_dp - t_start, "backtrack": 0.0})


def _result(d, path, w, t_start, t_dp):
    n_video, n_ref = d.shape
    if path is None:
        return _no_path(n_video, w, t_start, t_dp)
    frame_cost = d[np.arange(n_video), path]
    total = float(frame_cost.sum())
    timings = {"dp": t_dp - t_start, "backtrack": time.perf_counter() - t_dp}
    return TemporalResult(status=PathStatus.OK,
                          message=f"{n_video} video frames matched to {n_ref} reference frames (w = {w})",
                          correspondence=path, frame_cost=frame_cost, total_cost=total, mean_cost=total / n_video,
                          window=w, timings_s=timings)


def _curvature_dp(d, first, lo, hi, offsets, step_cost, curvature, mean_step, open_end, skipped_end):
    """The DP over states (t, index j of the step into t); returns (path or None, time after the forward pass).

    B[p, j] = min over k of acc(p, k) + curvature ((o_j - o_k) / r)^2 is the best way to leave p by step o_j;
    a state is reached from p = t - o_j. Ties take the smallest step (the later predecessor frame), as the
    plain DP does.
    """
    n_video, n_ref = d.shape
    n_steps = len(offsets)
    turn = curvature * ((offsets[:, None] - offsets[None, :]) / max(mean_step, 1e-9)) ** 2  # (j, k)
    back = np.zeros((n_video, n_ref, n_steps), dtype=np.int32)  # k of the predecessor state
    acc = np.full((n_ref, n_steps), np.inf)
    for tv in range(1, n_video):
        if tv == 1:
            leave = np.repeat(first[:, None], n_steps, axis=1)  # the first step has no predecessor step
        else:
            a0, b0 = lo[tv - 1], hi[tv - 1] + 1
            options = acc[a0:b0, None, :] + turn[None]  # (p, j, k)
            k_best = np.argmin(options, axis=2)
            back[tv, a0:b0] = k_best
            leave = np.full((n_ref, n_steps), np.inf)
            leave[a0:b0] = np.take_along_axis(options, k_best[..., None], axis=2)[..., 0]
        new = np.full((n_ref, n_steps), np.inf)
        a, b = lo[tv], hi[tv] + 1
        for j, o in enumerate(offsets):
            src_a, src_b = a - o, b - o
            cut = max(-src_a, 0)  # targets whose predecessor would be before frame 0
            if src_a + cut < src_b:
                new[a + cut:b, j] = d[tv, a + cut:b] + leave[src_a + cut:src_b, j] + step_cost[j]
        acc = new
    t_dp = time.perf_counter()
    last = acc + skipped_end[:, None] if open_end else np.where(np.arange(n_ref)[:, None] == n_ref - 1, acc, np.inf)
    if not np.isfinite(last.min()):
        return None, t_dp
    # The later final frame, then the smallest step into it.
    t = int(np.flatnonzero(last.min(axis=1) == last.min())[-1])
    j = int(np.argmin(last[t]))
    path = np.empty(n_video, dtype=int)
    path[-1] = t
    for tv in range(n_video - 1, 0, -1):
        p = t - int(offsets[j])
        path[tv - 1] = p
        j, t = (int(back[tv, p, j]) if tv > 1 else 0), p
    return path, t_dp
