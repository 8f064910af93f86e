"""Segmentation steps on one frame: background model, coarse mask (difference, shadows, skin, hysteresis),
refinement (edge alpha, GrabCut, holes), and an overlay to look at. Images are (row, col) BGR uint8."""

import cv2
import numpy as np

from .params import SegmentationParams
from .tracks import disk


def background_model(frames_bgr, params=SegmentationParams()):
    """(H, W, 3) uint8 background of evenly sampled frames.

    "mog2": OpenCV MOG2's background image; otherwise the temporal median ("uncovered" starts from it,
    ``background.uncovered_background``).
    """
    frames = np.asarray(frames_bgr)
    idx = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), params.background_max_frames)).round()
                    .astype(int))
    if params.background_method != "mog2":
        return np.median(frames[idx], axis=0).astype(np.uint8)
    mog = cv2.createBackgroundSubtractorMOG2(history=len(idx), varThreshold=16, detectShadows=False)
    for _ in range(2):  # a second pass lets the mixture settle on the static modes
        for i in idx:
            mog.apply(frames[i])
    return mog.getBackgroundImage()


def skin_mask(image_bgr, params=SegmentationParams()):
    """(H, W) bool: pixels inside the YCrCb skin box of ``params``."""
    ycc = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2YCrCb)
    cr, cb = ycc[..., 1], ycc[..., 2]
    (cr0, cr1), (cb0, cb1) = params.skin_cr_range_u8, params.skin_cb_range_u8
    return (cr >= cr0) & (cr <= cr1) & (cb >= cb0) & (cb <= cb1) & (ycc[..., 0] > 40)


def coarse_mask(frame_bgr, background_bgr, params=SegmentationParams()):
    """(H, W) bool foreground of one frame against the background (steps 2-3 of the module docstring)."""
    f = frame_bgr.astype(np.float32)
    b = background_bgr.astype(np.float32)
    if params.blur_sigma_px > 0:
        f = cv2.GaussianBlur(f, (0, 0), params.blur_sigma_px)
        b = cv2.GaussianBlur(b, (0, 0), params.blur_sigma_px)
    if params.compensate_gain:
        ratio = f.reshape(-1, 3).sum(axis=1) / np.maximum(b.reshape(-1, 3).sum(axis=1), 1.0)
        gain = float(np.median(ratio))
        if 0.5 < gain < 2.0:
            f = f / gain
    diff = np.abs(f - b).max(axis=2)
    strong = diff > params.strong_diff_u8
    weak = diff > params.weak_diff_u8
    # Shadow: the frame is the background scaled by a ratio < 1, chromaticity unchanged.
    bb = np.maximum((b * b).sum(axis=2), 1.0)
    ratio = (f * b).sum(axis=2) / bb
    chroma = np.linalg.norm(f - ratio[..., None] * b, axis=2)
    shadow = (ratio >= params.shadow_min_ratio) & (ratio <= params.shadow_max_ratio) & \
             (chroma <= params.shadow_max_chroma_u8)
    strong &= ~shadow
    weak &= ~shadow
    if params.skin:
        strong |= weak & skin_mask(frame_bgr, params) & ~skin_mask(background_bgr, params)
    mask = _hysteresis(weak, strong)
    if params.open_radius_px > 0:
        mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, disk(params.open_radius_px)) > 0
    if params.close_radius_px > 0:
        mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, disk(params.close_radius_px)) > 0
    return mask


def refine_mask(frame_bgr, mask, params=SegmentationParams(), background_bgr=None):
    """Refine a coarse ``mask`` of ``frame_bgr``: the edge band re-decided by alpha against the
    background (when given), GrabCut (when ``grabcut_iterations`` > 0), small holes filled."""
    mask = np.asarray(mask, bool)
    if not mask.any():
        return mask
    h, w = mask.shape
    if background_bgr is not None and params.edge_band_px > 0:
        mask = edge_alpha_refine(frame_bgr, background_bgr, mask, params)
    band = params.grabcut_band_px
    out = mask
    if params.grabcut_iterations > 0 and band > 0:
        ys, xs = np.nonzero(mask)
        m = 3 * band + 2
        r0, r1 = max(ys.min() - m, 0), min(ys.max() + m + 1, h)
        c0, c1 = max(xs.min() - m, 0), min(xs.max() + m + 1, w)
        sub = mask[r0:r1, c0:c1].astype(np.uint8)
        inner = cv2.erode(sub, disk(band)) > 0
        outer = cv2.dilate(sub, disk(band)) > 0
        gc = np.full(sub.shape, cv2.GC_BGD, np.uint8)
        gc[outer] = cv2.GC_PR_BGD
        gc[sub > 0] = cv2.GC_PR_FGD
        gc[inner] = cv2.GC_FGD
        if (gc == cv2.GC_FGD).any() and (gc == cv2.GC_BGD).any():
            bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
            img = np.ascontiguousarray(frame_bgr[r0:r1, c0:c1])
            cv2.grabCut(img, gc, None, bgd, fgd, params.grabcut_iterations, cv2.GC_INIT_WITH_MASK)
            out = np.zeros_like(mask)
            out[r0:r1, c0:c1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
            out = components_touching(out, mask)
    return fill_holes(out, params.max_hole_area_fraction * h * w)


def edge_alpha_refine(frame_bgr, background_bgr, mask, params=SegmentationParams()):
    """Re-decide pixels near the edge of ``mask``: with F the mean colour of the mask's interior
    nearby and B the background, a pixel I is foreground when its alpha, the projection of I - B
    on F - B, exceeds 1/2 (edge pixels mix the two; the coarse threshold misplaces them)."""
    f = frame_bgr.astype(np.float32)
    b = background_bgr.astype(np.float32)
    m8 = mask.astype(np.uint8)
    inner = cv2.erode(m8, disk(1)).astype(np.float32)
    band = (cv2.dilate(m8, disk(params.edge_band_px)) > 0) & ~(inner > 0)
    win = (params.edge_window_px, params.edge_window_px)
    count = cv2.boxFilter(inner, -1, win, normalize=False)
    fg = cv2.boxFilter(f * inner[..., None], -1, win, normalize=False) / np.maximum(count, 1e-6)[..., None]
    d = fg - b
    dd = (d * d).sum(axis=2)
    alpha = ((f - b) * d).sum(axis=2) / np.maximum(dd, 1e-6)
    decide = band & (count > 0) & (dd >= params.edge_min_contrast_u8 ** 2)
    out = mask.copy()
    out[decide] = alpha[decide] > 0.5
    return out


def fill_holes(mask, max_area_px):
    """Fill background regions enclosed by ``mask`` that are smaller than ``max_area_px``."""
    inv = (~np.asarray(mask, bool)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    out = np.array(mask, bool, copy=True)
    h, w = out.shape
    for k in range(1, n):
        x, y, bw, bh, area = stats[k]
        touches = x == 0 or y == 0 or x + bw == w or y + bh == h
        if not touches and area <= max_area_px:
            out[labels == k] = True
    return out


def overlay(frame_bgr, mask, color_bgr=(0, 220, 0), alpha=0.45):
    """``frame_bgr`` with ``mask`` tinted in ``color_bgr`` and its outline drawn (for looking at results)."""
    img = np.array(frame_bgr, np.uint8, copy=True)
    m = np.asarray(mask, bool)
    tint = np.array(color_bgr, np.float32)
    img[m] = np.clip((1 - alpha) * img[m] + alpha * tint, 0, 255).astype(np.uint8)
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, color_bgr, max(1, img.shape[0] // 400))
    return img



def _hysteresis(weak, strong):
    """Weak pixels in 8-connected regions that hold a strong pixel."""
    # cv2, not scipy.ndimage.label: identical, 5-7% faster (240x320 to 1080x1920, with the lookup).
    n, labels = cv2.connectedComponents((weak | strong).astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[np.unique(labels[strong])] = True
    keep[0] = False
    return keep[labels]


def components_touching(mask, seed):
    """Components of ``mask`` that overlap ``seed`` (GrabCut can grab unconnected background patches; carried held
    parts join the mask)."""
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    keep = np.zeros(n, bool)
    keep[np.unique(labels[seed & mask])] = True
    keep[0] = False
    return keep[labels]
