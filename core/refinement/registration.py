"""Stages 3 and 4 over a video: candidates per frame from the stage-2 start, then the refinement DP.

For each video frame t', BP starts from T_t'(B_C(t')) (stage 2's result) and yields the
candidate postures B'_t'l. The posture error eps(t', t, l) = d_B(B_t, B'_t'l) is evaluated for
every reference frame t within ``band_half_width`` of stage 2's C(t') (the banded mode of
``refinement``); the DP picks one candidate per frame and the refined C.

Then (our addition; ``deviation_smoothing_frames`` = 0 gives the paper's per-frame result) the
performer's *deviation from the reference*, per joint the local rotation q_ref(C(t'))^-1 q_perf(t')
(the root's in the world frame, q_perf q_ref^-1) and the root's offset, is smoothed over the video
frames given (in their order) with a Gaussian of that std, and put back on the reference: each
frame's BP estimate carries its own noise (independent seeds, a few degrees), while how a performer
departs from the expert changes over several frames. The chosen candidates stay as they were in
``candidates``; ``performer`` and the errors are of the smoothed postures.
"""

import logging
import multiprocessing
import os
import signal
import time
from concurrent.futures import as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..postures.bp import BPParams, run_bp
from ..errors import ParameterError
from ..executors import frame_executor
from ..status import PathStatus
from ..postures.candidates import make_candidates
from ..body.joint_limits import cmu_default_limits
from ..body.posture_error import posture_error_deg
from .dp import default_band_half_width, refinement_dp
from .temporal_fit import TemporalFitParams, temporal_fit
from ..body.rotations import quat_conjugate, quat_make_continuous, quat_multiply, quat_normalize
from ..body.skeleton import PostureSequence
from ..temporal.dp import window_size

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RegistrationParams:
    bp: BPParams = field(default_factory=BPParams)
    n_candidates: int = 8
    smoothness_per_deg: float = 0.05
    # refinement's mu: holds C near stage 2's where the reference holds still (docs/experiments.md)
    stage2_pull_deg_per_frame: float = 0.2
    # Gaussian std in video frames; 0 keeps each frame's candidate as is (docs/experiments.md)
    deviation_smoothing_frames: float = 1.5
    band_half_width: int | None = None  # reference frames; None: refinement.default_band_half_width
    # Stage 3 again from the last pass's performer (its deviation smoothed over ``pass_smoothing_frames``), the
    # prior centred there: a deviation the video shows over many frames is followed further each pass
    n_passes: int = 1
    pass_smoothing_frames: float = 3.0
    n_workers: int = 1  # stage-3 processes (frames are independent; results do not depend on it)
    # After stage 4, every frame's deviation fitted to the outlines together (``temporal_fit``); None: off
    temporal_fit: TemporalFitParams | None = field(default_factory=TemporalFitParams)
    # Stage 4's DP once more after the temporal fit, the fitted performer its one candidate per frame: C then
    # follows the performer as recovered in 3D, not only stage 3's candidates near the start (docs/experiments.md)
    retime_after_fit: bool = True

    def __post_init__(self):
        if self.n_passes < 1:
            raise ParameterError(f"`n_passes` must be >= 1, got {self.n_passes}.")
        if self.n_workers < 1:
            raise ParameterError(f"`n_workers` must be >= 1, got {self.n_workers}.")
        for name in ("smoothness_per_deg", "stage2_pull_deg_per_frame", "deviation_smoothing_frames",
                     "pass_smoothing_frames"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ParameterError(f"`{name}` must be finite and >= 0, got {value}.")
        if self.n_candidates < 1:
            raise ParameterError(f"`n_candidates` must be >= 1, got {self.n_candidates}.")
        if self.band_half_width is not None and self.band_half_width < 0:
            raise ParameterError(f"`band_half_width` must be >= 0 or None, got {self.band_half_width}.")


@dataclass(kw_only=True)
class RegistrationResult:
    status: PathStatus
    message: str
    candidates: list  # per video frame: candidates.CandidateSet
    chosen: np.ndarray  # (n_video,) candidate index l(t')
    correspondence: np.ndarray  # refined C
    performer: PostureSequence  # the chosen posture per video frame
    frame_error_deg: np.ndarray  # eps_t': d_B of the chosen posture against B_C(t')
    per_bone_error_deg: np.ndarray  # (n_video, J)
    timings_s: dict = field(default_factory=dict)
    temporal_fit: dict | None = None  # the temporal fit's figures (``RegistrationParams.temporal_fit``), None when off

    def __post_init__(self):
        self.status = PathStatus(self.status)  # also checks it


def register(skeleton, body, reference, masks, camera, alignment, params=RegistrationParams(), progress=None,
             frame_store=None, scheduler=None, video_fps=None, frame_index=None):
    """Stages 3 and 4, ``params.n_passes`` times. ``frame_store`` (optional, e.g. ``stage_cache.FrameStore``, or a
    callable giving pass p's store): ``load(i)`` gives frame i's candidates when already computed (else None) and
    ``save(i, candidates)`` keeps them as they come, so an interrupted run resumes at the next frame.
    ``scheduler``: None (stage 3 in ``params.n_workers`` local processes), "local" or a Dask scheduler address
    (frames as Dask tasks; ``core.executors``). ``video_fps``: the masks' frame rate, for the temporal fit's
    smoothing (None: its ``rate_hz``); ``frame_index``: the masks' video frame numbers, so the fit does not couple
    frames across a gap (None: consecutive)."""
    t0 = time.perf_counter()
    limits = cmu_default_limits(skeleton)
    starts = alignment.transformed_postures(skeleton, reference)
    timings = {"stage3": 0.0, "stage4": 0.0}
    for p in range(params.n_passes):
        store = frame_store(p) if callable(frame_store) else (frame_store if p == 0 else None)
        cand_sets = _stage3_frames(skeleton, body, starts, masks, camera, params, limits,
                                   _pass_progress(progress, p, params.n_passes), store, scheduler)
        t3 = time.perf_counter()
        res, chosen_raw = _stage4(skeleton, reference, alignment, cand_sets, params)
        t4 = time.perf_counter()
        timings["stage3"] += t3 - t0
        timings["stage4"] += t4 - t3
        t0 = t4
        if p + 1 < params.n_passes:
            starts = smooth_deviation(reference.select(res.correspondence), chosen_raw, params.pass_smoothing_frames)
    if params.temporal_fit is not None:
        expert = replace(alignment, correspondence=res.correspondence).transformed_postures(skeleton, reference)
        fit = temporal_fit(skeleton, body, res.performer, expert, masks, camera, params.bp, limits,
                           params.temporal_fit, video_fps, frame_index)
        log.info("temporal fit: %s", fit.message)
        res.performer = fit.performer
        res.message += f"; temporal fit: {fit.message}"
        res.temporal_fit = {"message": fit.message, "iterations": fit.iterations, "kept_iteration": fit.kept_iteration,
                            "mean_distance_start": float(fit.start_distance.mean()),
                            "mean_distance_final": float(fit.final_distance.mean())}
        if params.retime_after_fit:
            corr = retime(skeleton, reference, alignment, res.performer, params, fallback=res.correspondence)
            res.temporal_fit["retimed_frames"] = int(np.sum(corr != res.correspondence))
            res.temporal_fit["retime_mean_shift_frames"] = float(np.mean(np.abs(corr - res.correspondence)))
            res.correspondence = corr
        err = posture_error_deg(skeleton, reference.select(res.correspondence), res.performer)
        res.frame_error_deg, res.per_bone_error_deg = err.mean_deg, err.per_bone_deg
        timings["temporal_fit"] = time.perf_counter() - t0
    res.timings_s = timings
    return res


def _pass_progress(progress, p, n_passes):
    """Stage 3's progress over all passes: pass p's frame i of n is step p n + i of n_passes n."""
    if progress is None:
        return None
    return lambda stage, i, n: progress(stage, p * n + i, n_passes * n)


def _stage4(skeleton, reference, alignment, cand_sets, params):
    """The refinement DP over ``cand_sets``; (RegistrationResult, the chosen candidates before the smoothing)."""
    dp = _refinement(skeleton, reference, alignment, [cs.postures for cs in cand_sets], params)
    c2 = alignment.correspondence
    chosen = dp.candidate
    raw = PostureSequence(np.concatenate([cand_sets[i].postures[max(l, 0)].root_translation_m
                                          for i, l in enumerate(chosen)]),
                          np.concatenate([cand_sets[i].postures[max(l, 0)].local_rotations_wxyz
                                          for i, l in enumerate(chosen)]), reference.fps)
    corr = np.where(dp.correspondence >= 0, dp.correspondence, c2)
    performer = smooth_deviation(reference.select(corr), raw, params.deviation_smoothing_frames)
    err = posture_error_deg(skeleton, reference.select(corr), performer)
    return RegistrationResult(status=dp.status, message=dp.message, candidates=cand_sets, chosen=chosen,
                              correspondence=corr, performer=performer, frame_error_deg=err.mean_deg,
                              per_bone_error_deg=err.per_bone_deg), raw


def retime(skeleton, reference, alignment, performer, params, fallback):
    """C by stage 4's DP with ``performer``'s posture as each frame's one candidate; ``fallback`` (n_video,) where
    the DP finds no path (logged) or has none to choose (one frame)."""
    dp = _refinement(skeleton, reference, alignment, [[performer.select([i])] for i in range(performer.n_frames)],
                     params)
    if dp.status != PathStatus.OK:
        if dp.status != PathStatus.DEGENERATE:
            log.warning("retiming on the recovered performer failed (%s); the earlier C kept", dp.message)
        return np.asarray(fallback)
    return np.where(dp.correspondence >= 0, dp.correspondence, fallback)


def _refinement(skeleton, reference, alignment, postures, params):
    """The refinement DP (eq. 9-13) over ``postures`` (per video frame, a list of single-frame PostureSequences),
    each scored against the reference frames within the band around stage 2's C."""
    n_video, n_ref = len(postures), reference.n_frames
    # Stage 4's paths obey stage 2's rules (k, holds, open ends): they are in ``alignment``.
    w = window_size(n_ref, n_video, alignment.k)
    half = default_band_half_width(w) if params.band_half_width is None else params.band_half_width
    eps = np.full((n_video, n_ref, max(len(p) for p in postures)), np.inf)
    c2 = alignment.correspondence
    for i, cands in enumerate(postures):
        ts = np.arange(max(c2[i] - half, 0), min(c2[i] + half, n_ref - 1) + 1)
        for l, cand in enumerate(cands):
            perf = PostureSequence(np.repeat(cand.root_translation_m, len(ts), axis=0),
                                   np.repeat(cand.local_rotations_wxyz, len(ts), axis=0), reference.fps)
            eps[i, ts, l] = posture_error_deg(skeleton, reference.select(ts), perf).mean_deg
    return refinement_dp(eps, params.smoothness_per_deg, alignment.k, alignment.open_begin, alignment.open_end,
                         alignment.allow_repeats, stage2_correspondence=c2, band_half_width=half,
                         stage2_pull_deg_per_frame=params.stage2_pull_deg_per_frame)


def smooth_deviation(reference, performer, sigma_frames):
    """``performer`` (F frames) with its deviation from the frame-aligned ``reference`` smoothed over the frames by
    a Gaussian of std ``sigma_frames`` (truncated at 3 std, renormalised at the ends); see the module docstring."""
    if sigma_frames <= 0 or performer.n_frames < 2:
        return performer
    if reference.n_frames != performer.n_frames:
        raise ParameterError(f"`reference` has {reference.n_frames} frames, `performer` {performer.n_frames}.")
    q_ref, q_perf = reference.local_rotations_wxyz, performer.local_rotations_wxyz
    dev = quat_multiply(quat_conjugate(q_ref), q_perf)
    # The root's in the world frame: there the performer's facing (T's yaw) is one constant rotation.
    dev[:, 0] = quat_multiply(q_perf[:, 0], quat_conjugate(q_ref[:, 0]))
    dev = quat_make_continuous(dev, axis=0)
    # Zero outside the video, then divided by the kernel's weight inside it: renormalised at the ends.
    radius = int(3 * sigma_frames)  # offsets 0..radius: |gap| <= 3 std

    def smooth(x):
        ones = np.ones(x.shape[:1] + (1,) * (x.ndim - 1))
        kw = dict(sigma=sigma_frames, axis=0, mode="constant", cval=0.0, radius=radius)
        return gaussian_filter1d(x, **kw) / gaussian_filter1d(ones, **kw)
    smoothed = quat_normalize(smooth(dev))
    offset = smooth(performer.root_translation_m - reference.root_translation_m)
    local = quat_multiply(q_ref, smoothed)
    local[:, 0] = quat_multiply(smoothed[:, 0], q_ref[:, 0])
    return PostureSequence(reference.root_translation_m + offset, local, performer.fps, performer.start_frame)


def _stage3_frame(skeleton, body, start, mask, camera, params, limits, i):
    """Candidates of video frame i (seed: the BP seed + i, whichever process runs it)."""
    bp, tree = run_bp(skeleton, body, start, mask, camera, replace(params.bp, seed=params.bp.seed + i), limits)
    return make_candidates(tree, bp, mask, camera, limits, params.n_candidates)


def _worker_interrupted(pool, wait_s=1.0):
    """Whether a worker of ``pool`` ended on Ctrl-C (``_worker_init``'s exit status 130)."""
    deadline = time.monotonic() + wait_s
    while True:
        codes = [p.exitcode for p in list((getattr(pool, "_processes", None) or {}).values())]
        if 130 in codes:
            return True
        if time.monotonic() > deadline or not codes:
            return False
        time.sleep(0.05)


def _worker_init():
    # Ctrl-C reaches the whole process group: the main process reports it, a worker just ends.
    signal.signal(signal.SIGINT, lambda *_: os._exit(130))


def _stage3_frames(skeleton, body, starts, masks, camera, params, limits, progress, store, scheduler=None):
    n = len(masks)
    cand_sets = [store.load(i) if store is not None else None for i in range(n)]
    todo = [i for i in range(n) if cand_sets[i] is None]
    done = n - len(todo)
    if done and progress:
        progress("stage 3", done, n)

    def finished(i, cs):
        nonlocal done
        cand_sets[i] = cs
        if store is not None:
            store.save(i, cs)
        done += 1
        if progress:
            progress("stage 3", done, n)

    # 'fork': workers inherit the loaded modules (the add-on's package name is only known to this process)
    # and never touch bpy; where fork is missing (Windows) stage 3 runs in this process.
    workers = min(params.n_workers, len(todo))
    if scheduler is None and workers > 1 and "fork" not in multiprocessing.get_all_start_methods():
        log.info("stage 3: no 'fork' start method here, running %d frames in one process", len(todo))
        workers = 1
    if (scheduler is None and workers <= 1) or not todo:
        for i in todo:
            finished(i, _stage3_frame(skeleton, body, starts.select([i]), masks[i], camera, params, limits, i))
        return cand_sets
    # OpenCV goes single-threaded in this process before the fork and the workers inherit that: a worker
    # calling cv2.setNumThreads itself waited forever on the thread pool it had not inherited (seen in the
    # suite), and the workers already use the cores.
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with frame_executor(workers, scheduler, _worker_init) as pool:
            futures = {pool.submit(_stage3_frame, skeleton, body, starts.select([i]), masks[i], camera, params,
                                   limits, i): i for i in todo}
            try:
                for fut in as_completed(futures):
                    finished(futures[fut], fut.result())
            except BaseException as exc:
                for fut in futures:
                    fut.cancel()
                if isinstance(exc, BrokenProcessPool) and _worker_interrupted(pool):
                    # Ctrl-C reaches the workers too: one that ends first breaks the pool, and this process may
                    # see that before (or instead of) its own KeyboardInterrupt (seen on clean-clone CI runs).
                    raise KeyboardInterrupt from exc
                raise
    finally:
        cv2.setNumThreads(cv_threads)
    return cand_sets
