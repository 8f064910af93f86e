"""The batch on a handheld phone clip: the sample performer over a real Pose2Sim plate, filmed through a simulated
handheld camera (pan, shake, roll, zoom 1.08-1.2x). The camera motion is compensated (report, overlay), the
masks and stage 2 run in the first frame's view, and stage 2 at the working resolution."""

import json

import cv2
import numpy as np

from sportreg_paths import SHARED_DATA
from sportreg.core.camera.pinhole import PinholeCamera
from sportreg.core.io.video import read_video
from sportreg.core.synthetic.handheld import HandheldParams, film, handheld_views, true_motion, view_camera

from test_batch import CASE, SAMPLE, run
from test_batch_video import BATCH, _write_video


def test_handheld_clip_is_compensated_and_registered(tmp_path):
    frames, fps = read_video(CASE / "video.mp4")
    truth = np.load(CASE / "truth.npz")
    sil = truth["silhouettes"]
    n, h, w = sil.shape
    lab, _ = read_video(SHARED_DATA / "pose2sim_single" / "cam02.mp4", max_frames=60)
    plate = np.median(lab[::3], axis=0).astype(np.uint8)
    top = (plate.shape[0] - plate.shape[1] * h // w) // 2
    plate = cv2.resize(plate[top:top + plate.shape[1] * h // w], (w, h), interpolation=cv2.INTER_AREA)
    views = handheld_views(n, (w, h), HandheldParams(zoom_end=1.2), rng=2)
    clip = np.array([film(np.where(s[..., None], f, plate), v) for f, s, v in zip(frames, sil, views)])
    video = _write_video(tmp_path / "handheld.mp4", clip, fps)
    # The clean plate, filmed from elsewhere (the golfer stays in place: without it his legs stay in the median).
    cv2.imwrite(str(tmp_path / "plate.png"), film(plate, handheld_views(2, (w, h), HandheldParams(zoom_start=1.15),
                                                                      rng=7)[0]))
    cam = PinholeCamera(truth["camera_K"][0, 0], truth["camera_K"][1, 1], truth["camera_K"][0, 2],
                        truth["camera_K"][1, 2], truth["camera_R"], truth["camera_t_m"], w, h)
    (tmp_path / "camera.json").write_text(json.dumps(view_camera(cam, views[0]).to_dict()))
    out = tmp_path / "out"
    res = run([BATCH, "--reference", str(SAMPLE), "--out", str(out), "--video", str(video), "--camera",
               str(tmp_path / "camera.json"), "--clean-plate", str(tmp_path / "plate.png"), "--stages", "2", "--no-blend", "--truth", str(CASE)], tmp_path)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    motion = report["camera_motion"]
    assert motion["compensated"] and motion["size_px"] == [w, h] and len(motion["frames"]) == n
    assert max(f["scale"] for f in motion["frames"]) > 1.08
    assert any("the camera moves" in x for x in report["warnings"])
    assert (out / "camera_motion.png").is_file() and (out / "segmentation_overlay.png").is_file()
    # The reported translation is the true one (the image centre's motion, video px).
    centre = np.array([(w - 1) / 2, (h - 1) / 2, 1.0])
    moved = np.array([hm @ centre for hm in true_motion(views)])
    true_tx = moved[:, :2] / moved[:, 2:] - centre[:2]
    est = np.array([f["translation_px"] for f in motion["frames"]])
    assert np.abs(est - true_tx).max() < 1.0
    # Masks in frame 0's view against the true silhouettes brought there.
    masks = np.load(out / "masks.npz")["silhouettes"]
    ref_sil = [cv2.warpAffine(film(s.astype(np.uint8), v), np.linalg.inv(true_motion(views)[i])[:2], (w, h),
                              flags=cv2.INTER_NEAREST) > 0 for i, (s, v) in enumerate(zip(sil, views))]
    iou = np.median([(m & t).sum() / (m | t).sum() for m, t in zip(masks, ref_sil)])
    assert iou > 0.8, iou
    # Stage 2 at the working resolution: the person's box scaled to 80 px.
    view = report["working_view"]
    assert not view["identity"] and view["size_px"][1] < h and view["person_height_px"] > 100
    stage2 = report["figures"]["stage2"]
    assert stage2["status"] == "ok" and stage2["mean_abs_correspondence_error_frames"] < 6.0
