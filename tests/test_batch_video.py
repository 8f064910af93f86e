"""The batch on raw video and on camera files: segmentation instead of masks, Qualisys cameras by id,
and the faults a video or a camera file can hold (exit 2, the message names the input)."""

import json

import cv2
import numpy as np
import pytest

from sportreg_paths import REPO, SHARED_DATA

from test_batch import CASE, SAMPLE, run

BATCH = str(REPO / "scripts" / "sportreg_batch.py")
QCA = SHARED_DATA / "pose2sim_single" / "Calib.qca.txt"
MIN_IOU = 0.88  # measured 0.922 mean over the 40 frames (sample video against a flat clean plate)


def _plain_plate(path):
    """The sample's backdrop is one flat colour: a clean plate of it is that colour (the median of the
    video's left and right borders, where the performer never is)."""
    cap = cv2.VideoCapture(str(CASE / "video.mp4"))
    ok, frame = cap.read()
    cap.release()
    assert ok
    border = np.concatenate([frame[:, :4].reshape(-1, 3), frame[:, -4:].reshape(-1, 3)])
    cv2.imwrite(str(path), np.tile(np.median(border, axis=0).astype(np.uint8), (frame.shape[0], frame.shape[1], 1)))
    return path


def _write_video(path, frames, fps=10.0):
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (frames.shape[2], frames.shape[1]))
    for f in frames:
        out.write(f)
    out.release()
    return path


def test_video_alone_is_segmented_then_stage_2_runs_and_reruns_reuse_it(tmp_path):
    plate = _plain_plate(tmp_path / "plate.png")
    config = tmp_path / "seg.toml"
    config.write_text("[segmentation]\ncamera_check_frames = 8\nskin_cr_range_u8 = [135, 175]\n")
    out = tmp_path / "out"
    args = [BATCH, "--reference", str(SAMPLE), "--out", str(out), "--video", str(CASE / "video.mp4"),
            "--clean-plate", str(plate), "--camera", str(CASE / "case.json"), "--stages", "2", "--no-blend",
            "--config", str(config), "--truth", str(CASE)]
    res = run(args, tmp_path)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    seg = report["segmentation"]
    assert seg["source"] == "segmentation" and seg["status"] == "ok" and seg["n_person_tracks"] == 1
    assert report["parameters"]["segmentation"]["camera_check_frames"] == 8
    assert seg["camera_checked_frames"] == 0  # a flat plate has no features to check the camera against
    assert report["camera_estimated"] is False and report["cache"]["segmentation"] == "computed"
    masks = np.load(out / "masks.npz")["silhouettes"]
    truth = np.load(CASE / "truth.npz")["silhouettes"]
    iou = [(m & t).sum() / (m | t).sum() for m, t in zip(masks, truth)]
    assert masks.shape == truth.shape and np.mean(iou) >= MIN_IOU and min(iou) >= MIN_IOU - 0.05
    assert (out / "segmentation_overlay.png").stat().st_size > 0
    stage2 = report["figures"]["stage2"]
    assert stage2["status"] == "ok" and stage2["n_registered_frames"] == 40
    assert stage2["mean_abs_correspondence_error_frames"] < 6.0  # as with the case's true masks
    again = run(args, tmp_path)
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "report.json").read_text())["cache"] == {"segmentation": "reused", "stage2": "reused"}


def test_qualisys_camera_by_id(tmp_path):
    from sportreg.core.camera.sources import load_camera
    out = tmp_path / "out"
    res = run([BATCH, "--reference", str(SAMPLE), "--out", str(out), "--camera", str(QCA), "--camera-id", "cam02",
               "--no-blend"], tmp_path)
    assert res.returncode == 0, res.stderr
    want = load_camera(QCA, "cam02")
    ref = np.load(out / "reference.npz")
    np.testing.assert_allclose(ref["camera_K"], want.K)
    np.testing.assert_allclose(ref["camera_R"], want.rotation)
    assert tuple(ref["camera_size_px"]) == (1088, 1920)
    report = json.loads((out / "report.json").read_text())
    assert report["camera_estimated"] is False and report["camera"]["undistorted"] is True
    assert report["inputs"]["camera"]["camera_id"] == "cam02"


def test_missing_camera_id_exits_2_naming_the_id_and_the_file(tmp_path):
    res = run([BATCH, "--reference", str(SAMPLE), "--out", str(tmp_path), "--camera", str(QCA), "--camera-id",
               "cam09", "--no-blend"], tmp_path)
    assert res.returncode == 2
    assert "Calib.qca.txt" in res.stderr and "'cam09'" in res.stderr and "cam01" in res.stderr
    assert json.loads((tmp_path / "report.json").read_text())["failed_stage"] == "camera"


def test_no_camera_is_estimated_and_said_so(tmp_path):
    args = [BATCH, "--reference", str(SAMPLE), "--video", str(CASE / "video.mp4"), "--masks", str(CASE / "truth.npz"),
            "--max-video-frames", "6", "--stages", "2", "--no-blend"]
    # By default the camera is solved from the still frames and the reference, and said so.
    res = run(args + ["--out", str(tmp_path / "solved")], tmp_path)
    assert res.returncode == 0, res.stderr
    report = json.loads((tmp_path / "solved" / "report.json").read_text())
    assert report["camera_estimated"] is True and report["camera"]["source"] == "solved"
    assert any("camera solved from" in w for w in report["warnings"])
    # --no-camera-solve: the 60 deg guess.
    out = tmp_path / "out"
    res = run(args + ["--out", str(out), "--no-camera-solve"], tmp_path)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["camera_estimated"] is True and report["camera"]["estimated"] is True
    assert "field of view of 60 deg" in report["camera"]["message"] and "solve" not in report["camera"]
    assert any("camera estimated" in w for w in report["warnings"])
    assert report["figures"]["stage2"]["status"] == "ok"
    assert tuple(np.load(out / "reference.npz")["camera_size_px"]) == (320, 240)


def _texture(rng, h, w):
    base = rng.uniform(40, 215, size=(h // 8 + 2, w // 8 + 2, 3)).astype(np.float32)
    return cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 255).astype(np.uint8)


@pytest.mark.parametrize("kind", ["no_person", "moving_camera"])
def test_video_without_a_person_or_with_a_moving_camera_exits_2(tmp_path, kind):
    rng = np.random.default_rng(5)
    big = _texture(rng, 160, 240)
    if kind == "no_person":
        frames = np.stack([big[:120, :160]] * 12)
    else:  # a pan of 4 px per frame (compensated), then a cut to another scene: that cannot be
        other = _texture(np.random.default_rng(6), 160, 240)
        frames = np.stack([(big if t < 7 else other)[10:130, 4 * t:4 * t + 160] for t in range(12)])
    video = _write_video(tmp_path / f"{kind}.mp4", frames)
    out = tmp_path / "out"
    res = run([BATCH, "--reference", str(SAMPLE), "--out", str(out), "--video", str(video), "--stages", "2",
               "--no-blend"], tmp_path)
    assert res.returncode == 2
    assert f"{kind}.mp4" in res.stderr and f"segmentation failed ({kind})" in res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "failed" and report["segmentation"]["status"] == kind
    assert report["failed_stage"] == "segmentation" and (out / "reference.npz").is_file()
    if kind == "moving_camera":
        assert "frames 7-11" in res.stderr and "a cut" in res.stderr
        assert [f["flag"] for f in report["camera_motion"]["frames"]][6:8] == ["ok", "lost"]
        assert (out / "camera_motion.png").is_file()
