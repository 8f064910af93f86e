"""Bad input and faults: each ends with status "failed", one message naming the input at fault, and the
stages finished before it kept; empty segmentation frames are skipped and reported, not a crash; a skeleton the
MPFB2 body cannot be bound to runs on the mannequin, with a warning."""

import errno
import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from sportreg_paths import REPO

from pipeline_jobs import CASE, SAMPLE, small_job


def run(job):
    from sportreg.sportreg_addon.pipeline import run_job
    return run_job(job)


def report(out):
    return json.loads((out / "report.json").read_text())


def assert_failed(result, out, *words):
    assert result.status == "failed"
    for w in words:
        assert str(w) in result.message, result.message
    saved = report(out)
    assert saved["status"] == "failed" and saved["message"] == result.message
    assert not list(out.glob(".tmp-*"))


@pytest.mark.parametrize("content", [b"", b"not a video at all" * 100], ids=["zero-length", "garbage"])
def test_unreadable_video(clean_scene, tmp_path, content):
    video = tmp_path / "clip.mp4"
    video.write_bytes(content)
    out = tmp_path / "out"
    result = run(small_job(out, video_path=str(video)))
    assert_failed(result, out, video)
    assert report(out)["failed_stage"] == "read video"


def test_reference_without_animation(clean_scene, tmp_path):
    import bpy
    from sportreg.core.synthetic.sample_motion import cmu_like_skeleton
    from sportreg.sportreg_addon.adapter import armature_from_skeleton
    armature_from_skeleton(cmu_like_skeleton(), name="still")
    still = tmp_path / "still.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(still), copy=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path / "out"
    assert_failed(run(small_job(out).__class__(str(still), str(out))), out, still, "no animation")


def test_camera_missing_or_unknown_id(clean_scene, tmp_path):
    out = tmp_path / "out"
    missing = tmp_path / "nowhere.json"
    assert_failed(run(small_job(out, camera_path=str(missing))), out, missing, "not found")
    cams = tmp_path / "rig.json"
    cams.write_text(json.dumps({"cameras": {"front": json.loads((CASE / "case.json").read_text())["camera"]}}))
    assert_failed(run(small_job(out, camera_path=str(cams), camera_id="side")), out, cams, "'side'", "front")
    assert report(out)["figures"]["reference"]["n_frames"] == 120  # the reference stage before it is kept


def test_mask_count_differs_from_video_frames(clean_scene, tmp_path):
    masks = tmp_path / "masks.npz"
    np.savez(masks, silhouettes=np.load(CASE / "truth.npz")["silhouettes"][:39])
    out = tmp_path / "out"
    assert_failed(run(small_job(out, masks_path=str(masks))), out, masks, "39 masks", "40 frames", "video.mp4")


@pytest.mark.slow
def test_frames_with_empty_segmentation_are_skipped_and_reported(clean_scene, tmp_path):
    sil = np.load(CASE / "truth.npz")["silhouettes"].copy()
    sil[1] = False
    sil[2] = False
    sil[2, :5, :3] = True  # a few stray pixels are no body either
    masks = tmp_path / "masks.npz"
    np.savez(masks, silhouettes=sil)
    out = tmp_path / "out"
    result = run(small_job(out, masks_path=str(masks), max_video_frames=4, save_blend=False, export_comparison=False))
    assert result.status == "ok", result.message
    assert "2 with an empty mask skipped" in result.message
    saved = report(out)
    assert saved["video"]["empty_mask_frames"] == [1, 2]
    eps = saved["epsilon_deg"]
    assert eps[1] is None and eps[2] is None and eps[0] is not None and eps[3] is not None
    c = saved["frames"]["correspondence"]
    assert c[0] <= c[1] <= c[2] <= c[3]  # interpolated for the skipped frames
    rows = (out / "posture_error_per_frame.csv").read_text().splitlines()
    assert rows[2].split(",")[2] == "0" and rows[2].split(",")[5] == ""  # registered 0, no error
    assert (out / "error_curve.png").is_file()


def test_all_masks_empty_is_a_clear_failure(clean_scene, tmp_path):
    masks = tmp_path / "masks.npz"
    np.savez(masks, silhouettes=np.zeros((40, 240, 320), bool))
    out = tmp_path / "out"
    assert_failed(run(small_job(out, masks_path=str(masks))), out, masks, "no mask holds a body region")


def test_a_skeleton_the_mpfb2_body_cannot_bind_falls_back_to_the_mannequin(clean_scene, tmp_path):
    """A CMU-like reference whose thumbs have other names: stage 2 runs on the mannequin and the report says why."""
    bvh = tmp_path / "renamed_thumbs.bvh"
    bvh.write_text(SAMPLE.read_text().replace("JOINT LThumb", "JOINT LeftThumb").replace("JOINT RThumb",
                                                                                         "JOINT RightThumb"))
    out = tmp_path / "out"
    result = run(replace(small_job(out, last_stage=2, save_blend=False), reference_path=str(bvh)))
    assert result.status == "ok", result.message
    saved = report(out)
    assert saved["body_model"]["name"] == "mannequin" and saved["body_model"]["requested"] == "mpfb2_solver"
    assert saved["body_model"]["body"] == "mannequin"
    warning = next(w for w in saved["warnings"] if "mannequin" in w)
    assert str(bvh) in warning and "LThumb" in warning and "RThumb" in warning
    assert saved["figures"]["stage2"]["status"] == "ok"


def test_output_folder_not_writable(clean_scene, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    out = blocker / "out"
    result = run(small_job(out))
    assert result.status == "failed" and str(out) in result.message and "cannot be created" in result.message


@pytest.mark.slow
def test_disk_full_leaves_no_half_written_result(clean_scene, tmp_path, monkeypatch):
    import sportreg.core.io.atomic as atomic_io
    real = atomic_io._write_file

    def full_disk(path, data):
        if "registration.npz" in os.path.basename(path):
            with open(path, "wb") as fh:
                fh.write(data[:len(data) // 2])  # the disk fills half way through
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(path, data)
    monkeypatch.setattr(atomic_io, "_write_file", full_disk)
    out = tmp_path / "out"
    result = run(small_job(out, max_video_frames=2, save_blend=False, export_comparison=False))
    assert_failed(result, out, "registration.npz", "No space left on device")
    assert not (out / "registration.npz").exists()
    assert (out / "alignment.npz").is_file() and list((out / "cache").glob("stage3-*/frame_00001.npz"))
    assert report(out)["failed_stage"] == "stage 4 outputs"
    # Space again: the rerun reuses stages 2-3 and completes.
    monkeypatch.setattr(atomic_io, "_write_file", real)
    again = run(small_job(out, max_video_frames=2, save_blend=False, export_comparison=False))
    assert again.status == "ok" and report(out)["cache"]["stage3"] == "2 of 2 frames reused"
    np.load(out / "registration.npz")["frame_error_deg"]


def test_batch_exits_2_naming_the_video(tmp_path):
    video = tmp_path / "empty.mp4"
    video.write_bytes(b"")
    res = subprocess.run([sys.executable, str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE),
                          "--out", str(tmp_path / "out"), "--video", str(video), "--no-blend"],
                         capture_output=True, text=True, timeout=120, cwd=REPO,
                         env=dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "bu")))
    assert res.returncode == 2
    errors = [line for line in res.stderr.splitlines() if line.startswith("sportreg: error:")]
    assert len(errors) == 1 and str(video) in errors[0]
