"""A background without a clean plate: each pixel's background from the frames in which the person does not cover it.

The temporal median fails where the performer stays longer than half the clip (a golf address: his colours become
the background, his ghost is found where he was, the held parts are missed). Steps (``uncovered_background``), on
evenly sampled frames:

1. Start: the temporal median over the frames that saw the pixel (``stabilize.median_seen``).
2. Held poses: where a pixel's samples vary, each sample held by at least ``background_min_support`` of the samples
   (a stable value: the background, or the performer holding still) is a candidate. The background is continuous
   with the pixels nothing ever covers, so the median is replaced by the candidate closest to the median inpainted
   over the varying region (OpenCV Telea), when the median differs from that by more than ``strong_diff_u8``, the
   candidate is closer by ``background_switch_margin_u8`` and holds at least ``background_support_ratio`` of the
   samples the median's value holds (a passer-by's colour is held briefly); replaced pixels are kept only in regions (an opening
   of 1 px), not specks.
3. Iterations (``background_iterations``): each sample's person region (difference to the current background,
   closed and dilated by ``background_exclude_px``) is excluded and the median taken over the remaining samples.
   With a person prior (the registered body's render, ``person_prior``, grown by ``prior_dilate_px``) the first
   round excludes the prior alone, later ones the prior and the difference: the difference to the median, which
   holds a held pose's colours, marks the frames that show the true background there as the person, so a ghost
   excluded its own correction (on the phone benchmark's 1080x1920 clip the second pass's masks went from IoU 0.74
   to 0.87, docs/experiments.md).
4. Pixels never uncovered (no sample left: the feet of a golfer who never moves them) are ``unknown``; with a
   person prior those whose samples never changed are inpainted from the known background around them, so the held
   parts differ from it and are found (``segment`` takes foreground there only inside the prior); without a prior
   they keep the median (and are missed).

Images are (row, col) BGR uint8 at the working size.
"""

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from .params import SegmentationParams
from .stabilize import median_seen
from .tracks import disk

log = logging.getLogger(__name__)
CHUNK_PX = 4096  # pixels per block of the K x K candidate comparison (memory ~ CHUNK_PX K^2 bytes)


@dataclass(kw_only=True)
class BackgroundEstimate:
    background_bgr: np.ndarray  # (H, W, 3) uint8
    unknown: np.ndarray  # (H, W) bool: never uncovered in the sampled frames (with a prior: and never changed,
    # the pixels inpainted)
    switched: np.ndarray  # (H, W) bool: step 2 replaced the median (a held pose's ghost)
    history: list = field(default_factory=list)  # per iteration: share of pixels changed, share unknown


def sample_indices(n_frames, max_frames):
    return np.unique(np.linspace(0, n_frames - 1, min(n_frames, max_frames)).round().astype(int))


def uncovered_background(frames_bgr, params=SegmentationParams(), seen=None, person_prior=None):
    """BackgroundEstimate of ``frames_bgr`` (N, H, W, 3) uint8 (see the module docstring).

    ``seen``: (N, H, W) bool pixels each frame saw (a compensated moving camera), or None (all).
    ``person_prior``: (N, H, W) bool, where the person is expected (the registered body's render), or None.
    """
    frames = np.asarray(frames_bgr)
    idx = sample_indices(len(frames), params.background_max_frames)
    samples = frames[idx]
    vis = np.ones(samples.shape[:3], bool) if seen is None else np.asarray(seen, bool)[idx]
    background = median_seen(samples, vis, len(idx))
    # Pixels whose samples all agree: the background, or a part the performer never moves.
    still = ((np.abs(samples.astype(np.int16) - background).max(axis=3) <= params.strong_diff_u8) | ~vis).all(axis=0)
    switched = _held_poses(samples, vis, background, params)
    prior = None
    if person_prior is not None:
        k = disk(params.prior_dilate_px)
        prior = np.array([cv2.dilate(np.asarray(m, np.uint8), k) > 0 for m in np.asarray(person_prior)[idx]])
    history, unknown = [], np.zeros(background.shape[:2], bool)
    for k in range(params.background_iterations):
        if prior is not None and k == 0:
            keep = vis & ~prior
        else:
            keep = vis & ~_person_regions(samples, background, params)
            if prior is not None:
                keep &= ~prior
        unknown = ~keep.any(axis=0)
        new = _masked_median(samples, keep, background)
        if prior is not None:
            unknown &= still  # never uncovered and never changed: a held part, its background a guess
            if unknown.any():
                new = cv2.inpaint(new, unknown.astype(np.uint8), 3, cv2.INPAINT_TELEA)
        changed = np.abs(new.astype(int) - background).max(axis=2) > params.weak_diff_u8
        history.append({"changed_fraction": float(changed.mean()), "unknown_fraction": float(unknown.mean())})
        background = new
    return BackgroundEstimate(background_bgr=background, unknown=unknown, switched=switched, history=history)


def _person_regions(samples, background, params):
    """(K, H, W) bool: each sample's difference to ``background`` (max over B, G, R above ``weak_diff_u8``), closed
    and dilated by ``background_exclude_px``: the person and a margin (cheaper than ``coarse_mask`` per sample)."""
    diff = np.abs(samples.astype(np.int16) - background).max(axis=3) > params.weak_diff_u8
    close, grow = disk(max(params.close_radius_px, 1)), disk(params.background_exclude_px)
    out = np.empty_like(diff)
    for k, d in enumerate(diff):
        m = cv2.morphologyEx(d.astype(np.uint8), cv2.MORPH_OPEN, disk(1))  # sensor noise is no person
        out[k] = cv2.dilate(cv2.morphologyEx(m, cv2.MORPH_CLOSE, close), grow) > 0
    return out


def _masked_median(samples, keep, fallback):
    """Per-pixel median over the samples ``keep`` marks; ``fallback`` where none is kept."""
    out = fallback.copy()
    full = keep.all(axis=0)
    if full.any():
        out[full] = np.median(samples[:, full], axis=0).astype(np.uint8)
    part = keep.any(axis=0) & ~full
    if part.any():
        vals = samples[:, part].astype(np.float32)
        vals[~keep[:, part]] = np.nan
        out[part] = np.nanmedian(vals, axis=0).round().astype(np.uint8)
    return out


def _held_poses(samples, vis, background, params):
    """Step 2 in place on ``background``; returns the (H, W) bool pixels it replaced."""
    k_n = len(samples)
    dev = np.abs(samples.astype(np.int16) - background).max(axis=3) > params.strong_diff_u8
    min_support = max(2, int(np.ceil(params.background_min_support * k_n)))
    varying = (dev & vis).sum(axis=0) >= min_support
    switched = np.zeros(varying.shape, bool)
    if not varying.any() or k_n < 2 * min_support:
        return switched
    region = cv2.dilate(varying.astype(np.uint8), disk(params.background_context_px))
    context = cv2.inpaint(background, region, 5, cv2.INPAINT_TELEA).astype(np.int16)
    candidate = background.copy()
    rows, cols = np.nonzero(varying)
    for s in range(0, len(rows), CHUNK_PX):
        r, c = rows[s:s + CHUNK_PX], cols[s:s + CHUNK_PX]
        vals = samples[:, r, c].astype(np.int16)  # (K, P, 3)
        ok = vis[:, r, c]  # (K, P)
        near = (np.abs(vals[:, None] - vals[None]).max(axis=3) <= params.weak_diff_u8) & ok[None] & ok[:, None]
        support = near.sum(axis=1)  # (K, P): samples within reach of sample k
        ctx = context[r, c]
        score = np.abs(vals - ctx).max(axis=2).astype(float)  # (K, P)
        score[(support < min_support) | ~ok] = np.inf
        best = score.argmin(axis=0)
        cols_p = np.arange(len(r))
        best_score = score[best, cols_p]
        med = background[r, c].astype(np.int16)
        median_score = np.abs(med - ctx).max(axis=1)
        # A held pose holds about as many samples as the background it hides; a passer-by few of the median's.
        median_support = ((np.abs(vals - med).max(axis=2) <= params.weak_diff_u8) & ok).sum(axis=0)
        take = np.isfinite(best_score) & (median_score > params.strong_diff_u8) & \
            (median_score - best_score > params.background_switch_margin_u8) & \
            (support[best, cols_p] >= params.background_support_ratio * median_support)
        if not take.any():
            continue
        members = near[best, :, cols_p]  # (P, K): samples that agree with the chosen one
        v = np.where(members[..., None], np.moveaxis(vals, 0, 1), np.nan).astype(np.float32)
        chosen = np.nanmedian(v[take], axis=1).round().astype(np.uint8)
        candidate[r[take], c[take]] = chosen
        switched[r[take], c[take]] = True
    # A held pose is a region; specks are texture the inpainting missed, or a passer-by's stable colour.
    switched = cv2.morphologyEx(switched.astype(np.uint8), cv2.MORPH_OPEN, disk(1)) > 0
    background[switched] = candidate[switched]
    return switched
