"""Performer videos rendered in Blender: real Workbench renders, a real mp4 read back by OpenCV."""

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from sportreg.core.body.model import mannequin  # noqa: E402
from sportreg.core.camera.pinhole import look_at_camera  # noqa: E402
from sportreg.core.errors import InputFileError, ParameterError  # noqa: E402
from sportreg.core.imaging.raster import rasterize_mask  # noqa: E402
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing  # noqa: E402
from sportreg.core.body.skeleton import forward_kinematics  # noqa: E402
from sportreg.sportreg_addon.video import VideoParams, render_performer_video  # noqa: E402

N_FRAMES = 10
MIN_IOU = 0.99  # issue 4: re-rendering the true posture reproduces each frame's silhouette
FPS = 25.0


@pytest.fixture(scope="module")
def swing():
    sk = cmu_like_skeleton()
    # Every 5th frame of the 60-frame swing: address to finish in 10 frames.
    post = procedural_swing(sk, 50).select(np.arange(0, 50, 5))
    return sk, mannequin(sk), post


def camera(width_px, height_px):
    return look_at_camera((1.0, -4.5, 1.2), (0.0, 0.0, 0.9), fov_x_deg=40.0, width_px=width_px,
                          height_px=height_px)


def true_masks(sk, body, post, cam):
    fk = forward_kinematics(sk, post)
    return np.stack([rasterize_mask(body.posed_vertices(fk, k), body.triangles, cam) for k in range(post.n_frames)])


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def read_video(path):
    cap = cv2.VideoCapture(str(path))
    props = (int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
             int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)), cap.get(cv2.CAP_PROP_FPS))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    return props, np.array(frames)


def test_mp4_reads_back_and_silhouettes_match_the_rasteriser(clean_scene, swing, tmp_path):
    sk, body, post = swing
    cam = camera(320, 240)
    params = VideoParams(fps=FPS)
    n_scenes, n_objects = len(bpy.data.scenes), len(bpy.data.objects)
    res = render_performer_video(sk, body, post, cam, tmp_path / "out" / "swing.mp4", params, rng=0)
    assert res.status == "ok", res.message
    (n, w, h, fps), frames = read_video(tmp_path / "out" / "swing.mp4")
    assert (n, w, h, fps) == (N_FRAMES, 320, 240, FPS)
    assert frames.shape == (N_FRAMES, 240, 320, 3)

    truth = true_masks(sk, body, post, cam)
    assert res.silhouettes.shape == truth.shape and res.silhouettes.dtype == bool
    ious = [iou(s, t) for s, t in zip(res.silhouettes, truth)]
    assert min(ious) >= MIN_IOU, ious
    assert all(t.sum() > 2000 for t in truth)  # the body is in view and large

    # Decoded frames show the body: far from the background colour inside, close to it outside
    # (eroded by 2 px so that compression ringing at edges does not count).
    bg = np.array(params.background_rgb_u8[::-1], dtype=float)
    kernel = np.ones((5, 5), np.uint8)
    for frame, sil in zip(frames, res.silhouettes):
        inside = cv2.erode(sil.astype(np.uint8), kernel).astype(bool)
        outside = cv2.erode((~sil).astype(np.uint8), kernel).astype(bool)
        diff = np.abs(frame.astype(float) - bg).max(axis=-1)
        assert np.median(diff[inside]) > 40
        assert np.median(diff[outside]) < 8
        assert frame[inside].std(axis=0).max() > 10  # shaded and clothed, not one flat colour

    # The dedicated scene and everything in it are gone.
    assert (len(bpy.data.scenes), len(bpy.data.objects)) == (n_scenes, n_objects)
    assert not [d for d in (*bpy.data.meshes, *bpy.data.armatures, *bpy.data.actions, *bpy.data.materials,
                            *bpy.data.cameras) if d.name.startswith("sportreg_video")]


def test_png_frames_over_a_plate_and_saved_silhouettes(clean_scene, swing, tmp_path):
    sk, body, post = swing
    cam = camera(160, 120)
    # A plate of another size (resized to the camera): horizontal gradient, BGR.
    plate = np.zeros((60, 80, 3), np.uint8)
    plate[..., 1] = np.linspace(0, 255, 80, dtype=np.uint8)[None]
    params = VideoParams(fps=FPS, noise_sd_u8=0.0, render_aa="5", silhouette_source="alpha", lighting="FLAT")
    res = render_performer_video(sk, body, post, cam, None, params, background=plate, png_dir=tmp_path / "png",
                                 silhouettes_path=tmp_path / "sil.npz", keep_frames=True)
    assert res.status == "ok" and "mp4" not in res.outputs
    files = sorted((tmp_path / "png").glob("frame_*.png"))
    assert [f.name for f in files] == [f"frame_{k:05d}.png" for k in range(N_FRAMES)]
    pngs = np.array([cv2.imread(str(f)) for f in files])
    np.testing.assert_array_equal(pngs, res.frames_bgr)
    np.testing.assert_array_equal(np.load(tmp_path / "sil.npz")["silhouettes"], res.silhouettes)

    # alpha > 0.5 of an anti-aliased render is not exact, but still within the acceptance IoU.
    truth = true_masks(sk, body, post, cam)
    assert min(iou(s, t) for s, t in zip(res.silhouettes, truth)) >= MIN_IOU
    # Outside the body the frame is the resized plate; FLAT light gives the part colours unshaded.
    resized = cv2.resize(plate, (160, 120), interpolation=cv2.INTER_AREA)
    outside = cv2.erode((~res.silhouettes[0]).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    np.testing.assert_array_equal(pngs[0][outside], resized[outside])
    inside = cv2.erode(res.silhouettes[0].astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    shirt_bgr = np.array(params.part_rgb_u8[-1][1][::-1])
    assert (np.abs(pngs[0][inside].astype(int) - shirt_bgr).max(axis=1) <= 1).sum() > 50


def test_bad_output_paths_are_named(clean_scene, swing, tmp_path):
    sk, body, post = swing
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    bad = blocker / "sub" / "video.mp4"
    with pytest.raises(ParameterError, match="out_path.*a_file"):
        render_performer_video(sk, body, post, camera(160, 120), bad)
    with pytest.raises(ParameterError, match="png_dir.*a_file"):
        render_performer_video(sk, body, post, camera(160, 120), None, png_dir=blocker / "png")
    with pytest.raises(InputFileError, match="missing.png"):
        render_performer_video(sk, body, post, camera(160, 120), tmp_path / "v.mp4",
                               background=tmp_path / "missing.png")
    with pytest.raises(ParameterError, match="161x121"):  # mp4v would silently crop odd sizes
        render_performer_video(sk, body, post, camera(161, 121), tmp_path / "v.mp4")
    assert len(bpy.data.scenes) == 1 and not bpy.data.objects  # nothing was built


def test_params_are_validated():
    with pytest.raises(ParameterError, match="render_aa"):
        VideoParams(render_aa="3")
    with pytest.raises(ParameterError, match="fps"):
        VideoParams(fps=0.0)
    with pytest.raises(ParameterError, match="part_rgb_u8"):
        VideoParams(part_rgb_u8=(("Arm", (300, 0, 0)),))


def test_one_frame_video_reports_progress(clean_scene, swing, tmp_path):
    sk, body, post = swing
    calls = []
    res = render_performer_video(sk, body, post.select([3]), camera(160, 120), tmp_path / "one.mp4",
                                 VideoParams(render_aa="OFF", fps=FPS), lambda *a: calls.append(a))
    assert res.status == "ok" and res.silhouettes.shape == (1, 120, 160)
    assert read_video(tmp_path / "one.mp4")[0] == (1, 160, 120, FPS)
    assert calls == [("render video", 0, 1), ("render video", 1, 1)]
    with pytest.raises(ParameterError, match="no frames"):
        render_performer_video(sk, body, post.select([]), camera(160, 120), None)
