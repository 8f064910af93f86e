"""Camera motion of a video: the background's displacement against a reference image (step 1 of ``segment``)."""

import logging

import cv2
import numpy as np

from .params import SegmentationParams

log = logging.getLogger(__name__)


def camera_motion_px(frames_bgr, params=SegmentationParams(), reference_bgr=None):
    """(N,) largest image-corner displacement (px) of the background between a reference image (the
    clean plate, else the first frame) and each checked frame; inf where the alignment failed, NaN
    for frames not checked."""
    frames = np.asarray(frames_bgr)
    n = len(frames)
    out = np.full(n, np.nan)
    if params.camera_check_frames == 0 or n == 0:
        return out
    ref = frames[0] if reference_bgr is None else reference_bgr
    ref_gray = cv2.cvtColor(ref, cv2.COLOR_BGR2GRAY)
    h, w = ref_gray.shape
    pts = cv2.goodFeaturesToTrack(ref_gray, maxCorners=400, qualityLevel=0.01, minDistance=max(3, h // 60))
    idx = np.unique(np.linspace(0 if reference_bgr is not None else 1, n - 1,
                                min(n, params.camera_check_frames)).round().astype(int))
    if reference_bgr is None:
        out[0] = 0.0
    if pts is None or len(pts) < params.camera_min_inliers:
        log.info("camera check: only %d features in the reference image; skipped", 0 if pts is None else len(pts))
        return out
    xy = pts.reshape(-1, 2)
    cells = len(set(zip((xy[:, 0] * 8 // w).astype(int), (xy[:, 1] * 8 // h).astype(int)))) / 64.0
    if cells < params.camera_min_feature_cells:
        # Features clustered on a plain backdrop sit on the performer: their motion is not the camera's.
        log.info("camera check: features cover %.2f of the reference image (< %.2f); skipped", cells,
                 params.camera_min_feature_cells)
        return out
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float64)
    for i in idx:
        gray = cv2.cvtColor(frames[i], cv2.COLOR_BGR2GRAY)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(ref_gray, gray, pts, None, winSize=(21, 21), maxLevel=3)
        good = st.reshape(-1) == 1
        if good.sum() < params.camera_min_inliers:
            out[i] = np.inf
            continue
        a, inl = cv2.estimateAffinePartial2D(pts[good], nxt[good], method=cv2.RANSAC, ransacReprojThreshold=1.5)
        if a is None or inl is None or inl.sum() < params.camera_min_inliers:
            out[i] = np.inf
            continue
        moved = corners @ a[:, :2].T + a[:, 2] - corners
        out[i] = float(np.linalg.norm(moved, axis=1).max())
    return out
