"""Mask quality per frame: how well the registered body's render explains each frame's mask.

Per frame (``mask_quality``), with R the render of the registered body (the performer's posture after stage 4, or
the matched reference after stage 2) through the camera, and M the mask:

* ``render_iou``: |M & R| / |M | R|;
* ``far_fraction``: share of M farther than ``far_height_fraction`` of the person's height from R (a ghost of an
  earlier pose, a second person, a shadow the body cannot cast);
* ``missing_fraction``: share of R farther than that from M (a part lost: a hole, a held part in the background).

A frame is flagged when its overlap is below ``min_render_iou`` or below the clip's median by more than
``max_iou_drop`` (the render is the expert's body: its overlap with a good mask is a clip's property, not a
constant), or when far or missing pixels exceed their shares. Masks are (N, H, W) bool, (row, col).

``renders`` may hold alternatives per frame, (N, K, H, W): the registered posture first, then stage 3's candidates
for that frame. Each frame is judged against the alternative that overlaps its mask most (``render_index``): stage
4's smoothness pulls a frame's chosen posture towards its neighbours', so next to a stretch of bad masks a good mask
was judged against a body off it (measured on ``scripts/bench_phone_flags.py``'s clips: chosen posture 0.40-0.63
against the best candidate's 0.82-0.87 on such good masks; bad masks 0.34-0.69 against any of them).
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ParameterError
from .params import MaskQualityParams


@dataclass(kw_only=True)
class MaskQuality:
    render_iou: np.ndarray  # (N,) NaN at frames not judged
    far_fraction: np.ndarray  # (N,)
    missing_fraction: np.ndarray  # (N,)
    render_index: np.ndarray  # (N,) int: the alternative judged against (0: the first, the registered posture)
    flagged: np.ndarray  # (N,) bool
    reasons: list  # (N,) tuple of "low_overlap", "far_parts", "missing_parts"
    params: MaskQualityParams

    @property
    def flagged_frames(self):
        return np.nonzero(self.flagged)[0].tolist()

    def to_report(self):
        def r(a):
            return [None if not np.isfinite(v) else round(float(v), 4) for v in a]
        return {"render_iou": r(self.render_iou), "far_fraction": r(self.far_fraction),
                "missing_fraction": r(self.missing_fraction), "render_index": self.render_index.tolist(),
                "flagged_frames": self.flagged_frames,
                "reasons": {str(f): list(self.reasons[f]) for f in self.flagged_frames},
                "median_render_iou": (None if not np.isfinite(self.render_iou).any()
                                      else round(float(np.nanmedian(self.render_iou)), 4))}


def mask_quality(masks, renders, valid=None, params=MaskQualityParams()):
    """MaskQuality of ``masks`` ((N, H, W) bool) against ``renders`` ((N, H, W) bool, or (N, K, H, W): K alternatives
    per frame, the first the registered posture); ``valid`` (N,) bool: frames judged."""
    masks, renders = np.asarray(masks, bool), np.asarray(renders, bool)
    if renders.ndim == 3:
        renders = renders[:, None]
    if masks.ndim != 3 or renders.ndim != 4 or renders.shape[:1] + renders.shape[2:] != masks.shape:
        raise ParameterError(f"`masks` must be (N, H, W) and `renders` (N, H, W) or (N, K, H, W) alike, got "
                             f"{masks.shape} and {renders.shape}.")
    n = len(masks)
    valid = np.ones(n, bool) if valid is None else np.asarray(valid, bool)
    inter = (renders & masks[:, None]).sum(axis=(2, 3))
    union = (renders | masks[:, None]).sum(axis=(2, 3))
    index = np.argmax(np.where(union > 0, inter / np.maximum(union, 1), 1.0), axis=1)
    renders = renders[np.arange(n), index]
    iou, far, missing = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    rows = renders.any(axis=2)
    heights = [np.ptp(np.nonzero(r)[0]) + 1 for r in rows if r.any()]
    reach = max(1, int(round(params.far_height_fraction * (np.median(heights) if heights else masks.shape[1]))))
    for f in np.nonzero(valid)[0]:
        m, r = masks[f], renders[f]
        union = np.count_nonzero(m | r)
        iou[f] = np.count_nonzero(m & r) / union if union else 1.0
        if not r.any():
            far[f], missing[f] = (1.0 if m.any() else 0.0), 0.0
            continue
        dist = cv2.distanceTransform((~r).astype(np.uint8), cv2.DIST_L2, 3)
        far[f] = np.count_nonzero(m & (dist > reach)) / max(np.count_nonzero(m), 1)
        gap = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3)
        missing[f] = np.count_nonzero(r & (gap > reach)) / np.count_nonzero(r)
    median = float(np.nanmedian(iou)) if np.isfinite(iou).any() else np.nan
    reasons = []
    for f in range(n):
        why = ()
        if valid[f]:
            if iou[f] < params.min_render_iou or iou[f] < median - params.max_iou_drop:
                why += ("low_overlap",)
            if far[f] > params.max_far_fraction:
                why += ("far_parts",)
            if missing[f] > params.max_missing_fraction:
                why += ("missing_parts",)
        reasons.append(why)
    flagged = np.array([bool(w) for w in reasons])
    return MaskQuality(render_iou=iou, far_fraction=far, missing_fraction=missing, render_index=index,
                       flagged=flagged, reasons=reasons, params=params)
