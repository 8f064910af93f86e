"""Segmentation on hand-made scenes with known truth (real OpenCV, a real mp4 where it matters)."""

import cv2
import numpy as np
import pytest

from sportreg.core.errors import InputFileError, ParameterError
from sportreg.core.segmentation.tracks import mask_iou
from sportreg.core.segmentation import (SegmentationError, SegmentationParams, background_model, masks_from_files,
                                        segment_video, segment_video_file, skin_mask)
from sportreg.core.io.video import read_video

H, W = 120, 160


def _texture(rng, h=H, w=W):
    """A smooth random colour texture (a cluttered static background)."""
    base = rng.uniform(40, 215, size=(h // 8 + 2, w // 8 + 2, 3)).astype(np.float32)
    return cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 255)


def _ellipse_mask(cx, cy, ax=10, ay=22, h=H, w=W):
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (int(cx), int(cy)), (ax, ay), 0, 0, 360, 1, -1)
    return m > 0


def _scene(n=20, blobs=((30, 60, 1.0),), seed=0, noise=2.0, static_blob=None):
    """Frames of blobs moving right by ``speed`` px per frame over a static texture, and the truth."""
    rng = np.random.default_rng(seed)
    bg = _texture(rng)
    frames, truth = [], []
    colours = [(200, 40, 40), (40, 40, 200)]
    for t in range(n):
        f = bg.copy()
        tm = np.zeros((H, W), bool)
        if static_blob is not None:
            f[static_blob] = (20, 220, 20)
        for k, (x0, y0, speed) in enumerate(blobs):
            m = _ellipse_mask(x0 + speed * 4 * t, y0)
            f[m] = colours[k]
            tm |= m
        f = f + noise * rng.standard_normal(f.shape).astype(np.float32)
        frames.append(np.clip(np.rint(f), 0, 255).astype(np.uint8))
        truth.append(tm)
    return np.stack(frames), np.stack(truth), np.clip(np.rint(bg), 0, 255).astype(np.uint8)


def test_moving_blob_over_texture_is_found():
    frames, truth, _ = _scene()
    res = segment_video(frames)
    assert res.status == "ok", res.message
    ious = [mask_iou(m, t) for m, t in zip(res.masks, truth)]
    assert np.mean(ious) > 0.9 and min(ious) > 0.8
    assert res.masks.shape == truth.shape and res.n_person_tracks == 1


def test_moving_blob_through_an_mp4_file(tmp_path):
    frames, truth, _ = _scene(n=16)
    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (W, H))
    for f in frames:
        writer.write(f)
    writer.release()
    video, fps = read_video(path)
    assert video.shape == frames.shape and fps == pytest.approx(30.0)
    res = segment_video(video)
    assert res.status == "ok", res.message
    assert np.mean([mask_iou(m, t) for m, t in zip(res.masks, truth)]) > 0.85
    # Streamed from the file and processed at half size: masks come back at the video's size.
    half = segment_video_file(path, SegmentationParams(working_height_px=60), max_frames=12)
    assert half.status == "ok" and half.masks.shape == (12, H, W)
    assert np.mean([mask_iou(m, t) for m, t in zip(half.masks, truth[:12])]) > 0.75
    with pytest.raises(InputFileError, match="nothing.mp4"):
        segment_video_file(tmp_path / "nothing.mp4")


def test_grabcut_refinement_keeps_the_blob():
    frames, truth, _ = _scene()
    res = segment_video(frames, SegmentationParams(grabcut_iterations=2, grabcut_band_px=2))
    assert res.status == "ok", res.message
    assert np.mean([mask_iou(m, t) for m, t in zip(res.masks, truth)]) > 0.85


def test_two_moving_blobs_are_more_than_one_person():
    frames, truth, _ = _scene(blobs=((25, 35, 1.0), (25, 88, 0.8)))
    res = segment_video(frames)
    assert res.status == "multiple_people", res.message
    assert res.n_person_tracks == 2
    assert (res.frame_person_count == 2).sum() >= len(frames) // 2
    # The masks hold one of them, not both.
    assert np.mean([mask_iou(m, t) for m, t in zip(res.masks, truth)]) < 0.7
    with pytest.raises(SegmentationError, match="multiple_people"):
        res.raise_for_status()


def test_static_scene_has_no_person():
    frames, _, _ = _scene(blobs=())
    res = segment_video(frames)
    assert res.status == "no_person", res.message
    assert res.masks.shape == (len(frames), H, W) and not res.masks.any()
    assert all("no_person" in f for f in res.frame_flags)


def test_static_clutter_against_a_clean_plate_is_dropped():
    clutter = _ellipse_mask(130, 30, 12, 12)
    frames, truth, plate = _scene(static_blob=clutter)
    res = segment_video(frames, clean_plate_bgr=plate)
    assert res.status == "ok", res.message
    assert not (res.masks & clutter).any()
    assert np.mean([mask_iou(m, t) for m, t in zip(res.masks, truth)]) > 0.9


def test_moving_camera_is_detected():
    rng = np.random.default_rng(3)
    big = np.clip(_texture(rng, H + 40, W + 80), 0, 255).astype(np.uint8)
    frames = np.stack([big[10:10 + H, 3 * t:3 * t + W] for t in range(20)])  # a pan of 3 px per frame
    res = segment_video(frames, SegmentationParams(compensate_camera=False))
    assert res.status == "moving_camera", res.message
    assert res.masks is None
    assert np.nanmax(res.frame_camera_shift_px) > 10
    with pytest.raises(SegmentationError, match="camera moves"):
        res.raise_for_status()
    # Compensated (the default): the pan is measured, and nothing moves against the scene.
    res = segment_video(frames[:16])  # later the view keeps under 0.6 of the first frame's
    assert res.status == "no_person" and res.camera_motion.ok, res.message
    assert np.abs(res.camera_motion.translation_px[:, 0] + 3 * np.arange(16)).max() < 0.5


def test_unalignable_frames_are_a_moving_camera():
    rng = np.random.default_rng(4)
    frames = np.stack([np.clip(_texture(rng), 0, 255).astype(np.uint8) for _ in range(12)])  # a new scene each frame
    res = segment_video(frames)
    assert res.status == "moving_camera", res.message
    shifts = res.frame_camera_shift_px[1:]  # frame 0 is the reference
    assert np.all(shifts > SegmentationParams().camera_max_shift_px)
    assert "cannot be compensated: frames 1-11" in res.message, res.message


def test_a_still_camera_is_not_moving():
    frames, _, _ = _scene()
    res = segment_video(frames)
    checked = np.isfinite(res.frame_camera_shift_px)
    assert checked.sum() >= 5 and np.nanmax(res.frame_camera_shift_px) < 1.0


def test_background_median_recovers_the_plate():
    frames, _, plate = _scene(blobs=((10, 60, 1.5),), noise=0.0)
    bg = background_model(frames)
    assert np.abs(bg.astype(int) - plate.astype(int)).max() <= 1
    mog = background_model(frames, SegmentationParams(background_method="mog2"))
    # MOG2 is rougher where the blob passed (its mixture weights lag): most of the plate, not all.
    assert np.mean(np.abs(mog.astype(int) - plate.astype(int)).max(axis=2) <= 3) > 0.8


def test_skin_model():
    img = np.array([[[138, 172, 224], [200, 60, 40], [60, 60, 60]]], np.uint8)  # BGR: skin, blue, grey
    assert skin_mask(img).tolist() == [[True, False, False]]


def test_user_masks_from_pngs(tmp_path):
    _, truth, _ = _scene(n=4)
    for k, m in enumerate(truth):
        cv2.imwrite(str(tmp_path / f"mask_{k:03d}.png"), m.astype(np.uint8) * 255)
    res = masks_from_files(tmp_path, n_frames=4, size_px=(W, H))
    assert res.status == "ok" and res.source == "user_masks"
    assert np.array_equal(res.masks, truth)
    with pytest.raises(ParameterError, match=str(tmp_path)):
        masks_from_files(tmp_path, n_frames=5)
    with pytest.raises(ParameterError, match="masks are 160x120 px"):
        masks_from_files(tmp_path, size_px=(80, 60))
    with pytest.raises(InputFileError, match="missing.npz"):
        masks_from_files(tmp_path / "missing.npz")


def test_bad_inputs_name_the_parameter():
    frames, _, _ = _scene(n=3)
    with pytest.raises(ParameterError, match="frames_bgr"):
        segment_video(frames.astype(np.float32))
    with pytest.raises(ParameterError, match="frames_bgr"):
        segment_video(frames[:1])
    with pytest.raises(ParameterError, match="clean_plate_bgr"):
        segment_video(frames, clean_plate_bgr=frames[0, :10])
    with pytest.raises(ParameterError, match="strong_diff_u8"):
        SegmentationParams(strong_diff_u8=5, weak_diff_u8=10)
    with pytest.raises(ParameterError, match="background_method"):
        SegmentationParams(background_method="mean")
    with pytest.raises(ParameterError, match="skin_cr_range_u8"):
        SegmentationParams(skin_cr_range_u8=(200, 100))


def test_plain_backdrop_is_not_a_moving_camera():
    """On a flat backdrop the only features are on the performer: their motion is not the camera's."""
    frames, truth = [], []
    for t in range(16):
        f = np.full((H, W, 3), (190, 195, 198), np.uint8)
        m = _ellipse_mask(40 + 5 * t, 60)
        f[m] = (40, 40, 200)
        f[_ellipse_mask(40 + 5 * t, 30, ax=5, ay=6)] = (60, 120, 200)  # a head: corners that move
        frames.append(f)
        truth.append(m | _ellipse_mask(40 + 5 * t, 30, ax=5, ay=6))
    res = segment_video(np.stack(frames))
    assert res.status == "ok", res.message
    assert np.all(np.isnan(res.frame_camera_shift_px[1:]))  # the check was skipped
    assert np.mean([mask_iou(m, t) for m, t in zip(res.masks, truth)]) > 0.9
    # The same performer over texture is checked (and found still).
    textured = segment_video(_scene()[0])
    assert np.isfinite(textured.frame_camera_shift_px).sum() >= 5


def _two_limbs(n, height_px, gap_px, seed=0):
    """A figure ``height_px`` tall (a trunk and an arm beside it, ``gap_px`` apart) moving over a texture."""
    rng = np.random.default_rng(seed)
    bg = _texture(rng)
    frames, truth = [], []
    for t in range(n):
        tm = np.zeros((H, W), bool)
        x, y0 = 30 + 4 * t, (H - height_px) // 2
        tm[y0:y0 + height_px, x:x + height_px // 4] = True  # the trunk
        arm = x + height_px // 4 + gap_px
        tm[y0 + 4:y0 + height_px * 2 // 3, arm:arm + 4] = True  # the arm, hanging beside it
        f = bg.copy()
        f[tm] = (200, 40, 40)
        f = f + 2.0 * rng.standard_normal(f.shape).astype(np.float32)
        frames.append(np.clip(np.rint(f), 0, 255).astype(np.uint8))
        truth.append(tm)
    return np.stack(frames), np.stack(truth)


def test_with_a_prior_the_closing_fills_only_inside_it():
    frames, truth = _two_limbs(16, 60, 3)
    first = segment_video(frames)
    inside = segment_video(frames, person_prior=truth, camera_motion=first.camera_motion)
    everywhere = segment_video(frames, SegmentationParams(close_inside_prior=False), person_prior=truth,
                               camera_motion=first.camera_motion)

    def iou(res):
        return np.median([mask_iou(m, t) for m, t in zip(res.masks, truth)])
    # A 3 px closing fills the 3 px gap between a 60 px figure's arm and trunk; the prior keeps it open.
    assert iou(inside) > 0.95 and iou(everywhere) < iou(inside) - 0.03, (iou(inside), iou(everywhere))
    gap = np.zeros_like(truth)
    for t in range(len(truth)):
        x = 30 + 4 * t + 15
        gap[t, 34:70, x:x + 3] = True
    assert not (inside.masks & gap).any() and (everywhere.masks & gap).sum() > 0.5 * gap.sum()


def test_near_prior_drops_a_second_person_and_keeps_the_performers_own_parts():
    from sportreg.core.segmentation.segment import near_prior
    prior = np.zeros((H, W), bool)
    prior[20:100, 60:80] = True  # the registered body: 80 x 20 px
    performer = prior.copy()
    performer[40:46, 80:95] = True  # an arm the registered body misplaced: 90 px outside it
    performer[101:106, 60:80] = True  # feet the coarse mask split off, 1 px below the prior
    walker_apart = np.zeros_like(prior)
    walker_apart[30:100, 100:116] = True  # a second body 8 px beyond the reach of 12 px, mostly far
    walker_apart[50:54, 88:100] = True  # ... its hand reaching within the gap
    kept = near_prior(performer | walker_apart, prior, 12, 0.25, 0.1)
    assert (kept == performer).all()
    # The old rule (any pixel near the prior keeps the component) keeps the walker.
    assert near_prior(performer | walker_apart, prior, 12)[walker_apart].all()
    touching = np.zeros_like(prior)
    touching[30:100, 76:110] = True  # a second body overlapping the performer's side in the image
    cut = near_prior(performer | touching, prior, 12, 0.25, 0.1)
    reach = cv2.dilate(prior.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
    assert cut[prior].all() and not cut[touching & ~reach].any()
    assert near_prior(performer, np.zeros_like(prior), 12, 0.25, 0.1)[performer].all()


def test_a_second_person_who_crosses_the_performer_is_not_kept_after():
    rng = np.random.default_rng(3)
    bg = _texture(rng)
    frames, performer, walker = [], [], []
    for t in range(30):
        p = _ellipse_mask(80, 60, ax=10 + 3 * (t % 2), ay=30)  # the performer stays, moving in place
        w = _ellipse_mask(14 + 4.5 * t, 66, ax=7, ay=24)  # the walker crosses from left to right
        f = bg.copy()
        f[w] = (40, 40, 200)
        f[p] = (200, 40, 40)
        frames.append(np.clip(np.rint(f + 2.0 * rng.standard_normal(f.shape)), 0, 255).astype(np.uint8))
        performer.append(p)
        walker.append(w & ~p)
    # The clean plate: the performer, moving in place, would stay in a background estimated from the video.
    res = segment_video(np.stack(frames), clean_plate_bgr=np.clip(np.rint(bg), 0, 255).astype(np.uint8))
    performer, walker = np.stack(performer), np.stack(walker)
    # Frames after the crossing where the walker is apart (beyond 0.15 of the performer's height, 9 px).
    apart = [t for t in range(30) if 14 + 4.5 * t - 7 > 80 + 13 + 10]
    assert len(apart) >= 8
    for t in apart:
        assert not (res.masks[t] & walker[t]).any(), t
        assert mask_iou(res.masks[t], performer[t]) > 0.9, t
    # ... and the walker, apart, is reported as a second person in those frames
    assert res.status == "multiple_people", res.message
    assert set(apart) <= set(res.frames_flagged["multiple_people"])
