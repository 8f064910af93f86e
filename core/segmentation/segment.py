"""The performer's body region S' in every frame of a video from a still camera, or a moving one compensated.

Steps, per video (``segment_video``):

1. Camera check: sparse features of a reference image (the clean plate, else the first frame)
   are tracked (pyramidal Lucas-Kanade) into sampled frames and a similarity transform is fitted
   (RANSAC). A frame whose transform moves the image corners by more than
   ``camera_max_shift_px``, or whose alignment fails (too few inliers), has a moved camera; too
   many such frames mean a moving camera: it is compensated (``stabilize``: each frame's homography
   to the first frame, the frames and the clean plate warped to it, steps 2-5 run there and the masks
   are in the first frame's pixels) unless the motion cannot be (a cut, a tracking shot, the background
   leaving the view: status ``moving_camera`` naming the frames, no masks) or ``compensate_camera`` is off.
   A reference image whose features cluster in a small part of it (a plain backdrop: they sit
   on the performer) cannot show camera motion; the check is skipped then.
2. Background: the user's clean plate, brought to the video's own pixels where the person leaves them uncovered
   (``plate.refined_plate``: a plate shot apart differs by exposure and compression), else each pixel's background
   from the frames that leave it uncovered (``background.uncovered_background``: held poses found by their fit to
   the surrounding background, the person excluded over iterations; with a ``person_prior``, the second pass, its
   pixels excluded too and those never uncovered inpainted), or the per-pixel temporal median of sampled frames,
   or OpenCV's MOG2 background image (``background_method``). Each frame's overall gain against it is compensated
   (phones change exposure).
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
5. Refinement of the performer's blob (with a ``person_prior``: only its components near the prior): pixels near its edge re-decided by their alpha between the
   local foreground colour and the background (edge pixels mix the two), optionally GrabCut seeded
   from the blob (sure foreground inside, probable near the edge, background outside a band; off
   by default: it lowered the benchmark IoU, see scripts/bench_segmentation.py), small holes filled. Without a
   clean plate, parts the performer holds still are carried on from the frames whose masks found them
   (``held_parts.carry_held_parts``: unchanged colour, joined to the next frame's mask).

Limits: a background estimated from the video holds where the performer uncovers the scene in some of the sampled
frames; parts he never moves (a golfer's feet) stay in it unless an earlier frame's mask found them or the second
pass's prior covers them, and a held pose
over a textured background may not be told from it (the mask keeps a "ghost" where he was). A clean plate is best;
``quality.mask_quality`` flags the frames whose masks the registered body does not explain.
Two people who touch in every frame form one blob (one person is reported).

Frames are (row, col) BGR uint8 as OpenCV reads them; masks are (N, H, W) bool at the frames'
size. Work is done at ``working_height_px`` and the masks scaled back. Pixel sizes in the
parameters are at the working size.
"""

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputFileError, ParameterError, SportregError
from ..status import SegmentationStatus
from .camera_motion import camera_motion_px
from .background import uncovered_background
from .held_parts import carry_held_parts
from .plate import refined_plate
from .stabilize import CameraMotion, compensate, median_seen, warp_video
from .masks import background_model, coarse_mask, refine_mask
from .params import SegmentationParams
from .tracks import blob_mask, disk, frame_blobs, is_person, link_tracks, track_motion
from ..io.video import VideoReader, read_masks

log = logging.getLogger(__name__)

class SegmentationError(SportregError):
    """Segmentation could not give the performer's body region (moving camera, no person, ...)."""



@dataclass(kw_only=True)
class SegmentationResult:
    status: SegmentationStatus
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
    camera_motion: CameraMotion | None = None  # a moving camera's motion (working size); the masks are in its
    # reference frame's pixels when it is ok

    def __post_init__(self):
        self.status = SegmentationStatus(self.status)  # also checks it

    @property
    def ok(self):
        return self.status == SegmentationStatus.OK

    @property
    def frames_flagged(self):
        """{flag: [frames]} of ``frame_flags``."""
        out = {}
        for f, flags in enumerate(self.frame_flags):
            for fl in flags:
                out.setdefault(fl, []).append(f)
        return out

    def raise_for_status(self):
        """Raise SegmentationError unless the status is ok."""
        if not self.ok:
            raise SegmentationError(f"segmentation: {self.status}: {self.message}")
        return self


# ----------------------------------------------------------------------------------------------
# Public entry points


def segment_video(frames_bgr, params=SegmentationParams(), clean_plate_bgr=None, progress=None, person_prior=None,
                  camera_motion=None):
    """Segment the performer in every frame (see the module docstring) -> SegmentationResult.

    ``frames_bgr``: (N, H, W, 3) uint8. ``clean_plate_bgr``: optional (H, W, 3) uint8 image of the
    scene without people, from the same camera. ``progress(done, total)`` is called per frame.
    A second pass (``segment_with_prior``) gives ``person_prior`` (N, H, W) bool, where the registered body is, in
    the masks' pixels, and the first pass's ``camera_motion`` (its frames are warped, not tracked again).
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
    prior = None
    if person_prior is not None:
        prior = np.asarray(person_prior, bool)
        if prior.shape != frames.shape[:3]:
            raise ParameterError(f"`person_prior` must be (N, H, W) = {frames.shape[:3]} like the frames, got "
                                 f"{prior.shape}.")
        prior = np.stack([_resize(m.astype(np.uint8), size) > 0 for m in prior])
    if camera_motion is not None and plate is not None:
        raise ParameterError("`camera_motion` (a second pass) is for runs without a `clean_plate_bgr`.")
    t0 = time.perf_counter()
    small = np.stack([_resize(f, size) for f in frames])
    plate_small = None if plate is None else _resize(plate, size)
    return _segment_working(small, (w, h), params, plate_small, progress, {"resize_s": time.perf_counter() - t0},
                            prior, camera_motion)


def segment_video_file(path, params=SegmentationParams(), clean_plate_bgr=None, max_frames=None, progress=None):
    """:func:`segment_video` on a video file, read frame by frame and downscaled on the way (a long
    full-HD video never sits in memory at full size). Masks come back at the video's size."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "video file not found.")
    if max_frames is not None and int(max_frames) < 2:
        raise ParameterError(f"`max_frames` must be at least 2, got {max_frames}.")
    t0 = time.perf_counter()
    small, full = [], None
    with VideoReader(path) as reader:
        for frame in reader.frames(None if max_frames is None else int(max_frames)):
            if full is None:
                full = (frame.shape[1], frame.shape[0])
                size = _working_size(*full, params)
            small.append(_resize(frame, size))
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


def _segment_working(small, full_size, params, plate_small, progress, timings, prior=None, known_motion=None):
    """Steps 1-5 on frames already at the working size; masks scaled to ``full_size`` (W, H)."""
    n = len(small)
    size = (small.shape[2], small.shape[1])
    w, h = full_size
    cv2.setRNGSeed(int(params.seed))
    t0 = time.perf_counter()
    shifts = camera_motion_px(small, params, plate_small) if known_motion is None else np.full(n, np.nan)
    timings["camera_check_s"] = time.perf_counter() - t0
    checked = ~np.isnan(shifts)
    moved = checked & (shifts > params.camera_max_shift_px)  # inf (alignment failed) counts as moved
    flags = [("camera_moved",) if m else () for m in moved]
    motion = seen = None
    camera_moves = checked.any() and moved.sum() > params.camera_max_moved_fraction * checked.sum()
    if known_motion is not None and known_motion.ok:  # a second pass: the first pass's motion
        motion = known_motion
        small, seen = warp_video(small, motion)
        seen = np.array([cv2.erode(s.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 for s in seen])
        flags = [("camera_compensated",) if f == "ok" else () for f in motion.flags]
    elif camera_moves and params.compensate_camera:
        t0 = time.perf_counter()
        motion, small, seen, plate_small = compensate(small, params, plate_small)
        timings["camera_motion_s"] = time.perf_counter() - t0
        if not motion.ok:
            return SegmentationResult(status=SegmentationStatus.MOVING_CAMERA, message=motion.message, masks=None,
                                      frame_camera_shift_px=shifts, frame_flags=[(f,) if f in ("lost", "out_of_view")
                                                                                 else () for f in motion.flags],
                                      timings_s=timings, camera_motion=motion)
        seen = np.array([cv2.erode(s.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 for s in seen])
        flags = [("camera_compensated",) if f == "ok" else () for f in motion.flags]
    elif camera_moves:
        finite = shifts[np.isfinite(shifts)]
        worst = f"largest shift {finite.max():.1f} px" if len(finite) else "no shift measured"
        failed = int(np.isinf(shifts).sum())
        msg = (f"the camera moves: in {int(moved.sum())} of {int(checked.sum())} checked frames the background "
               f"does not stay within {params.camera_max_shift_px:g} px of the "
               f"{'clean plate' if plate_small is not None else 'first frame'} ({worst}; alignment failed in "
               f"{failed}); segmentation needs a stationary camera.")
        return SegmentationResult(status=SegmentationStatus.MOVING_CAMERA, message=msg, masks=None,
                                  frame_camera_shift_px=shifts, frame_flags=flags, timings_s=timings)

    t0 = time.perf_counter()
    unknown = switched = None
    if plate_small is not None:
        background = refined_plate(small, plate_small, params, seen)
    elif params.background_method == "uncovered":
        estimate = uncovered_background(small, params, seen, prior)
        background, unknown, switched = estimate.background_bgr, estimate.unknown, estimate.switched
        timings["background_history"] = estimate.history
        timings["background_ghost_fraction"] = float(estimate.switched.mean())
    else:
        background = background_model(small, params) if seen is None else median_seen(small, seen,
                                                                                        params.background_max_frames)
    timings["background_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    blobs, fg_max = [], 0.0
    inside = prior is not None and params.close_inside_prior and params.close_radius_px > 0
    unclosed = replace(params, close_radius_px=0)
    for i, f in enumerate(small):  # frame by frame: only the blobs are kept
        if inside:
            m = coarse_mask(f, background, unclosed)
            closed = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_CLOSE, disk(params.close_radius_px)) > 0
            m = m | (closed & prior[i])
        else:
            m = coarse_mask(f, background, params)
        if seen is not None:
            m &= seen[i]  # outside what the frame saw is no foreground
        if unknown is not None and prior is not None:
            m &= ~unknown | prior[i]  # a never uncovered pixel's background is a guess: the prior decides there
        fg_max = max(fg_max, float(m.mean()))
        blobs.append(frame_blobs(m, params))
    timings["coarse_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    left_out = []
    tracks = link_tracks(blobs, params, left_out)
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
        return SegmentationResult(status=SegmentationStatus.NO_PERSON,
                                  message="no person found: nothing moves and persists against the "
                                  f"background in {n} frames (largest foreground share "
                                  f"{fg_max:.4f} of the image).", masks=masks,
                                  background_bgr=background, frame_person_count=count,
                                  frame_camera_shift_px=shifts, frame_flags=flags, timings_s=timings,
                                  camera_motion=motion)
    performer = max(persons, key=lambda tr: sum(blobs[f][b]["area"] for f, b in tr))
    # A body-sized piece of the performer's track left out (a second person who crossed the performer in the image
    # and walks on) is another person in that frame.
    apart = left_out[next(i for i, tr in enumerate(tracks) if tr is performer)]
    for f, b in performer:
        if any(_body_sized(blobs[f][j], blobs[f][b], params) for j in apart.get(f, ())):
            count[f] += 1
    t0 = time.perf_counter()
    in_track = dict(performer)
    small_masks = np.zeros((n,) + small.shape[1:3], bool)
    for f in range(n):
        if f not in in_track:
            flags[f] = flags[f] + ("no_person",)
        else:
            m = blob_mask(blobs[f][in_track[f]], size)
            m = refine_mask(small[f], m, params, background)
            if prior is not None:
                m = near_prior(m, prior[f], params.prior_max_gap_px, params.prior_min_inside_share,
                               params.prior_max_outside_fraction)
            small_masks[f] = m
        if count[f] > 1:
            flags[f] = flags[f] + ("multiple_people",)
        if progress is not None:
            progress(f + 1, n)
    if unknown is not None:  # no clean plate: the parts never uncovered carried from the frames that found them
        small_masks = carry_held_parts(small, small_masks, params.held_max_change_u8, seen,
                                       (background, switched, params.weak_diff_u8))
    for f in range(n):
        masks[f] = _resize(small_masks[f].astype(np.uint8) * 255, (w, h)) > 127 if size != (w, h) else small_masks[f]
    timings["refine_s"] = time.perf_counter() - t0
    together = int((count > 1).sum())
    if together:
        status = SegmentationStatus.MULTIPLE_PEOPLE
        msg = (f"{max(len(persons), 2)} moving people found, together in {together} of {n} frames; the masks hold "
               f"the largest one (seen in {len(performer)} frames).")
    else:
        status = SegmentationStatus.OK
        msg = f"performer found in {len(performer)} of {n} frames."
    if motion is not None:
        msg += " " + motion.message
    return SegmentationResult(status=status, message=msg, masks=masks, background_bgr=background,
                              frame_person_count=count, frame_camera_shift_px=shifts, frame_flags=flags,
                              n_person_tracks=len(persons), timings_s=timings, history=history,
                              camera_motion=motion)


def _body_sized(piece, body, params):
    """Whether ``piece`` is as tall and as large as another person beside ``body`` would be (not a patch of floor)."""
    piece_h, body_h = piece["bbox"][3] - piece["bbox"][1], body["bbox"][3] - body["bbox"][1]
    return (piece["area"] >= params.other_person_min_area_share * body["area"]
            and piece_h >= params.other_person_min_height_share * body_h)


def near_prior(mask, prior, max_gap_px, min_inside_share=0.0, max_outside_fraction=1.0):
    """``mask`` without what the prior says is not the performer (a second person walking by); all of it when the
    prior is empty. ``near``: the prior grown by ``max_gap_px``. A component of ``mask`` is kept when at least
    ``min_inside_share`` of it (and at least one pixel) lies in ``near``; of a kept component, a part outside
    ``near`` larger than ``max_outside_fraction`` of the prior's area is cut off (another body touching the
    performer's; a limb the registered body misplaces is far smaller)."""
    if not prior.any():
        return mask
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    # A distance transform, not a dilation: its cost does not grow with the reach (a 1080p prior fit's is ~100 px).
    near = cv2.distanceTransform((~prior).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= max_gap_px
    inside = np.bincount(labels[near & mask], minlength=n)
    total = np.bincount(labels.ravel(), minlength=n)
    keep = (inside > 0) & (inside >= min_inside_share * total)
    keep[0] = False
    out = keep[labels]
    if max_outside_fraction < 1.0:
        m, parts, stats, _ = cv2.connectedComponentsWithStats((out & ~near).astype(np.uint8), connectivity=8)
        big = np.zeros(m, bool)
        big[1:] = stats[1:, cv2.CC_STAT_AREA] > max_outside_fraction * np.count_nonzero(prior)
        out &= ~big[parts]
    return out


def performer_parts(masks, renders, params):
    """The masks a person prior is fitted to: each frame's mask ((N, H, W) bool) without what lies apart from
    ``renders`` (stage 2's matched reference, the expert's posture unfitted), ``near_prior`` at a reach of
    ``params.prior_fit_reach_fraction`` of the render's height. A second person left in the masks pulls the fitted
    body towards them (an arm and the trunk drawn across the gap), and the prior then keeps them."""
    out = np.array(masks, dtype=bool, copy=True)
    for f, (m, r) in enumerate(zip(out, renders)):
        rows = np.nonzero(r.any(axis=1))[0]
        if len(rows):
            reach = max(1, int(round(params.prior_fit_reach_fraction * (rows[-1] - rows[0] + 1))))
            out[f] = near_prior(m, r, reach, params.prior_min_inside_share, params.prior_max_outside_fraction)
    return out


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
    status = SegmentationStatus.NO_PERSON if empty.all() else SegmentationStatus.OK
    message = f"{len(masks)} user masks read from {path}" + (" (all empty)." if empty.all() else ".")
    return SegmentationResult(status=status, message=message, masks=masks, source="user_masks",
                              frame_person_count=(~empty).astype(int), frame_flags=flags)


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
