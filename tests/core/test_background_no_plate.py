"""Segmentation without a clean plate (``segmentation.background``), the person prior's second pass and the masks'
quality per frame (``segmentation.quality``), on clips composited over a real plate (the median of a real lab video,
Pose2Sim cam01) with a drawn performer whose truth mask is known."""

import cv2
import numpy as np
import pytest

from conftest import SHARED_DATA
from sportreg.core.errors import ParameterError
from sportreg.core.io.video import read_video
from sportreg.core.segmentation import SegmentationParams, segment_video
from sportreg.core.segmentation.params import MaskQualityParams
from sportreg.core.segmentation.quality import mask_quality

H, W = 120, 160
N, HOLD = 40, 24  # frames; the performer holds the address in the first HOLD (60%: the median holds him)


@pytest.fixture(scope="module")
def plate():
    frames, _ = read_video(SHARED_DATA / "pose2sim_single" / "cam01.mp4", max_frames=30)
    med = np.median(frames, axis=0).astype(np.uint8)
    h, w = med.shape[:2]
    crop = int(round(w * H / W))
    med = med[(h - crop) // 2:(h - crop) // 2 + crop]
    return cv2.resize(med, (W, H), interpolation=cv2.INTER_AREA)


def _person(img, x, arm_deg, colours=((40, 40, 190), (120, 60, 30), (150, 170, 215))):
    """Draw a standing person (shirt, trousers, head, a swinging arm) with feet at row 110, centred at column x;
    returns the (H, W) bool mask drawn."""
    shirt, trousers, skin = colours
    m = np.zeros(img.shape[:2], np.uint8)
    layers = []
    for colour, draw in ((trousers, lambda a, c: cv2.fillPoly(a, [np.array([[x - 9, 70], [x + 9, 70], [x + 11, 110],
                                                                              [x + 3, 110], [x, 80], [x - 3, 110],
                                                                              [x - 11, 110]])], c)),
                         (shirt, lambda a, c: cv2.rectangle(a, (x - 10, 38), (x + 10, 72), c, -1)),
                         (skin, lambda a, c: cv2.circle(a, (x, 30), 7, c, -1)),
                         (shirt, lambda a, c: cv2.line(a, (x, 42), (int(x + 26 * np.sin(np.radians(arm_deg))),
                                                                    int(42 + 26 * np.cos(np.radians(arm_deg)))), c, 5))):
        layers.append((colour, draw))
    for colour, draw in layers:
        draw(img, colour)
        draw(m, 1)
    return m > 0


def _clip(plate, walker=False, seed=0):
    """The performer holds still (HOLD frames), then swings an arm and steps 4 px per frame to the side; optionally
    a second person crosses the far side of the image. -> frames, performer truth, walker truth."""
    rng = np.random.default_rng(seed)
    frames, truth, other = [], [], []
    for t in range(N):
        f = plate.copy()
        move = max(0, t - HOLD)
        truth.append(_person(f, 50 + 4 * move, 10 + 8 * move))
        o = np.zeros((H, W), bool)
        if walker and 4 <= t < 22:  # gone before the performer steps towards its side
            o = _person(f, 150 - 3 * (t - 4), 0, ((60, 160, 60), (40, 40, 40), (150, 170, 215)))
            truth[-1] &= ~o
        other.append(o)
        noisy = f.astype(np.float32) + 2.0 * rng.standard_normal(f.shape)
        frames.append(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
    return np.stack(frames), np.stack(truth), np.stack(other)


def _iou(a, b):
    return (a & b).reshape(len(a), -1).sum(1) / np.maximum((a | b).reshape(len(a), -1).sum(1), 1)


def test_a_performer_who_holds_still_is_found_without_a_plate(plate):
    frames, truth, _ = _clip(plate)
    median = segment_video(frames, SegmentationParams(background_method="median"))
    res = segment_video(frames)
    iou_median, iou = _iou(median.masks, truth), _iou(res.masks, truth)
    # The median holds the address pose (60% of the frames): its ghost and holes; measured 0.41 here.
    assert np.median(iou_median) < 0.7
    assert res.ok and np.median(iou) >= 0.9 and iou.min() >= 0.8, np.round(iou, 2)
    assert res.timings_s["background_ghost_fraction"] > 0.01  # the held pose's pixels were switched


def test_the_person_prior_fills_parts_never_uncovered(plate):
    """The legs never move (only the arm does): no frame shows the floor behind them, the prior's pass finds them."""
    frames, truth = [], []
    for t in range(N):
        f = plate.copy()
        truth.append(_person(f, 60, 10 + 4 * t))
        frames.append(f)
    frames, truth = np.stack(frames), np.stack(truth)
    first = segment_video(frames)
    prior = np.array([cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0 for m in truth])
    second = segment_video(frames, person_prior=prior, camera_motion=first.camera_motion)
    legs = truth.copy()
    legs[:, :72] = False  # the trousers: never uncovered

    def found(masks):
        return (masks & legs).sum() / legs.sum()
    assert found(first.masks) < 0.3 and np.median(_iou(first.masks, truth)) < 0.6  # the body stays in the background
    assert found(second.masks) > 0.9, found(second.masks)
    # Measured 0.81: the head's colour is the plate's blurred skin there (colour like the background: missed).
    assert np.median(_iou(second.masks, truth)) >= 0.75, np.round(_iou(second.masks, truth), 2)


def test_the_prior_pass_removes_a_held_poses_ghost(plate):
    """The address held for 60% of the clip, then a step aside: the median holds the address, and the first pass
    marks its ghost. A prior 3 px off the body (the registered body is the expert's, never exactly the performer's)
    still tells the frames that show the floor there: the second pass's background has no ghost."""
    frames, truth, _ = _clip(plate)
    first = segment_video(frames)
    second = segment_video(frames, person_prior=np.roll(truth, 3, axis=2), camera_motion=first.camera_motion)
    iou = _iou(second.masks, truth)
    # Measured 0.954 and 0.949; the prior's pixels only excluded after the difference to the median (which
    # excluded the frames showing the floor behind the ghost): median 0.92, 0.83 in frames 28-30.
    assert np.median(iou) >= 0.94 and iou.min() >= 0.93, np.round(iou, 2)


def test_a_second_person_walking_by_is_flagged_and_dropped_by_the_prior(plate):
    frames, truth, walker = _clip(plate, walker=True)
    res = segment_video(frames)
    assert res.status == "multiple_people"
    together = {f for f in range(N) if "multiple_people" in res.frame_flags[f]}
    crossing = set(np.nonzero(walker.any(axis=(1, 2)))[0])
    # Measured: flagged in all 18 frames it crosses, and in 10 after it left (its ghost on the textured desk, where
    # the inpainted surround cannot tell its colours from the desk's, links to the performer's arm).
    assert len(together & crossing) >= 16 and len(together - crossing) <= 10, sorted(together)
    merged = res.masks | walker  # a mask that took the walker in: its far parts are flagged
    q = mask_quality(merged, truth)
    assert crossing <= set(q.flagged_frames)
    assert sum("far_parts" in q.reasons[f] for f in crossing) >= 0.8 * len(crossing)  # near the performer: overlap
    others = sorted(set(q.flagged_frames) - crossing)
    # Measured 0.83-0.85 in frames 31-39, far parts: the held address's dark trousers over the plate's dark blur,
    # carried as a held part after the step aside (``held_parts``: its colour does not change there).
    assert all(q.render_iou[f] < 0.86 for f in others), [(f, round(q.render_iou[f], 2), q.reasons[f]) for f in others]
    second = segment_video(frames, person_prior=truth, camera_motion=res.camera_motion)
    assert not (second.masks & walker).any(axis=(1, 2)).any()


def test_the_quality_flag_marks_corrupted_masks(plate):
    _, truth, _ = _clip(plate)
    renders = np.array([cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0 for m in truth])
    masks = truth.copy()
    masks[5] |= np.roll(truth[5], 30, axis=1)  # the ghost of a pose beside it
    masks[12, 75:] = False  # the legs lost in the background
    masks[20] = np.roll(truth[20], 14, axis=1)  # a mask off the body
    masks[33] |= truth[0]  # the address pose's ghost after the performer stepped away
    q = mask_quality(masks, renders)
    assert q.flagged_frames == [5, 12, 20, 33], (q.flagged_frames, np.round(q.render_iou, 2))
    assert "missing_parts" in q.reasons[12] and "far_parts" in q.reasons[33]
    report = q.to_report()
    assert report["flagged_frames"] == [5, 12, 20, 33] and len(report["render_iou"]) == N
    valid = np.ones(N, bool)
    valid[5] = False  # a frame not judged is never flagged
    assert 5 not in mask_quality(masks, renders, valid).flagged_frames


def test_bad_parameters_are_refused_naming_them(plate):
    for kw, name in ((dict(background_iterations=-1), "background_iterations"),
                     (dict(background_min_support=1.5), "background_min_support"),
                     (dict(background_switch_margin_u8=-1.0), "background_switch_margin_u8"),
                     (dict(prior_dilate_px=-2), "prior_dilate_px"),
                     (dict(background_method="plate"), "background_method")):
        with pytest.raises(ParameterError, match=name):
            SegmentationParams(**kw)
    with pytest.raises(ParameterError, match="max_far_fraction"):
        MaskQualityParams(max_far_fraction=2.0)
    frames, truth, _ = _clip(plate)
    with pytest.raises(ParameterError, match="person_prior"):
        segment_video(frames, person_prior=truth[:, :10])
    with pytest.raises(ParameterError, match="renders"):
        mask_quality(truth, truth[:3])


def test_a_plate_shot_apart_is_brought_to_the_video(plate):
    """Frames through a real lossy codec (OpenCV's JPEG at quality 75: the background 16-18 levels off the plate at
    its 90th percentile, the benchmarks' mp4 clips 10), the plate given as shot apart (4 % brighter): as given, its
    mismatch makes a halo and a second "person"; brought to the video, neither (measured 0.80 -> 0.855)."""
    frames, truth, _ = _clip(plate)
    video = np.array([cv2.imdecode(cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 75])[1], cv2.IMREAD_COLOR)
                      for f in frames])
    apart = np.clip(plate.astype(np.float32) * 1.04, 0, 255).astype(np.uint8)
    as_given = segment_video(video, SegmentationParams(plate_refine_iterations=0), clean_plate_bgr=apart)
    refined = segment_video(video, clean_plate_bgr=apart)
    iou_given, iou = np.median(_iou(as_given.masks, truth)), np.median(_iou(refined.masks, truth))
    assert iou >= 0.84 and iou > iou_given + 0.03, (iou, iou_given)
    assert as_given.status == "multiple_people" and refined.status == "ok", refined.message
    with pytest.raises(ParameterError, match="plate_refine_iterations"):
        SegmentationParams(plate_refine_iterations=-1)


def test_legs_that_never_move_again_are_carried_from_the_frames_that_found_them(plate):
    """The performer walks in (12 frames, 3 px each), then plants his legs for the rest of the clip while the arm
    swings: the median holds the legs (70% of the frames), no frame after the walk shows the floor behind them."""
    walk = 12
    frames, truth = [], []
    for t in range(N):
        f = plate.copy()
        truth.append(_person(f, 30 + 3 * min(t, walk), 10 + 6 * t))
        frames.append(f)
    frames, truth = np.stack(frames), np.stack(truth)
    legs = truth.copy()
    legs[:, :72] = False  # the trousers

    def leg_iou(masks):
        m = masks.copy()
        m[:, :72] = False
        return _iou(m, legs)[walk:]  # the held frames
    off = segment_video(frames, SegmentationParams(held_max_change_u8=0.0)).masks
    on = segment_video(frames).masks
    # Measured: leg IoU median 0.64 without carrying, 0.84 with it (whole body 0.64 -> 0.80 over the held frames).
    assert np.median(leg_iou(off)) < 0.7, np.round(leg_iou(off), 2)
    assert np.median(leg_iou(on)) >= max(0.8, np.median(leg_iou(off)) + 0.15), np.round(leg_iou(on), 2)
    assert np.median(_iou(on, truth)[walk:]) >= 0.75, np.round(_iou(on, truth), 2)
    assert _iou(on, truth)[0] >= 0.9  # nothing carried back into the walk
    with pytest.raises(ParameterError, match="held_max_change_u8"):
        SegmentationParams(held_max_change_u8=-1.0)
