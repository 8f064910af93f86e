"""The pipeline's camera and video inputs: a camera in a .blend, a camera with lens distortion (frames and
masks undistorted), an image sequence as the video, and a video with two people (a warning, not a failure)."""

import json

import cv2
import numpy as np

from pipeline_jobs import CASE, small_job


def run(job):
    from sportreg.sportreg_addon.pipeline import run_job
    return run_job(job)


def report(out):
    return json.loads((out / "report.json").read_text())


def _case_camera():
    from sportreg.core.camera.pinhole import load_camera_json
    return load_camera_json(CASE / "case.json")


def test_camera_in_a_blend_by_object_name(clean_scene, tmp_path):
    import bpy
    from sportreg.core.camera.pinhole import look_at_camera
    from sportreg.sportreg_addon.adapter import camera_to_blender
    scene = clean_scene
    for name, cam in (("FrontCam", _case_camera()), ("Other", look_at_camera((3, -3, 2), (0, 0, 1)))):
        ob = bpy.data.objects.new(name, bpy.data.cameras.new(name))
        scene.collection.objects.link(ob)
        if name == "FrontCam":
            camera_to_blender(cam, ob, scene)
        else:
            ob.location = (3.0, -3.0, 2.0)
    scene.camera = bpy.data.objects["Other"]  # the active camera is not the one asked for
    blend = tmp_path / "rig.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)

    out = tmp_path / "out"
    result = run(small_job(out, camera_path=str(blend), camera_id="FrontCam", last_stage=2, save_blend=False))
    assert result.status == "ok", result.message
    np.testing.assert_allclose(np.load(out / "reference.npz")["camera_K"], _case_camera().K, atol=1e-4)
    assert report(out)["camera"]["source"] == str(blend) and report(out)["figures"]["stage2"]["status"] == "ok"
    assert len(bpy.data.libraries) == 0  # the .blend was linked for the reading only

    result = run(small_job(out, camera_path=str(blend), camera_id="Side", last_stage=1))
    assert result.status == "failed" and "rig.blend" in result.message and "'Side'" in result.message
    assert "FrontCam, Other" in result.message


def test_distorted_camera_undistorts_frames_and_masks(clean_scene, tmp_path):
    from sportreg.core.camera.pinhole import PinholeCamera
    from sportreg.core.camera.sources import save_cameras, undistort_frames
    c = _case_camera()
    distorted = PinholeCamera(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.rotation, c.translation_m, c.width_px,
                              c.height_px, (-0.2, 0.0, 0.0, 0.0, 0.0))
    toml = save_cameras({"front": distorted}, tmp_path / "camera.toml")
    out = tmp_path / "out"
    result = run(small_job(out, camera_path=str(toml), last_stage=2, save_blend=False))
    assert result.status == "ok", result.message
    saved = report(out)
    assert saved["camera"]["undistorted"] is True and saved["camera"]["distortion"][0] == -0.2
    truth = np.load(CASE / "truth.npz")["silhouettes"][:3]
    # The masks stage 2 used are the given masks undistorted (the body near the centre grows a little).
    area = np.array(saved["video"]["mask_area_px"])
    undistorted, _ = undistort_frames(truth.astype(np.uint8) * 255, distorted)
    assert area.tolist() == (undistorted > 127).reshape(3, -1).sum(axis=1).tolist()
    assert np.all(area > truth.reshape(3, -1).sum(axis=1))
    assert np.load(out / "reference.npz")["camera_K"].tolist() == c.K.tolist()


def test_image_sequence_as_the_video(clean_scene, tmp_path):
    from sportreg.core.io.video import read_video
    frames, _ = read_video(CASE / "video.mp4")
    seq = tmp_path / "frames"
    seq.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(seq / f"frame_{i:04d}.png"), f)
    out = tmp_path / "out"
    result = run(small_job(out, video_path=str(seq), last_stage=2))
    assert result.status == "ok", result.message
    saved = report(out)
    assert saved["video"]["n_frames_in_input"] == 40 and saved["video"]["fps"] is None
    assert "image sequence" in saved["video"]["fps_note"] and (out / "result.blend").is_file()


def test_two_people_are_a_warning_and_the_largest_is_used(clean_scene, tmp_path):
    rng = np.random.default_rng(7)
    base = rng.uniform(40, 215, size=(17, 22, 3)).astype(np.float32)
    bg = cv2.resize(base, (160, 120), interpolation=cv2.INTER_CUBIC).clip(0, 255).astype(np.uint8)
    frames, big, other = [], [], []
    for t in range(14):
        f = bg.copy()
        m = np.zeros((120, 160), np.uint8)
        cv2.ellipse(m, (30 + 4 * t, 35), (12, 28), 0, 0, 360, 1, -1)  # the larger person
        f[m > 0] = (200, 40, 40)
        small = np.zeros_like(m)
        cv2.ellipse(small, (140 - 3 * t, 95), (7, 18), 0, 0, 360, 1, -1)
        f[small > 0] = (40, 40, 200)
        frames.append(f)
        big.append(m > 0)
        other.append(small > 0)
    video = tmp_path / "two.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (160, 120))
    for f in frames:
        writer.write(f)
    writer.release()
    out = tmp_path / "out"
    result = run(small_job(out, video_path=str(video), masks_path=None, camera_path=None, max_video_frames=None,
                           last_stage=2, save_blend=False))
    assert result.status == "ok", result.message
    saved = report(out)
    assert saved["segmentation"]["status"] == "multiple_people" and saved["segmentation"]["n_person_tracks"] == 2
    assert any("two.mp4" in w and "largest" in w for w in saved["warnings"])
    assert saved["camera_estimated"] is True
    masks = np.load(out / "masks.npz")["silhouettes"]
    iou = [(m & t).sum() / (m | t).sum() for m, t in zip(masks, big)]
    assert np.mean(iou) > 0.7  # the larger one (the median background of 14 frames leaves a ghost) ...
    assert np.all(np.array([(m & o).sum() for m, o in zip(masks, other)]) == 0)  # ... and not the other
