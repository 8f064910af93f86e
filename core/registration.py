"""Stages 3 and 4 over a video: candidates per frame from the stage-2 start, then the refinement DP.

For each video frame t', BP starts from T_t'(B_C(t')) (stage 2's result) and yields the
candidate postures B'_t'l. The posture error eps(t', t, l) = d_B(B_t, B'_t'l) is evaluated for
every reference frame t within ``band_half_width`` of stage 2's C(t') (the banded mode of
``refinement``); the DP picks one candidate per frame and the refined C.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from .bp import BPParams, run_bp
from .candidates import make_candidates
from .joint_limits import cmu_default_limits
from .posture_error import posture_error_deg
from .refinement import default_band_half_width, refinement_dp
from .skeleton import PostureSequence
from .temporal import window_size


@dataclass(frozen=True)
class RegistrationParams:
    bp: BPParams = field(default_factory=BPParams)
    n_candidates: int = 8
    smoothness_per_deg: float = 0.05
    k: float = 1.5
    band_half_width: int | None = None  # reference frames; None: refinement.default_band_half_width
    open_end: bool = False  # the video may end inside the reference motion (as stage 2)


@dataclass
class RegistrationResult:
    status: str
    message: str
    candidates: list  # per video frame: candidates.CandidateSet
    chosen: np.ndarray  # (n_video,) candidate index l(t')
    correspondence: np.ndarray  # refined C
    performer: PostureSequence  # the chosen posture per video frame
    frame_error_deg: np.ndarray  # eps_t': d_B of the chosen posture against B_C(t')
    per_bone_error_deg: np.ndarray  # (n_video, J)
    timings_s: dict = field(default_factory=dict)


def register(skeleton, body, reference, masks, camera, alignment, params=RegistrationParams(), progress=None):
    t0 = time.perf_counter()
    limits = cmu_default_limits(skeleton)
    starts = alignment.transformed_postures(skeleton, reference)
    cand_sets = []
    for i in range(len(masks)):
        bp, tree = run_bp(skeleton, body, starts.select([i]), masks[i], camera,
                          BPParams(**{**params.bp.__dict__, "seed": params.bp.seed + i}), limits)
        cand_sets.append(make_candidates(tree, bp, masks[i], camera, limits, params.n_candidates))
        if progress:
            progress("stage 3", i + 1, len(masks))
    t3 = time.perf_counter()
    n_video, n_ref = len(masks), reference.n_frames
    w = window_size(n_ref, n_video, params.k)
    half = default_band_half_width(w) if params.band_half_width is None else params.band_half_width
    n_cand = max(len(c.postures) for c in cand_sets)
    eps = np.full((n_video, n_ref, n_cand), np.inf)
    c2 = alignment.correspondence
    for i, cs in enumerate(cand_sets):
        ts = np.arange(max(c2[i] - half, 0), min(c2[i] + half, n_ref - 1) + 1)
        for l, cand in enumerate(cs.postures):
            perf = PostureSequence(np.repeat(cand.root_translation_m, len(ts), axis=0),
                                   np.repeat(cand.local_rotations_wxyz, len(ts), axis=0), reference.fps)
            eps[i, ts, l] = posture_error_deg(skeleton, reference.select(ts), perf).mean_deg
    dp = refinement_dp(eps, params.smoothness_per_deg, params.k, open_end=params.open_end, stage2_correspondence=c2,
                       band_half_width=half)
    t4 = time.perf_counter()
    chosen = dp.candidate
    performer = PostureSequence(np.concatenate([cand_sets[i].postures[max(l, 0)].root_translation_m
                                                for i, l in enumerate(chosen)]),
                                np.concatenate([cand_sets[i].postures[max(l, 0)].local_rotations_wxyz
                                                for i, l in enumerate(chosen)]), reference.fps)
    corr = np.where(dp.correspondence >= 0, dp.correspondence, c2)
    err = posture_error_deg(skeleton, reference.select(corr), performer)
    return RegistrationResult(dp.status, dp.message, cand_sets, chosen, corr, performer, err.mean_deg,
                              err.per_bone_deg, {"stage3": t3 - t0, "stage4": t4 - t3})
