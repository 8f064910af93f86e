"""The performer's body region S' in every frame of a video from a stationary camera.

Steps, per video (``segment_video``):

1. Camera check: sparse features of a reference image (the clean plate, else the first frame)
   are tracked (pyramidal Lucas-Kanade) into sampled frames and a similarity transform is fitted
   (RANSAC). A frame whose transform moves the image corners by more than
   ``camera_max_shift_px``, or whose alignment fails (too few inliers), has a moved camera; too
   many such frames give status ``moving_camera`` and no masks (a background model cannot hold).
   A reference image whose features cluster in a small part of it (a plain backdrop: they sit
   on the performer) cannot show camera motion; the check is skipped then.
2. Background: the user's clean plate, else the per-pixel temporal median of sampled frames
   (or OpenCV's MOG2 background image). Each frame's overall gain against it is compensated (phones
   change exposure).
3. Coarse mask per frame: colour difference to the background with hysteresis (strong pixels,
   plus weak ones connected to them), cast shadows removed (darker, same chromaticity), and
   skin-coloured pixels (a YCrCb rule after Chai and Ngan, the explicit-rule form of the skin
   models Jones and Rehg compare) that differ from a non-skin background. Morphological opening
   and closing, then connected components.
4. Temporal consistency (``person_tracks``): components close to each other form one blob; blobs
   are linked across frames by bounding-box overlap into tracks. A person is a track that persists (a share of the
   frames), is large enough and moves (its mask changes between frames); static clutter and
   flicker are dropped. The performer is the person track of largest total area; more than one
   person track seen together gives status ``multiple_people`` (the masks hold the performer);
   none gives ``no_person`` (empty masks).
5. Refinement of the performer's blob: pixels near its edge re-decided by their alpha between the
   local foreground colour and the background (edge pixels mix the two), optionally GrabCut seeded
   from the blob (sure foreground inside, probable near the edge, background outside a band; off
   by default: it lowered the benchmark IoU, see scripts/bench_segmentation.py), small holes filled.

Limits: a background estimated from the video holds only where the performer uncovers the scene
for most of the sampled frames; where he stays (a golf address, a short clip) the median holds
his colours, and the mask has holes there and a "ghost" where he was. Give a clean plate then.
Two people who touch in every frame form one blob (one person is reported).

Frames are (row, col) BGR uint8 as OpenCV reads them; masks are (N, H, W) bool at the frames'
size. Work is done at ``working_height_px`` and the masks scaled back. Pixel sizes in the
parameters are at the working size.
"""

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputFileError, ParameterError, SportregError
from .tracks import blob_mask, disk, frame_blobs, is_person, link_tracks, track_motion
from ..io.video import read_masks

log = logging.getLogger(__name__)

STATUSES = ("ok", "multiple_people", "no_person", "moving_camera")


class SegmentationError(SportregError):
    """Segmentation could not give the performer's body region (moving camera, no person, ...)."""


@dataclass(frozen=True)
class SegmentationParams:
    """Parameters of :func:`segment_video`; pixel sizes at the working size, colours in 8-bit levels."""

    working_height_px: int = 480  # frames taller than this are processed downscaled to it
    background_method: str = "median"  # "median" (temporal median) or "mog2" (OpenCV MOG2 background image)
    background_max_frames: int = 60  # frames (evenly spaced) used to build the background model
    compensate_gain: bool = True  # divide each frame by its median gain against the background
    blur_sigma_px: float = 0.0  # Gaussian blur before differencing (sensor noise, compression)
    strong_diff_u8: float = 30.0  # colour difference (max over B, G, R) that marks foreground
    weak_diff_u8: float = 14.0  # weaker difference, kept when connected to strong foreground
    shadow_min_ratio: float = 0.55  # a pixel this much darker than the background ...
    shadow_max_ratio: float = 0.92  # ... up to this much, with the same chromaticity, is a shadow
    shadow_max_chroma_u8: float = 10.0  # chromaticity difference allowed for a shadow
    skin: bool = True  # add skin-coloured pixels that differ (weakly) from a non-skin background
    skin_cr_range_u8: tuple = (135, 175)  # YCrCb Cr range of skin
    skin_cb_range_u8: tuple = (80, 128)  # YCrCb Cb range of skin
    open_radius_px: int = 0  # morphological opening (removes specks)
    close_radius_px: int = 3  # morphological closing (joins thin gaps)
    group_gap_fraction: float = 0.025  # components with a gap below this share of the image height are one
    # blob (a hand the coarse mask detached stays with the body)
    min_component_area_fraction: float = 0.0005  # components smaller than this share of the image are noise
    min_person_area_fraction: float = 0.004  # a person covers at least this share of the image (median)
    min_track_fraction: float = 0.3  # a person is seen in at least this share of the frames
    min_motion: float = 0.02  # a person's mask changes by at least this (median 1 - IoU of consecutive frames)
    link_min_iou: float = 0.05  # bounding-box IoU that links blobs of consecutive frames
    edge_band_px: int = 2  # edge refinement: pixels this close to the coarse edge are re-decided by alpha
    edge_window_px: int = 7  # window over which the local foreground colour is averaged
    edge_min_contrast_u8: float = 20.0  # below this foreground/background contrast the coarse label stays
    grabcut_iterations: int = 0  # > 0: GrabCut refinement (lowered the benchmark IoU; see the README)
    grabcut_band_px: int = 5  # probable-foreground / probable-background band around the coarse edge
    max_hole_area_fraction: float = 0.0005  # holes in the mask smaller than this share of the image are filled
    camera_check_frames: int = 12  # frames checked for camera motion (evenly spaced)
    camera_max_shift_px: float = 2.0  # largest image-corner displacement of a still camera
    camera_min_inliers: int = 20  # fewer inlier features: the alignment failed
    camera_max_moved_fraction: float = 0.15  # more checked frames with a moved camera: status moving_camera
    camera_min_feature_cells: float = 0.35  # share of an 8x8 grid over the reference image that must hold
    # features; fewer: a plain backdrop whose only features are on the performer, the check is skipped
    seed: int = 0  # OpenCV's RNG seed (GrabCut's GMM initialisation)

    def __post_init__(self):
        if self.working_height_px < 32:
            raise ParameterError(f"`working_height_px` must be at least 32, got {self.working_height_px}.")
        if self.background_method not in ("median", "mog2"):
            raise ParameterError(f"`background_method` must be 'median' or 'mog2', got {self.background_method!r}.")
        if self.background_max_frames < 1:
            raise ParameterError(f"`background_max_frames` must be >= 1, got {self.background_max_frames}.")
        if not 0 < self.weak_diff_u8 <= self.strong_diff_u8:
            raise ParameterError(f"need 0 < `weak_diff_u8` <= `strong_diff_u8`, got {self.weak_diff_u8}, "
                                 f"{self.strong_diff_u8}.")
        if not 0 < self.shadow_min_ratio <= self.shadow_max_ratio <= 1:
            raise ParameterError(f"need 0 < `shadow_min_ratio` <= `shadow_max_ratio` <= 1, got "
                                 f"{self.shadow_min_ratio}, {self.shadow_max_ratio}.")
        for name in ("skin_cr_range_u8", "skin_cb_range_u8"):
            r = getattr(self, name)
            if len(r) != 2 or not 0 <= r[0] < r[1] <= 255:
                raise ParameterError(f"`{name}` must be (low, high) in 0..255, got {r!r}.")
        for name in ("open_radius_px", "close_radius_px", "grabcut_iterations", "edge_band_px",
                     "grabcut_band_px", "camera_check_frames", "camera_min_inliers"):
            if getattr(self, name) < 0:
                raise ParameterError(f"`{name}` must be >= 0, got {getattr(self, name)}.")
        for name in ("min_component_area_fraction", "min_person_area_fraction", "min_track_fraction",
                     "min_motion", "link_min_iou", "group_gap_fraction", "max_hole_area_fraction",
                     "camera_max_moved_fraction", "camera_min_feature_cells"):
            if not 0 <= getattr(self, name) <= 1:
                raise ParameterError(f"`{name}` must be in [0, 1], got {getattr(self, name)}.")
        if not self.camera_max_shift_px > 0:
            raise ParameterError(f"`camera_max_shift_px` must be positive, got {self.camera_max_shift_px}.")


@dataclass
class SegmentationResult:
    status: str  # one of STATUSES
    message: str
    masks: np.ndarray | None  # (N, H, W) bool, the performer's region; None when status is moving_camera
    source: str = "segmentation"  # "segmentation" or "user_masks"
    background_bgr: np.ndarray | None = None  # (h, w, 3) uint8 background model at the working size
    frame_person_count: np.ndarray | None = None  # (N,) person tracks seen in each frame
    frame_camera_shift_px: np.ndarray | None = None  # (N,) corner displacement at checked frames, NaN elsewhere
    frame_flags: list = field(default_factory=list)  # per frame: tuple of "no_person", "camera_moved", ...
    n_person_tracks: int = 0
    timings_s: dict = field(default_factory=dict)
    history: list = field(default_factory=list)  # per person track: frames, median area, motion

    @property
    def ok(self):
        return self.status == "ok"

    def raise_for_status(self):
        """Raise SegmentationError unless the status is ok."""
        if not self.ok:
            raise SegmentationError(f"segmentation: {self.status}: {self.message}")
        return self


# ----------------------------------------------------------------------------------------------
# Public entry points


def segment_video(frames_bgr, params=SegmentationParams(), clean_plate_bgr=None, progress=None):
    """Segment the performer in every frame (see the module docstring) -> SegmentationResult.

    ``frames_bgr``: (N, H, W, 3) uint8. ``clean_plate_bgr``: optional (H, W, 3) uint8 image of the
    scene without people, from the same camera. ``progress(done, total)`` is called per frame.
    """
    frames = _check_frames(frames_bgr)
    h, w = frames.shape[1:3]
    size = _working_size(w, h, params)
    plate = None
    if clean_plate_bgr is not None:
        plate = np.asarray(clean_plate_bgr)
        if plate.shape != (h, w, 3) or plate.dtype != np.uint8:
            raise ParameterError(f"`clean_plate_bgr` must be uint8 ({h}, {w}, 3) like the frames, got "
                                 f"{plate.dtype} {plate.shape}.")
    t0 = time.perf_counter()
    small = np.stack([_resize(f, size) for f in frames])
    plate_small = None if plate is None else _resize(plate, size)
    return _segment_working(small, (w, h), params, plate_small, progress, {"resize_s": time.perf_counter() - t0})


def segment_video_file(path, params=SegmentationParams(), clean_plate_bgr=None, max_frames=None, progress=None):
    """:func:`segment_video` on a video file, read frame by frame and downscaled on the way (a long
    full-HD video never sits in memory at full size). Masks come back at the video's size."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "video file not found.")
    if max_frames is not None and int(max_frames) < 2:
        raise ParameterError(f"`max_frames` must be at least 2, got {max_frames}.")
    cap = cv2.VideoCapture(str(path))
    t0 = time.perf_counter()
    small, full = [], None
    try:
        if not cap.isOpened():
            raise InputFileError(path, "OpenCV cannot open it as a video.")
        while max_frames is None or len(small) < int(max_frames):
            ok, frame = cap.read()
            if not ok:
                break
            if full is None:
                full = (frame.shape[1], frame.shape[0])
                size = _working_size(*full, params)
            small.append(_resize(frame, size))
    finally:
        cap.release()
    if len(small) < 2:
        raise InputFileError(path, f"holds {len(small)} readable frame(s); segmentation needs at least 2.")
    plate_small = None
    if clean_plate_bgr is not None:
        plate = np.asarray(clean_plate_bgr)
        if plate.shape != (full[1], full[0], 3) or plate.dtype != np.uint8:
            raise ParameterError(f"`clean_plate_bgr` must be uint8 ({full[1]}, {full[0]}, 3) like {path.name}'s "
                                 f"frames, got {plate.dtype} {plate.shape}.")
        plate_small = _resize(plate, size)
    return _segment_working(np.stack(small), full, params, plate_small, progress,
                            {"read_resize_s": time.perf_counter() - t0})


def _segment_working(small, full_size, params, plate_small, progress, timings):
    """Steps 1-5 on frames already at the working size; masks scaled to ``full_size`` (W, H)."""
    n = len(small)
    size = (small.shape[2], small.shape[1])
    w, h = full_size
    cv2.setRNGSeed(int(params.seed))
    t0 = time.perf_counter()
    shifts = camera_motion_px(small, params, plate_small)
    timings["camera_check_s"] = time.perf_counter() - t0
    checked = ~np.isnan(shifts)
    moved = checked & (shifts > params.camera_max_shift_px)  # inf (alignment failed) counts as moved
    flags = [("camera_moved",) if m else () for m in moved]
    if checked.any() and moved.sum() > params.camera_max_moved_fraction * checked.sum():
        finite = shifts[np.isfinite(shifts)]
        worst = f"largest shift {finite.max():.1f} px" if len(finite) else "no shift measured"
        failed = int(np.isinf(shifts).sum())
        msg = (f"the camera moves: in {int(moved.sum())} of {int(checked.sum())} checked frames the background "
               f"does not stay within {params.camera_max_shift_px:g} px of the "
               f"{'clean plate' if plate_small is not None else 'first frame'} ({worst}; alignment failed in "
               f"{failed}); segmentation needs a stationary camera.")
        return SegmentationResult("moving_camera", msg, None, frame_camera_shift_px=shifts, frame_flags=flags,
                                  timings_s=timings)

    t0 = time.perf_counter()
    background = plate_small if plate_small is not None else background_model(small, params)
    timings["background_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    blobs, fg_max = [], 0.0
    for f in small:  # frame by frame: only the blobs are kept
        m = coarse_mask(f, background, params)
        fg_max = max(fg_max, float(m.mean()))
        blobs.append(frame_blobs(m, params))
    timings["coarse_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    tracks = link_tracks(blobs, params)
    persons = [tr for tr in tracks if is_person(tr, blobs, n, size, params)]
    timings["tracks_s"] = time.perf_counter() - t0
    history = [{"first_frame": tr[0][0], "n_frames": len(tr), "first_bbox_px": blobs[tr[0][0]][tr[0][1]]["bbox"],
                "median_area_px": float(np.median([blobs[f][b]["area"] for f, b in tr])),
                "motion": track_motion(tr, blobs)} for tr in persons]
    count = np.zeros(n, int)
    for tr in persons:
        for f, _ in tr:
            count[f] += 1
    masks = np.zeros((n, h, w), bool)
    if not persons:
        flags = [fl + ("no_person",) for fl in flags]
        return SegmentationResult("no_person", "no person found: nothing moves and persists against the "
                                  f"background in {n} frames (largest foreground share "
                                  f"{fg_max:.4f} of the image).", masks,
                                  background_bgr=background, frame_person_count=count,
                                  frame_camera_shift_px=shifts, frame_flags=flags, timings_s=timings)
    performer = max(persons, key=lambda tr: sum(blobs[f][b]["area"] for f, b in tr))
    t0 = time.perf_counter()
    in_track = dict(performer)
    for f in range(n):
        if f not in in_track:
            flags[f] = flags[f] + ("no_person",)
        else:
            m = blob_mask(blobs[f][in_track[f]], size)
            m = refine_mask(small[f], m, params, background)
            masks[f] = _resize(m.astype(np.uint8) * 255, (w, h)) > 127 if size != (w, h) else m
        if count[f] > 1:
            flags[f] = flags[f] + ("multiple_people",)
        if progress is not None:
            progress(f + 1, n)
    timings["refine_s"] = time.perf_counter() - t0
    together = int((count > 1).sum())
    if together:
        status = "multiple_people"
        msg = (f"{len(persons)} moving people found, together in {together} of {n} frames; the masks hold the "
               f"largest one (seen in {len(performer)} frames).")
    else:
        status = "ok"
        msg = f"performer found in {len(performer)} of {n} frames."
    return SegmentationResult(status, msg, masks, background_bgr=background, frame_person_count=count,
                              frame_camera_shift_px=shifts, frame_flags=flags, n_person_tracks=len(persons),
                              timings_s=timings, history=history)


def masks_from_files(path, n_frames=None, size_px=None):
    """User-supplied masks (an .npz or a folder of PNGs, ``video_io.read_masks``) as a SegmentationResult.

    ``n_frames`` / ``size_px`` (W, H): the video's, checked when given.
    """
    masks = read_masks(path)
    if size_px is not None and masks.shape[1:] != (int(size_px[1]), int(size_px[0])):
        raise ParameterError(f"{path}: masks are {masks.shape[2]}x{masks.shape[1]} px, the video "
                             f"{size_px[0]}x{size_px[1]} px.")
    if n_frames is not None and len(masks) != int(n_frames):
        raise ParameterError(f"{path}: {len(masks)} masks for {n_frames} video frames.")
    empty = ~masks.reshape(len(masks), -1).any(axis=1)
    flags = [("no_person",) if e else () for e in empty]
    status = "no_person" if empty.all() else "ok"
    return SegmentationResult(status, f"{len(masks)} user masks read from {path}"
                              + (" (all empty)." if status == "no_person" else "."), masks, source="user_masks",
                              frame_person_count=(~empty).astype(int), frame_flags=flags)


# ----------------------------------------------------------------------------------------------
# Steps (public for tests and benchmarks)


def background_model(frames_bgr, params=SegmentationParams()):
    """(H, W, 3) uint8 background of evenly sampled frames.

    "median": the temporal median. "mog2": OpenCV MOG2's background image.
    """
    frames = np.asarray(frames_bgr)
    idx = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), params.background_max_frames)).round()
                    .astype(int))
    if params.background_method == "median":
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
            out = _largest_components(out, mask)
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


def overlay(frame_bgr, mask, color_bgr=(0, 220, 0), alpha=0.45):
    """``frame_bgr`` with ``mask`` tinted in ``color_bgr`` and its outline drawn (for looking at results)."""
    img = np.array(frame_bgr, np.uint8, copy=True)
    m = np.asarray(mask, bool)
    tint = np.array(color_bgr, np.float32)
    img[m] = np.clip((1 - alpha) * img[m] + alpha * tint, 0, 255).astype(np.uint8)
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, color_bgr, max(1, img.shape[0] // 400))
    return img


# ----------------------------------------------------------------------------------------------
# Helpers


def _check_frames(frames_bgr):
    frames = np.asarray(frames_bgr)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ParameterError(f"`frames_bgr` must be uint8 (N, H, W, 3), got {frames.dtype} {frames.shape}.")
    if len(frames) < 2:
        raise ParameterError(f"`frames_bgr` needs at least 2 frames to tell what moves, got {len(frames)}.")
    return frames


def _working_size(w, h, params):
    """(W, H) the frames are processed at: downscaled to ``working_height_px`` when taller."""
    scale = min(1.0, params.working_height_px / h)
    return max(1, int(round(w * scale))), max(1, int(round(h * scale)))


def _resize(img, size):
    if (img.shape[1], img.shape[0]) == tuple(size):
        return img
    interp = cv2.INTER_AREA if size[0] < img.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(img, tuple(size), interpolation=interp)


def _hysteresis(weak, strong):
    """Weak pixels in 8-connected regions that hold a strong pixel."""
    n, labels = cv2.connectedComponents((weak | strong).astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[np.unique(labels[strong])] = True
    keep[0] = False
    return keep[labels]


def _largest_components(mask, seed):
    """Components of ``mask`` that overlap ``seed`` (GrabCut can grab unconnected background patches)."""
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    keep = np.zeros(n, bool)
    keep[np.unique(labels[seed & mask])] = True
    keep[0] = False
    return keep[labels]
