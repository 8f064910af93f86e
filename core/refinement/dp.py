"""Stage 4 dynamic programming: candidate selection and refined correspondence (paper section 7, eq. 9-13).

Paper symbols -> names:

=============================  =================================================================
L' + 1, t'                     ``n_video_frames`` (axis 0 of ``eps_deg``), video frame
L + 1, t (and s)               ``n_ref_frames`` (axis 1), reference frame (s: the predecessor's)
N_B, l', k'                    ``n_candidates`` (axis 2), candidate index (k': the predecessor's)
d_c = d_B(B_t, B'_{t'l'})      ``eps_deg[t', t, l']``, posture error in degrees (``posture_error``)
d_s (eq. 10)                   (eps(t', t, l') - eps(t' - 1, s, k'))^2, deg^2
lambda (eq. 9)                 ``smoothness_per_deg`` (1/deg, so lambda d_s is in degrees)
w = ceil(k L / L')             ``window`` (as stage 2, ``core.temporal.dp.window_size``)
D(t', t, l') (eq. 13)          accumulated cost, degrees
l(t'), C(t') (eq. 12)          ``candidate``, ``correspondence``
E_F (eq. 9)                    ``e_f_deg`` = total cost / L' (as printed; eq. 2 and 5 divide by L' + 1)
=============================  =================================================================

Recurrence: D(0, t, l) = eps(0, t, l) and, for t' >= 1,
D(t', t, l) = eps(t', t, l) + min over i = 0..w and k' of [D(t'-1, t-1-i, k') + lambda d_s].
Paths obey stage 2's rules (``core.temporal.dp``): C advances 1 to w + 1 frames per video frame,
C(0) = 0 and C(L') = L unless ``open_begin`` / ``open_end``, and repeats (i = -1) only when
the video has more frames than the reference or ``allow_repeats`` asks. +inf in ``eps_deg``
marks a candidate that does not exist or a pair not evaluated; such states are never used.

``stage2_pull_deg_per_frame`` (mu, 0 by default: eq. 9-13 exactly; needs ``stage2_correspondence``) adds
mu |t - C2(t')| to each state's cost. Where the reference holds still, d_c is flat in t up to the
candidates' noise and the plain DP's C wanders; stage 2's path there is its smooth warp prior (its
curvature penalty), and the pull keeps C on it unless the posture errors tell frames apart.

Modes: exact (``stage2_correspondence=None``: every reachable t) or banded (only
|t - C2(t')| <= ``band_half_width``). The default half width, ``max(2 w, 8)`` reference frames,
is from measurement (see ``default_band_half_width``).

Inner minimisation, per video frame, for all (t, l) at once:
* ``"naive"``: every (i, k') pair, O(L w N_B^2) per frame.
* ``"envelope"`` (exact; "auto" uses it on large frames): per predecessor column s, the lower envelope of the
  parabolas x -> D(t'-1, s, k') + lambda (x - eps(t'-1, s, k'))^2 over k' (Felzenszwalb and
  Huttenlocher's distance transform with centres sorted per column), evaluated at the N_B query
  values eps(t', t, .) of each of the w + 1 targets t of that column: O(L w N_B S) with S the
  envelope's segment count (<= N_B). The queries depend on t, so a plain sliding minimum over s of
  one envelope evaluation does not apply. lambda = 0 reduces to stage 2's sliding minimum.
The backtrack recomputes each predecessor from the stored D by brute force, so both methods
share one tie rule.

Ties: among equal predecessors the later reference frame s wins, then the smaller candidate k'
(candidate 0 is stage 3's reference-depth candidate); at the end, the later t, then the smaller l.
Of all least-cost (C, l) sequences the one returned is the largest when compared from the last
video frame backwards, each frame's state ordered by (t, -l).
"""

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError
from ..status import PathStatus
from ..temporal.dp import DEFAULT_WINDOW_FACTOR, reachable_band, window_size

logger = logging.getLogger(__name__)

METHODS = ("auto", "naive", "envelope")
# "auto" takes the envelope for a video frame when targets x (w + 1) x N_B reaches this: measured
# break-even 12,000-24,000 (N_B = 2-16, 50-600 targets), below it the envelope's set-up dominates.
AUTO_ENVELOPE_WORK = 20000


@dataclass(kw_only=True)
class RefinementResult:
    status: PathStatus
    message: str
    candidate: np.ndarray  # (n_video,) l(t'), -1 when there is no path
    correspondence: np.ndarray  # (n_video,) refined C(t'), -1 when there is no path
    frame_error_deg: np.ndarray  # (n_video,) eps_t' = eps(t', C(t'), l(t')) along the path
    e_f_deg: float  # eq. 9: total_cost_deg / L'
    e_d_deg: float  # eq. 2: mean of frame_error_deg
    total_cost_deg: float  # posture_cost_deg + lambda * smoothness_deg2 + stage2_pull_deg
    posture_cost_deg: float  # sum of d_c along the path
    smoothness_deg2: float  # sum of d_s along the path (unweighted)
    window: int
    reference_range: np.ndarray  # (n_video, 2) first and last reference frame considered per video frame
    method: str
    timings_s: dict = field(default_factory=dict)
    stage2_pull_deg: float = 0.0  # sum of mu |C(t') - C2(t')| along the path (part of total_cost_deg)

    def __post_init__(self):
        self.status = PathStatus(self.status)  # also checks it


def default_band_half_width(window):
    """``max(2 w, 8)`` reference frames: on structured eps it gave the exact mode's optimum in 98-100 % of trials
    (the measurements: docs/experiments.md); uniform random eps has no safe band, that is what exact mode is for."""
    return max(2 * int(window), 8)


def _check_inputs(eps_deg, smoothness_per_deg, stage2_correspondence, band_half_width, method, pull):
    eps = np.asarray(eps_deg, dtype=float)
    if eps.ndim != 3 or min(eps.shape) < 1:
        raise ParameterError("`eps_deg` must be a non-empty (n_video, n_ref, n_candidates) array, "
                             f"got shape {eps.shape}.")
    if np.isnan(eps).any():
        raise ParameterError("`eps_deg` contains NaN; use +inf for missing candidates or unevaluated pairs.")
    if np.isneginf(eps).any():
        raise ParameterError("`eps_deg` contains -inf; posture errors are finite or +inf (missing).")
    if not (np.isfinite(smoothness_per_deg) and smoothness_per_deg >= 0):
        raise ParameterError(f"`smoothness_per_deg` (lambda) must be finite and >= 0, got {smoothness_per_deg}.")
    if method not in METHODS:
        raise ParameterError(f"`method` must be one of {METHODS}, got {method!r}.")
    c2 = None
    if stage2_correspondence is not None:
        c2_raw = np.asarray(stage2_correspondence)
        n_video, n_ref = eps.shape[:2]
        if c2_raw.shape != (n_video,):
            raise ParameterError(f"`stage2_correspondence` must have shape ({n_video},) (one reference frame "
                                 f"per video frame), got {c2_raw.shape}.")
        if not np.all(np.isfinite(c2_raw)) or np.any(c2_raw != np.round(c2_raw)):
            raise ParameterError("`stage2_correspondence` must hold integer reference frame indices.")
        c2 = c2_raw.astype(int)
        if c2.min() < 0 or c2.max() > n_ref - 1:
            raise ParameterError(f"`stage2_correspondence` must lie in [0, {n_ref - 1}] (the reference frames), "
                                 f"got values in [{c2.min()}, {c2.max()}].")
        if band_half_width is not None and not (float(band_half_width) == int(band_half_width) >= 0):
            raise ParameterError(f"`band_half_width` must be an integer >= 0 (reference frames), "
                                 f"got {band_half_width}.")
    elif band_half_width is not None:
        raise ParameterError("`band_half_width` needs `stage2_correspondence` (the band's centre).")
    if not (np.isfinite(pull) and pull >= 0):
        raise ParameterError(f"`stage2_pull_deg_per_frame` must be finite and >= 0, got {pull}.")
    if pull > 0 and c2 is None:
        raise ParameterError("`stage2_pull_deg_per_frame` needs `stage2_correspondence` (the path it pulls to).")
    return eps, c2


def _considered_range(n_video, n_ref, w, repeats, open_begin, open_end, c2, half_width):
    """Per video frame, [lo, hi]: reachable reference frames (``reachable_band``), inside the band if any."""
    lo, hi = reachable_band(n_video, n_ref, w, repeats, open_begin, open_end)
    if c2 is not None:
        if not open_begin and c2[0] - half_width > 0:
            raise ParameterError(f"the band excludes C(0) = 0 (`stage2_correspondence`[0] = {c2[0]}, "
                                 f"`band_half_width` = {half_width}); widen the band or pass `open_begin=True`.")
        if not open_end and c2[-1] + half_width < n_ref - 1:
            raise ParameterError(f"the band excludes C(L') = {n_ref - 1} (`stage2_correspondence`[-1] = {c2[-1]}, "
                                 f"`band_half_width` = {half_width}); widen the band or pass `open_end=True`.")
        lo, hi = np.maximum(lo, c2 - half_width), np.minimum(hi, c2 + half_width)
    return lo, hi


def _rows(arr, arr_lo, start, stop, fill):
    """Rows [start, stop) of ``arr`` whose first row is frame ``arr_lo``; ``fill`` outside it."""
    out = np.full((stop - start,) + arr.shape[1:], fill)
    a, b = max(start, arr_lo), min(stop, arr_lo + len(arr))
    if b > a:
        out[a - start:b - start] = arr[a - arr_lo:b - arr_lo]
    return out


def _min_naive(prev_cost, prev_eps, query_eps, lam, size):
    """min over (lag, k') of prev_cost[j + lag, k'] + lam (query_eps[j, l] - prev_eps[j + lag, k'])^2."""
    n = len(query_eps)
    best = np.full(query_eps.shape, np.inf)
    if lam == 0:
        col_min = prev_cost.min(axis=1)
        for lag in range(size):
            np.minimum(best, col_min[lag:lag + n, None], out=best)
        return best
    for lag in range(size):
        diff = query_eps[:, :, None] - prev_eps[lag:lag + n, None, :]
        np.minimum(best, (prev_cost[lag:lag + n, None, :] + lam * diff ** 2).min(axis=2), out=best)
    return best


def _intersection(h_new, c_new, h_top, c_top, lam):
    """x where the new parabola (centre >= the top's) becomes the lower one; -inf / +inf for equal centres."""
    dc = c_new - c_top
    with np.errstate(divide="ignore", invalid="ignore"):
        x = 0.5 * (c_new + c_top) + (h_new - h_top) / (2.0 * lam * dc)
    return np.where(dc > 0, x, np.where(h_new < h_top, -np.inf, np.inf))


def lower_envelopes(heights, centres, lam):
    """Per row r, the lower envelope of x -> heights[r, k] + lam (x - centres[r, k])^2 over k (lam > 0).

    Returns (env_h, env_c, starts, n_segments): segment j of row r is the parabola
    (env_h[r, j], env_c[r, j]) on [starts[r, j], starts[r, j + 1]); +inf heights are left out.
    """
    n_rows, n_k = heights.shape
    order = np.argsort(centres, axis=1, kind="stable")
    hs, cs = np.take_along_axis(heights, order, 1), np.take_along_axis(centres, order, 1)
    env_h, env_c = np.full((n_rows, n_k), np.inf), np.zeros((n_rows, n_k))
    starts = np.full((n_rows, n_k + 1), np.inf)
    top = np.full(n_rows, -1)
    for q in range(n_k):
        rows = np.flatnonzero(np.isfinite(hs[:, q]))
        h_new, c_new = hs[rows, q], cs[rows, q]
        cross = np.full(len(rows), -np.inf)
        active = np.flatnonzero(top[rows] >= 0)
        while active.size:  # pop every top parabola that the new one undercuts from the top's start on
            r, tp = rows[active], top[rows[active]]
            x = _intersection(h_new[active], c_new[active], env_h[r, tp], env_c[r, tp], lam)
            cross[active] = x
            pop = x <= starts[r, tp]
            top[r[pop]] -= 1
            active = active[pop & (top[r] >= 0)]
        new_top = top[rows] + 1
        env_h[rows, new_top], env_c[rows, new_top] = h_new, c_new
        starts[rows, new_top] = np.where(new_top == 0, -np.inf, cross)
        top[rows] = new_top
    starts[np.arange(n_k + 1)[None, :] > top[:, None]] = np.inf  # drop stale starts of popped segments
    return env_h, env_c, starts, top + 1


def _min_envelope(prev_cost, prev_eps, query_eps, lam, size):
    """The same minimum as ``_min_naive``, through per-column lower envelopes."""
    if lam == 0:
        return _min_naive(prev_cost, prev_eps, query_eps, lam, size)
    n = len(query_eps)
    env_h, env_c, starts, n_seg = lower_envelopes(prev_cost, prev_eps, lam)
    best = np.full(query_eps.shape, np.inf)
    for lag in range(size):
        seg = np.zeros(query_eps.shape, dtype=np.intp)
        for j in range(1, int(n_seg[lag:lag + n].max(initial=0))):
            seg += query_eps >= starts[lag:lag + n, j, None]
        h = np.take_along_axis(env_h[lag:lag + n], seg, axis=1)
        c = np.take_along_axis(env_c[lag:lag + n], seg, axis=1)
        np.minimum(best, h + lam * (query_eps - c) ** 2, out=best)  # the naive formula: same floats
    return best


def _pick(values):
    """Index (row, col) of the minimum of a (frames, candidates) block: the last row, then the first column."""
    flat = values[::-1].ravel()
    pos = int(np.argmin(flat))
    return len(values) - 1 - pos // values.shape[1], pos % values.shape[1]


def _failed(status, message, n_video, w, lo, hi, method, timings):
    empty = np.full(n_video, -1)
    return RefinementResult(status=status, message=message, candidate=empty, correspondence=empty.copy(),
                            frame_error_deg=np.full(n_video, np.inf), e_f_deg=np.inf, e_d_deg=np.inf,
                            total_cost_deg=np.inf, posture_cost_deg=np.inf, smoothness_deg2=np.inf, window=w,
                            reference_range=np.stack([lo, hi], 1), method=method, timings_s=timings)


def refinement_dp(eps_deg, smoothness_per_deg=0.05, k=DEFAULT_WINDOW_FACTOR, open_begin=False, open_end=False,
                  allow_repeats=None, stage2_correspondence=None, band_half_width=None, method="auto", progress=None,
                  stage2_pull_deg_per_frame=0.0):
    """Least-cost (C, l) through ``eps_deg`` (n_video, n_ref, n_cand), eq. 9-13; see the module docstring.

    ``smoothness_per_deg`` (lambda, 1/deg): 0.05 makes a 4.5 deg jump of eps between video frames cost
    as much as 1 deg of posture error (larger values chose worse candidates: docs/experiments.md).
    ``stage2_correspondence`` (n_video,) switches on the banded mode, ``band_half_width`` reference frames
    either side (None: ``default_band_half_width(w)``). ``method``: "naive", "envelope" or "auto"
    (the envelope on frames where targets x (w + 1) x N_B >= ``AUTO_ENVELOPE_WORK``). ``progress(done, total)``
    is called once per video frame.
    """
    t_start = time.perf_counter()
    eps, c2 = _check_inputs(eps_deg, smoothness_per_deg, stage2_correspondence, band_half_width, method,
                            stage2_pull_deg_per_frame)
    lam = float(smoothness_per_deg)
    n_video, n_ref, n_cand = eps.shape
    repeats = (n_video > n_ref) if allow_repeats is None else bool(allow_repeats)
    w = window_size(n_ref, n_video, k)
    if n_video > 1 and not (open_begin or open_end):
        if not repeats and n_ref < n_video:
            raise ParameterError(f"the video has {n_video} frames but the reference only {n_ref}: no strictly "
                                 "increasing correspondence exists; pass `allow_repeats=True`.")
        if (n_video - 1) * (w + 1) < n_ref - 1:
            k_min = (math.ceil((n_ref - 1) / (n_video - 1)) - 1) * (n_video - 1) / (n_ref - 1)
            raise ParameterError(f"`k` = {k} gives a window w = {w}, too short to reach the last reference "
                                 f"frame; raise `k` to at least {k_min:.3g}.")
    half = (default_band_half_width(w) if band_half_width is None else int(band_half_width)) if c2 is not None else 0
    if n_video == 1:  # as stage 2: C(0) = 0 unless an end is open, then any frame
        open_begin, open_end = open_begin or open_end, True
    lo, hi = _considered_range(n_video, n_ref, w, repeats, open_begin, open_end, c2, half)
    safe = np.where(np.isfinite(eps), eps, 0.0)  # d_s inputs; +inf states are excluded through D anyway
    outside = np.flatnonzero(lo > hi).tolist()
    if outside:
        return _failed(PathStatus.NO_PATH, f"video frame(s) {outside[:10]} have no reference frame both inside the "
                       "band and reachable by an admissible path", n_video, w, lo, hi, method,
                       {"dp": time.perf_counter() - t_start})
    empty = [tv for tv in range(n_video) if not np.isfinite(eps[tv, lo[tv]:hi[tv] + 1]).any()]
    if empty:
        return _failed(PathStatus.NO_CANDIDATE, f"video frame(s) {empty[:10]} have no finite posture error in their "
                       "considered reference range (no candidate, or no pair evaluated)", n_video, w, lo, hi,
                       method, {"dp": time.perf_counter() - t_start})
    size = w + (2 if repeats else 1)
    shift = 0 if repeats else 1  # predecessors of t end at t (repeats) or t - 1
    mu = float(stage2_pull_deg_per_frame)

    def pull(tv, a, b):  # (b - a, 1): mu |t - C2(t')| for t in [a, b)
        return (mu * np.abs(np.arange(a, b) - c2[tv]))[:, None] if mu > 0 else 0.0

    acc = [eps[0, lo[0]:hi[0] + 1] + pull(0, lo[0], hi[0] + 1)]  # acc[tv][t - lo[tv], l] = D(tv, t, l)
    n_envelope = 0
    for tv in range(1, n_video):
        a, b = lo[tv], hi[tv] + 1
        src0 = a - shift - size + 1
        prev_cost = _rows(acc[-1], lo[tv - 1], src0, b - shift, np.inf)
        prev_eps = _rows(safe[tv - 1, lo[tv - 1]:hi[tv - 1] + 1], lo[tv - 1], src0, b - shift, 0.0)
        work = (b - a) * size * n_cand
        use_envelope = method == "envelope" or (method == "auto" and lam > 0 and work >= AUTO_ENVELOPE_WORK)
        n_envelope += use_envelope
        inner = _min_envelope if use_envelope else _min_naive
        acc.append(eps[tv, a:b] + pull(tv, a, b) + inner(prev_cost, prev_eps, safe[tv, a:b], lam, size))
        if progress is not None:
            progress(tv, n_video - 1)
    t_dp = time.perf_counter()
    if method == "auto":
        method = f"auto (envelope on {n_envelope} of {n_video - 1} frames)"
    last = acc[-1] if open_end else _rows(acc[-1], lo[-1], n_ref - 1, n_ref, np.inf)
    last_lo = lo[-1] if open_end else n_ref - 1
    timings = {"dp": t_dp - t_start}
    if not np.isfinite(last.min()):
        timings["backtrack"] = 0.0
        return _failed(PathStatus.NO_PATH, "every admissible (path, candidate) sequence has infinite cost", n_video, w,
                       lo, hi, method, timings)
    path, cand = np.empty(n_video, dtype=int), np.empty(n_video, dtype=int)
    row, cand[-1] = _pick(last)
    path[-1] = last_lo + row
    for tv in range(n_video - 1, 0, -1):
        t, l = path[tv], cand[tv]
        s_lo, s_hi = max(t - shift - size + 1, lo[tv - 1]), min(t - shift, hi[tv - 1])
        prev = acc[tv - 1][s_lo - lo[tv - 1]:s_hi - lo[tv - 1] + 1]
        vals = prev + lam * (safe[tv, t, l] - safe[tv - 1, s_lo:s_hi + 1]) ** 2
        row, cand[tv - 1] = _pick(vals)
        path[tv - 1] = s_lo + row
    frame_err = eps[np.arange(n_video), path, cand]
    posture, smooth = float(frame_err.sum()), float((np.diff(frame_err) ** 2).sum())
    pulled = float(mu * np.abs(path - c2).sum()) if mu > 0 else 0.0
    total = posture + lam * smooth + pulled
    timings["backtrack"] = time.perf_counter() - t_dp
    status = PathStatus.DEGENERATE if n_video == 1 else PathStatus.OK
    message = (f"{n_video} video frames matched to {n_ref} reference frames and {n_cand} candidates (w = {w}, "
               + (f"band +-{half}" if c2 is not None else "exact") + f", {method})")
    logger.debug("refinement %s in %.3f s", message, timings["dp"] + timings["backtrack"])
    return RefinementResult(status=status, message=message, candidate=cand, correspondence=path,
                            frame_error_deg=frame_err, e_f_deg=total / max(n_video - 1, 1), e_d_deg=posture / n_video,
                            total_cost_deg=total, posture_cost_deg=posture, smoothness_deg2=smooth, window=w,
                            reference_range=np.stack([lo, hi], 1), method=method, timings_s=timings,
                            stage2_pull_deg=pulled)
