import json

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from sportreg_paths import REPO  # noqa: E402
from sportreg.core.body.model import mannequin  # noqa: E402
from sportreg.core.camera.pinhole import load_camera_json  # noqa: E402
from sportreg.core.errors import InputFileError  # noqa: E402
from sportreg.core.synthetic.performer_case import PerformerCaseParams, load_truth, make_performer_case  # noqa: E402
from sportreg.core.io.video import read_masks, read_video  # noqa: E402
from sportreg.sportreg_addon.adapter import load_reference  # noqa: E402
from sportreg.sportreg_addon.cases import write_performer_case  # noqa: E402

SAMPLE = REPO / "sample_scenes"


def test_write_performer_case_renders_a_consistent_video(clean_scene, tmp_path):
    ref = load_reference(SAMPLE / "sample_swing.bvh")
    body = mannequin(ref.skeleton)
    case = make_performer_case(ref.skeleton, ref.postures, PerformerCaseParams(
        n_video_frames=10, width_px=160, height_px=120, yaw_deg=-20.0, camera_azimuth_deg=45.0, seed=5), body=body)
    meta = write_performer_case(case, body, tmp_path / "case", seed=5)
    assert meta["video"]["silhouette_iou_min"] >= 0.99
    frames, fps = read_video(tmp_path / "case" / "video.mp4")
    assert frames.shape == (10, 120, 160, 3) and fps == pytest.approx(case.video_fps, rel=1e-3)
    # The body is visible in the video where the true silhouette says.
    background = np.median(frames[0][~case.silhouettes[0]], axis=0)
    diff = np.abs(frames[0].astype(int) - background).sum(axis=-1)
    assert diff[case.silhouettes[0]].mean() > 5 * max(diff[~case.silhouettes[0]].mean(), 1)
    truth, meta2 = load_truth(tmp_path / "case")
    np.testing.assert_array_equal(read_masks(tmp_path / "case" / "truth.npz"), case.silhouettes)
    assert load_camera_json(tmp_path / "case" / "case.json").to_dict() == case.camera.to_dict()


def test_committed_sample_case_is_what_the_generator_makes(clean_scene):
    """sample_scenes/performer matches a regeneration of its truth from the committed BVH."""
    import sys
    sys.path.insert(0, str(REPO / "scripts"))
    from make_sample_scene import SAMPLE_CASE, sample_body
    ref = load_reference(SAMPLE / "sample_swing.bvh")
    case = make_performer_case(ref.skeleton, ref.postures, PerformerCaseParams(**SAMPLE_CASE),
                               body=sample_body(ref.skeleton))
    truth, meta = load_truth(SAMPLE / "performer")
    np.testing.assert_array_equal(truth["correspondence"], case.correspondence)
    np.testing.assert_allclose(truth["performer_local_rotations_wxyz"], case.performer.local_rotations_wxyz,
                               atol=1e-9)
    assert (truth["silhouettes"] != case.silhouettes).mean() < 1e-4
    assert meta["video"]["silhouette_iou_min"] >= 0.99
    frames, _ = read_video(SAMPLE / "performer" / "video.mp4")
    assert len(frames) == SAMPLE_CASE["n_video_frames"]
    assert sum(f.stat().st_size for f in SAMPLE.rglob("*") if f.is_file()) < 5e6


def test_mask_and_video_errors_name_the_file(tmp_path):
    with pytest.raises(InputFileError, match=r"nothing\.mp4: video file not found"):
        read_video(tmp_path / "nothing.mp4")
    (tmp_path / "fake.mp4").write_bytes(b"not a video")
    with pytest.raises(InputFileError, match=r"fake\.mp4"):
        read_video(tmp_path / "fake.mp4")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(InputFileError, match=r"other\.npz: no `silhouettes` or `masks`"):
        read_masks(tmp_path / "other.npz")
    folder = tmp_path / "pngs"
    folder.mkdir()
    for i in range(3):
        m = np.zeros((12, 16), np.uint8)
        m[2:8, 3 + i:9 + i] = 255
        cv2.imwrite(str(folder / f"m{i:03d}.png"), m)
    masks = read_masks(folder)
    assert masks.shape == (3, 12, 16) and masks[2, 4, 10] and not masks[0, 4, 10]
    (tmp_path / "cam.json").write_text(json.dumps({"camera": {"fx_px": 1}}))
    with pytest.raises(InputFileError, match=r"cam\.json: .*expected keys"):
        load_camera_json(tmp_path / "cam.json")
