"""Camera motion compensated: each frame's background motion against one reference frame, and the frames
warped to it (a handheld phone: pan, shake, zoom).

Per frame (``estimate_camera_motion``): corners of the reference frame's background (goodFeaturesToTrack,
outside an optional person mask) are tracked by pyramidal Lucas-Kanade into the frame *after* it is warped
to the reference by the previous frame's motion (so a zoom or a large pan leaves only a small residual for
LK), checked forward-backward, and a homography is fitted to them by RANSAC; the frame's motion is the
prediction composed with that residual. Tracking always starts from the reference, so errors do not
accumulate. A frame whose features do not follow (fewer than ``camera_min_inliers`` inliers, or under
``camera_min_inlier_fraction`` of the tracked ones: a cut, or the camera following the athlete) or whose
view holds under ``camera_min_overlap`` of the reference image (the view leaves the background the reference
frame shows) cannot be compensated; ``CameraMotion.message`` names those frames.

Homographies ``H`` map reference pixels to the frame's, in OpenCV's convention (integer pixel centres,
(col, row)); ``scaled_homography`` moves one to another image size (``cv2.resize``'s mapping). The
translation, rotation and scale reported per frame are those of the homography at the image centre.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ParameterError
from .masks import coarse_mask
from .params import SegmentationParams

FLAGS = ("reference", "ok", "lost", "out_of_view")


@dataclass(kw_only=True)
class CameraMotion:
    """Per-frame motion of the background relative to ``reference_frame`` (see the module docstring)."""

    reference_frame: int
    homographies: np.ndarray  # (N, 3, 3) reference px -> frame px (OpenCV convention), at ``size_px``
    size_px: tuple  # (W, H) of the images the homographies are for
    translation_px: np.ndarray  # (N, 2) (col, row) motion of the image centre
    rotation_deg: np.ndarray  # (N,) in-plane rotation, counter-clockwise on the screen positive
    scale: np.ndarray  # (N,) zoom factor (> 1: the frame shows the scene larger than the reference)
    inliers: np.ndarray  # (N,) RANSAC inlier features
    overlap: np.ndarray  # (N,) share of the frame's view inside the reference image
    flags: list  # (N,) one of FLAGS

    @property
    def ok(self):
        return all(f in ("reference", "ok") for f in self.flags)

    @property
    def message(self):
        if self.ok:
            return (f"camera motion compensated against frame {self.reference_frame}: largest shift "
                    f"{float(np.abs(self.translation_px).max()):.1f} px, rotation "
                    f"{float(np.abs(self.rotation_deg).max()):.2f} deg, scale {float(self.scale.min()):.3f}-"
                    f"{float(self.scale.max()):.3f}.")
        parts = []
        for flag, why in (("lost", "the background's features do not follow the reference frame (a cut, or the "
                                   "camera following the athlete)"),
                          ("out_of_view", "the background leaves the frame (under the required overlap with "
                                          "the reference frame)")):
            frames = [i for i, f in enumerate(self.flags) if f == flag]
            if frames:
                parts.append(f"frame{'s' if len(frames) > 1 else ''} {frame_ranges(frames)}: {why}")
        return "camera motion cannot be compensated: " + "; ".join(parts) + "."

    def scaled(self, size_px):
        """The same motion for frames resized to (W, H) ``size_px`` (the video's own size)."""
        homs = np.array([scaled_homography(h, self.size_px, size_px) for h in self.homographies])
        parts = [decompose(h, size_px) for h in homs]
        return CameraMotion(reference_frame=self.reference_frame, homographies=homs, size_px=tuple(size_px),
                            translation_px=np.array([p[0] for p in parts]),
                            rotation_deg=np.array([p[1] for p in parts]), scale=np.array([p[2] for p in parts]),
                            inliers=self.inliers, overlap=self.overlap, flags=list(self.flags))

    def to_report(self):
        """JSON-ready per-frame table for report.json."""
        return {"reference_frame": self.reference_frame, "compensated": self.ok, "message": self.message,
                "size_px": list(self.size_px),
                "frames": [{"frame": i, "translation_px": [round(float(v), 3) for v in self.translation_px[i]],
                            "rotation_deg": round(float(self.rotation_deg[i]), 4),
                            "scale": round(float(self.scale[i]), 5), "inliers": int(self.inliers[i]),
                            "overlap": round(float(self.overlap[i]), 4), "flag": self.flags[i],
                            "homography": [[float(v) for v in row] for row in self.homographies[i]]}
                           for i in range(len(self.flags))]}


def frame_ranges(frames):
    """'3-7, 12' for [3, 4, 5, 6, 7, 12]."""
    out, frames = [], sorted(int(f) for f in frames)
    start = prev = frames[0]
    for f in frames[1:] + [None]:
        if f is not None and f == prev + 1:
            prev = f
            continue
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
        if f is not None:
            start = prev = f
    return ", ".join(out)


def _gray(img):
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def decompose(h, size_px):
    """(translation (2,), rotation_deg, scale) of homography ``h`` at the centre of a (W, H) image."""
    w, hh = size_px
    c = np.array([(w - 1) / 2.0, (hh - 1) / 2.0])
    jac = _jacobian(h, c)
    moved = _apply(h, c[None])[0]
    scale = float(np.sqrt(abs(np.linalg.det(jac))))
    # Image rows point down: a counter-clockwise turn on the screen is a negative angle in (col, row).
    rotation = -float(np.degrees(np.arctan2(jac[1, 0] - jac[0, 1], jac[0, 0] + jac[1, 1])))
    return moved - c, rotation, scale


def _apply(h, xy):
    p = np.c_[xy, np.ones(len(xy))] @ np.asarray(h).T
    return p[:, :2] / p[:, 2:3]


def _jacobian(h, xy):
    x, y = xy
    d = h[2, 0] * x + h[2, 1] * y + h[2, 2]
    u = h[0, 0] * x + h[0, 1] * y + h[0, 2]
    v = h[1, 0] * x + h[1, 1] * y + h[1, 2]
    return np.array([[h[0, 0] * d - u * h[2, 0], h[0, 1] * d - u * h[2, 1]],
                     [h[1, 0] * d - v * h[2, 0], h[1, 1] * d - v * h[2, 1]]]) / (d * d)


def _overlap(h, size_px, n=24):
    """Share of the frame's view (homography ``h``) that lies inside the reference image: a zoom in keeps 1,
    a pan away from the reference's background lowers it."""
    w, hh = size_px
    gx, gy = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, hh - 1, n))
    p = _apply(np.linalg.inv(h), np.c_[gx.ravel(), gy.ravel()])
    return float(np.mean((p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= hh - 1)))


def reference_features(reference_bgr, exclude=None, max_features=600):
    """(K, 1, 2) float32 corners of the reference image outside the (dilated) ``exclude`` mask."""
    gray = _gray(reference_bgr)
    h, w = gray.shape
    mask = None
    if exclude is not None:
        grown = cv2.dilate(exclude.astype(np.uint8), np.ones((9, 9), np.uint8))
        mask = (grown == 0).astype(np.uint8) * 255
    pts = cv2.goodFeaturesToTrack(gray, maxCorners=max_features, qualityLevel=0.01,
                                  minDistance=max(3, min(h, w) // 60), mask=mask, blockSize=5)
    return np.zeros((0, 1, 2), np.float32) if pts is None else pts.astype(np.float32)


def align_to_reference(ref_gray, pts, image, h_pred, exclude=None, params=SegmentationParams()):
    """(H reference px -> image px, inlier count, tracked count) of one image, from the prediction ``h_pred``.
    ``exclude``: (H, W) bool in the image's pixels (the person): features landing there are dropped."""
    h, w = ref_gray.shape
    warped = cv2.warpPerspective(_gray(image), h_pred, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    seen = cv2.warpPerspective(np.full(image.shape[:2], 255, np.uint8), h_pred, (w, h),
                               flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    # Unseen pixels take the reference's: black there fails LK's pyramid levels for most points near it.
    warped[seen == 0] = ref_gray[seen == 0]
    if exclude is not None:
        grown = cv2.dilate(exclude.astype(np.uint8) * 255, np.ones((9, 9), np.uint8))
        seen &= ~cv2.warpPerspective(grown, h_pred, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    seen = cv2.erode(seen, np.ones((11, 11), np.uint8))  # LK windows reaching past the frame's edge
    if len(pts) == 0:
        return h_pred, 0, 0
    lk = dict(winSize=(21, 21), maxLevel=3, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(ref_gray, warped, pts, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(warped, ref_gray, nxt, None, **lk)
    p0, p1 = pts.reshape(-1, 2), nxt.reshape(-1, 2)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(back.reshape(-1, 2) - p0, axis=1) < 1.0)
    inside = (p1[:, 0] >= 0) & (p1[:, 0] < w) & (p1[:, 1] >= 0) & (p1[:, 1] < h)
    ok &= inside
    ok[inside] &= seen[p1[inside, 1].astype(int), p1[inside, 0].astype(int)] > 0
    n_tracked = int(ok.sum())
    if n_tracked < max(params.camera_min_inliers, 4):
        return h_pred, n_tracked, n_tracked
    model = params.camera_motion_model
    if model == "homography":
        r, inl = cv2.findHomography(p0[ok], p1[ok], cv2.RANSAC, 1.0, maxIters=2000, confidence=0.999)
    else:
        a, inl = cv2.estimateAffinePartial2D(p0[ok], p1[ok], method=cv2.RANSAC, ransacReprojThreshold=1.0)
        r = None if a is None else np.vstack([a, [0, 0, 1]])
    if r is None or inl is None:
        return h_pred, 0, n_tracked
    return h_pred @ r, int(inl.sum()), n_tracked


def estimate_camera_motion(frames_bgr, params=SegmentationParams(), exclude_masks=None, reference_frame=0):
    """CameraMotion of every frame against ``reference_frame`` (see the module docstring).

    ``frames_bgr``: (N, H, W, 3) uint8; ``exclude_masks``: optional (N, H, W) bool, the person in each frame
    (a first-pass mask): no feature is taken there.
    """
    frames = np.asarray(frames_bgr)
    n = len(frames)
    if not 0 <= reference_frame < n:
        raise ParameterError(f"`reference_frame` must be in 0..{n - 1}, got {reference_frame}.")
    hh, w = frames.shape[1:3]
    ref_gray = _gray(frames[reference_frame])
    excl = (lambda i: None) if exclude_masks is None else (lambda i: exclude_masks[i])
    pts = reference_features(ref_gray, excl(reference_frame))
    homs = np.tile(np.eye(3), (n, 1, 1))
    inliers = np.zeros(n, int)
    flags = ["ok"] * n
    flags[reference_frame] = "reference"
    inliers[reference_frame] = len(pts)
    for order in (range(reference_frame + 1, n), range(reference_frame - 1, -1, -1)):
        pred = np.eye(3)
        for i in order:
            hi, n_in, n_tracked = align_to_reference(ref_gray, pts, frames[i], pred, excl(i), params)
            hi, n_in2, _ = align_to_reference(ref_gray, pts, frames[i], hi, excl(i), params)  # residual of a zoom
            n_in = max(n_in, n_in2)
            homs[i], inliers[i] = hi, n_in
            if n_in < params.camera_min_inliers or n_in < params.camera_min_inlier_fraction * max(n_tracked, 1):
                flags[i] = "lost"
            else:
                pred = hi
    overlap = np.array([_overlap(h, (w, hh)) for h in homs])
    for i in range(n):
        if flags[i] == "ok" and overlap[i] < params.camera_min_overlap:
            flags[i] = "out_of_view"
    parts = [decompose(h, (w, hh)) for h in homs]
    return CameraMotion(reference_frame=reference_frame, homographies=homs, size_px=(w, hh),
                        translation_px=np.array([p[0] for p in parts]), rotation_deg=np.array([p[1] for p in parts]),
                        scale=np.array([p[2] for p in parts]), inliers=inliers, overlap=overlap, flags=flags)


def scaled_homography(h, from_size_px, to_size_px):
    """Homography ``h`` (OpenCV convention) for images resized from (W, H) ``from_size_px`` to ``to_size_px``."""
    sx = to_size_px[0] / from_size_px[0]
    sy = to_size_px[1] / from_size_px[1]
    s = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
    return s @ np.asarray(h) @ np.linalg.inv(s)


def warp_to_reference(image, h, size_px=None, nearest=False):
    """``image`` (frame px) resampled onto the reference frame's pixels: (warped, (H, W) bool seen)."""
    size = tuple(size_px) if size_px is not None else (image.shape[1], image.shape[0])
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    warped = cv2.warpPerspective(image, h, size, flags=interp | cv2.WARP_INVERSE_MAP)
    seen = cv2.warpPerspective(np.full(image.shape[:2], 255, np.uint8), h, size,
                               flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    # Interpolated pixels at the view's edge mix in the black outside: not seen.
    return warped, cv2.erode(seen, np.ones((5, 5), np.uint8), borderValue=255) > 0


def warp_video(frames_bgr, motion):
    """(N, H, W, 3) frames of any size warped to the reference frame (homographies scaled to their size),
    and (N, H, W) bool: pixels the frame saw."""
    frames = np.asarray(frames_bgr)
    size = (frames.shape[2], frames.shape[1])
    out = np.empty_like(frames)
    seen = np.empty(frames.shape[:3], bool)
    for i, f in enumerate(frames):
        h = scaled_homography(motion.homographies[i], motion.size_px, size)
        out[i], seen[i] = warp_to_reference(f, h, size)
    return out, seen


def median_seen(frames_bgr, seen, max_frames=60):
    """(H, W, 3) uint8 temporal median of evenly sampled warped frames over the frames that saw each pixel."""
    idx = np.unique(np.linspace(0, len(frames_bgr) - 1, min(len(frames_bgr), max_frames)).round().astype(int))
    frames, seen = np.asarray(frames_bgr)[idx], np.asarray(seen)[idx]
    out = np.median(frames, axis=0)
    partly = ~seen.all(axis=0) & seen.any(axis=0)
    if partly.any():  # only the pixels some frames missed need the slower masked median
        vals = frames[:, partly].astype(np.float32)
        vals[~seen[:, partly]] = np.nan
        out[partly] = np.nanmedian(vals, axis=0)
    return out.astype(np.uint8)


def compensate(frames_bgr, params=SegmentationParams(), plate_bgr=None, person_masks=None):
    """Frames (and a clean plate) warped to the first frame: (CameraMotion, warped frames, (N, H, W) bool seen,
    warped plate or None). Two passes: the second takes no feature where the first pass's warped frames differ
    from their median (the person), unless ``person_masks`` (N, H, W) bool, in frame pixels, are given."""
    frames = np.asarray(frames_bgr)
    motion = estimate_camera_motion(frames, params, person_masks)
    if not motion.ok:
        return motion, None, None, None
    warped, seen = warp_video(frames, motion)
    if person_masks is None:
        bg = median_seen(warped, seen, params.background_max_frames)
        person = []
        for w, s, h in zip(warped, seen, motion.homographies):
            fg = coarse_mask(w, bg, params) & s
            fg = fg if fg.mean() < 0.5 else np.zeros_like(fg)  # a failed first pass: exclude nothing there
            person.append(cv2.warpPerspective(fg.astype(np.uint8), h, (fg.shape[1], fg.shape[0]),
                                              flags=cv2.INTER_NEAREST) > 0)  # back to the frame's pixels
        second = estimate_camera_motion(frames, params, np.array(person))
        if second.ok:
            motion = second
            warped, seen = warp_video(frames, motion)
    plate = None
    if plate_bgr is not None:
        ref_gray = _gray(frames[motion.reference_frame])
        pts = reference_features(ref_gray)
        h, _, _ = align_to_reference(ref_gray, pts, plate_bgr, np.eye(3), None, params)
        h, _, _ = align_to_reference(ref_gray, pts, plate_bgr, h, None, params)
        plate, plate_seen = warp_to_reference(plate_bgr, h)
        plate[~plate_seen] = median_seen(warped, seen, params.background_max_frames)[~plate_seen]
    return motion, warped, seen, plate
