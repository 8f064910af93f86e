"""Camera motion compensated (``segmentation.stabilize``): a real Pose2Sim plate filmed through a simulated handheld
phone (pan, shake, roll, zoom 1.08-1.3x) with a moving "person", estimated against the known motion."""

import cv2
import numpy as np
import pytest

from conftest import SHARED_DATA
from sportreg.core.io.video import read_video
from sportreg.core.segmentation import SegmentationParams, estimate_camera_motion, segment_video, warp_video
from sportreg.core.segmentation.stabilize import decompose, frame_ranges, scaled_homography
from sportreg.core.segmentation.tracks import mask_iou
from sportreg.core.synthetic.handheld import HandheldParams, corner_error_px, film, handheld_views, true_motion

SIZE = (270, 480)  # (W, H): the working size of a 1080x1920 portrait clip


@pytest.fixture(scope="module")
def plates():
    """Median images (the people mostly drop out) of two real lab videos, at SIZE."""
    out = []
    for cam in ("cam02", "cam04"):
        frames, _ = read_video(SHARED_DATA / "pose2sim_single" / f"{cam}.mp4", max_frames=100)
        out.append(cv2.resize(np.median(frames[::4], axis=0).astype(np.uint8), SIZE, interpolation=cv2.INTER_AREA))
    return out


def _clip(scene, n=24, params=HandheldParams(), rng=0):
    """Frames of a moving textured ellipse over ``scene`` filmed handheld; the views, and the true masks (frame px)."""
    views = handheld_views(n, SIZE, params, rng)
    frames, masks = [], []
    tex = np.random.default_rng(1).integers(20, 90, (SIZE[1], SIZE[0], 3)).astype(np.uint8)
    for i, v in enumerate(views):
        person = np.zeros(SIZE[::-1], np.uint8)
        cv2.ellipse(person, (45 + 6 * i, 260 - i), (22, 85), 8 * np.sin(i / 3), 0, 360, 1, -1)
        img = scene.copy()
        img[person > 0] = (tex[person > 0] + np.array([30, 40, 150])).clip(0, 255)
        frames.append(film(img, v))
        masks.append(film(person, v, nearest=True) > 0)
    return np.array(frames), views, np.array(masks)


def test_handheld_motion_is_estimated_within_a_pixel(plates):
    frames, views, _ = _clip(plates[0])
    motion = estimate_camera_motion(frames)
    assert motion.ok, motion.message
    truth = true_motion(views)
    err = corner_error_px(motion.homographies, truth, SIZE)
    assert err.max() < 1.0, err
    # The reported figures are the true motion's (a zoom of 1.3 / 1.08 at the end, the roll, the drift).
    tx, rot, scale = zip(*[decompose(h, SIZE) for h in truth])
    assert np.abs(motion.scale - np.array(scale)).max() < 0.005 and max(scale) > 1.15
    assert np.abs(motion.rotation_deg - np.array(rot)).max() < 0.1 and np.abs(rot).max() > 1.0
    assert np.abs(motion.translation_px - np.array(tx)).max() < 1.0
    assert motion.flags[0] == "reference" and set(motion.flags[1:]) == {"ok"}
    report = motion.to_report()
    assert report["compensated"] and len(report["frames"]) == len(frames)


def test_homographies_scale_to_the_full_size(plates):
    """Estimated at the working size, applied at twice that (the pipeline warps the full-size video)."""
    frames, views, _ = _clip(plates[0], n=8)
    motion = estimate_camera_motion(frames)
    full = (SIZE[0] * 2, SIZE[1] * 2)
    big_views = [scaled_homography(v, SIZE, full) for v in views]
    err = corner_error_px([scaled_homography(h, SIZE, full) for h in motion.homographies],
                          true_motion(big_views), full)
    assert err.max() < 2.0
    warped, seen = warp_video(np.array([cv2.resize(f, full) for f in frames]), motion)
    assert warped.shape == (8, full[1], full[0], 3) and seen[0].all() and not seen[-1].all()


def test_segmentation_runs_in_the_reference_frame(plates):
    """A moving camera no longer fails: masks in frame 0's pixels match the true ones brought there, with the
    clean plate (filmed from elsewhere: aligned too) and without it."""
    frames, views, masks = _clip(plates[0], n=30)
    truth = true_motion(views)
    ref_masks = np.array([cv2.warpPerspective(m.astype(np.uint8), h, SIZE,
                                              flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
                          for m, h in zip(masks, truth)])
    plate_view = film(plates[0], handheld_views(2, SIZE, HandheldParams(zoom_start=1.15), rng=5)[0])
    for plate in (plate_view, None):
        res = segment_video(frames, clean_plate_bgr=plate)
        assert res.status == "ok", res.message
        assert res.camera_motion is not None and res.camera_motion.ok and "compensated" in res.message
        iou = np.median([mask_iou(a, b) for a, b in zip(res.masks, ref_masks)])
        assert iou > (0.9 if plate is not None else 0.8), iou
    still = segment_video(frames, SegmentationParams(compensate_camera=False))
    assert still.status == "moving_camera" and still.masks is None


def test_a_cut_is_refused_naming_its_frames(plates):
    frames, _, _ = _clip(plates[0], n=20)
    other, _, _ = _clip(plates[1], n=20, rng=3)
    cut = np.concatenate([frames[:12], other[12:]])
    motion = estimate_camera_motion(cut)
    assert not motion.ok and motion.flags[12:] == ["lost"] * 8 and "ok" in motion.flags[1:12]
    res = segment_video(cut)
    assert res.status == "moving_camera" and res.masks is None
    assert "frames 12-19" in res.message and "a cut" in res.message, res.message


def test_background_leaving_the_frame_is_refused(plates):
    """A tracking shot: the view pans by most of its width."""
    big = cv2.resize(plates[0], (SIZE[0] * 3, SIZE[1]))
    frames = np.array([big[:, 12 * i:12 * i + SIZE[0]] for i in range(30)])
    motion = estimate_camera_motion(frames)
    bad = [f for f in motion.flags if f not in ("reference", "ok")]
    assert not motion.ok and bad[0] == "out_of_view" and motion.flags[3] == "ok", motion.flags
    # Past the overlap limit the view first keeps too little of the reference, then none of it.
    assert "leaves the frame" in motion.message and f"-{len(frames) - 1}" in motion.message


def test_frame_ranges():
    assert frame_ranges([3, 4, 5, 9, 11, 12]) == "3-5, 9, 11-12"
    assert frame_ranges([7]) == "7"
