"""The README's main job, run as users run it: a subprocess on the embedded sample."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from sportreg_paths import REPO

SAMPLE = REPO / "sample_scenes" / "sample_swing.bvh"
CASE = REPO / "sample_scenes" / "performer"


def run(args, tmp_path):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender_user"))
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300, env=env, cwd=REPO)


def test_main_job_on_the_sample(tmp_path):
    """The README's command 1: the sample reference and its performer case through stage 2."""
    out = tmp_path / "out"
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out", str(out),
               "--masks", str(CASE / "truth.npz"), "--camera", str(CASE / "case.json"),
               "--video", str(CASE / "video.mp4"), "--truth", str(CASE), "--stages", "2"], tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "report.json").read_text())
    assert summary["status"] == "ok"
    ref = summary["figures"]["reference"]
    assert ref["n_frames"] == 120 and ref["n_joints"] == 31
    assert ref["joint_frames_within_limits_fraction"] == 1.0 and ref["joints_visible_fraction"] == 1.0
    arrays = np.load(out / "reference.npz")
    assert arrays["frame_joint_xyz_m"].shape == (120, 31, 3)
    # Standing figure: feet near the floor, head ~1.6-1.8 m up at address.
    z = arrays["frame_joint_xyz_m"][0, :, 2]
    assert z.min() == pytest.approx(0.0, abs=0.12) and 1.4 < z.max() < 1.8
    stage2 = summary["figures"]["stage2"]
    assert stage2["status"] == "ok" and stage2["n_video_frames"] == 40
    assert abs(stage2["median_yaw_deg"] - 15.0) <= 15.0  # the case turned the performer by 15 deg
    assert stage2["mean_abs_correspondence_error_frames"] < 6.0
    assert stage2["motion_contrast"] > 0.2 and summary["warnings"] == []  # the sample matches its reference
    aligned = np.load(out / "alignment.npz")
    assert np.all(np.diff(aligned["correspondence"]) >= 0)  # monotone; holds are admitted (the sample holds too)
    assert len(np.unique(aligned["yaw_deg"])) == 1
    for name in ("result.blend", "reference_skeleton.png", "alignment_overlay.png"):
        assert (out / name).stat().st_size > 0


@pytest.mark.slow
def test_stages_3_and_4_on_the_first_sample_frames(tmp_path):
    out = tmp_path / "out"
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out", str(out),
               "--masks", str(CASE / "truth.npz"), "--camera", str(CASE / "case.json"), "--truth", str(CASE),
               "--max-video-frames", "4", "--workers", "2"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "stage 3: posture candidates 4/4" in res.stdout and "results are in" in res.stdout
    fig = json.loads((out / "report.json").read_text())["figures"]
    assert fig["stages34"]["status"] == "ok" and fig["stage2"]["n_video_frames"] == 4
    assert fig["stages34"]["posture_vs_truth_deg"] < 15.0
    reg = np.load(out / "registration.npz")
    assert reg["per_bone_error_deg"].shape == (4, 31) and np.all(np.diff(reg["correspondence"]) >= 0)
    rows = (out / "posture_error_per_bone.csv").read_text().splitlines()
    assert rows[0].startswith("video_frame,reference_frame,mean_deg,") and len(rows) == 5
    # Stage 3 ran in forked workers; Blender in this process still saves and exports afterwards.
    for name in ("result.blend", "comparison.fbx", "comparison.glb", "error_curve.png", "registration_frames.png"):
        assert (out / name).stat().st_size > 0


def test_reference_only_job(tmp_path):
    out = tmp_path / "out"
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out", str(out),
               "--no-blend"], tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "report.json").read_text())
    assert summary["status"] == "ok" and "stage2" not in summary["figures"]


def test_masks_without_a_camera_are_refused(tmp_path):
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out", str(tmp_path),
               "--masks", str(CASE / "truth.npz"), "--no-blend"], tmp_path)
    assert res.returncode == 2 and "`camera_path` is needed" in res.stderr
    report = json.loads((tmp_path / "report.json").read_text())  # refused before any stage runs
    assert report["status"] == "failed" and "`camera_path` is needed" in report["message"]


def test_bad_reference_exits_non_zero_and_keeps_a_summary(tmp_path):
    out = tmp_path / "out"
    bad = tmp_path / "broken.bvh"
    bad.write_text(SAMPLE.read_text().replace("CHANNELS 3", "CHANNELS 2", 1))
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(bad), "--out", str(out)], tmp_path)
    assert res.returncode == 2
    assert "broken.bvh" in res.stderr and "CHANNELS says 2 channels but lists 3" in res.stderr
    summary = json.loads((out / "report.json").read_text())
    assert summary["status"] == "failed" and "broken.bvh" in summary["message"]


def test_bad_parameter_exits_non_zero(tmp_path):
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out", str(tmp_path),
               "--camera-distance-m", "-1"], tmp_path)
    assert res.returncode == 2
    assert "distance_m" in res.stderr


def test_sample_scene_regenerates_identically(tmp_path):
    res = run([str(REPO / "scripts" / "make_sample_scene.py"), "--out", str(tmp_path), "--no-video"], tmp_path)
    assert res.returncode == 0, res.stderr
    new, old = (tmp_path / "sample_swing.bvh").read_text().split(), SAMPLE.read_text().split()
    assert len(new) == len(old)

    def number(tok):
        try:
            return float(tok)
        except ValueError:
            return None
    pairs = [(number(a), number(b), a, b) for a, b in zip(new, old)]
    assert all(a == b for x, y, a, b in pairs if x is None or y is None)
    # Written with 6 decimals: allow rounding flips ("-0.000000" vs "0.000000", last digit).
    assert max(abs(x - y) for x, y, _, _ in pairs if x is not None and y is not None) < 2e-6


def _static_copy(src, dst):
    """``src`` with every frame replaced by its first: an animation that does not move."""
    lines = src.read_text().splitlines()
    at = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    frames = lines[at + 3:]
    dst.write_text("\n".join(lines[:at + 3] + [frames[0]] * len(frames)) + "\n")
    return dst


def test_a_reference_without_motion_is_refused(tmp_path):
    static = _static_copy(SAMPLE, tmp_path / "static.bvh")
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(static), "--out", str(tmp_path / "o"),
               "--masks", str(CASE / "truth.npz"), "--camera", str(CASE / "case.json"), "--no-blend"], tmp_path)
    assert res.returncode == 2 and "static.bvh" in res.stderr and "does not move" in res.stderr
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["status"] == "failed" and "does not move" in report["message"]


def test_a_one_frame_video_is_refused(tmp_path):
    masks = np.load(CASE / "truth.npz")["silhouettes"][:1]
    np.savez(tmp_path / "one.npz", silhouettes=masks)
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out", str(tmp_path / "o"),
               "--masks", str(tmp_path / "one.npz"), "--camera", str(CASE / "case.json"), "--no-blend"], tmp_path)
    assert res.returncode == 2 and "one.npz" in res.stderr and "at least 2 frames" in res.stderr
    assert json.loads((tmp_path / "o" / "report.json").read_text())["status"] == "failed"


@pytest.mark.slow
def test_paper_timing_and_the_default_both_run(tmp_path):
    """``--paper-timing``: eq. 6 exactly (closed ends, strictly increasing C); the default may hold and start late."""
    outs = {}
    for name, extra in (("paper", ["--paper-timing"]), ("default", [])):
        out = outs[name] = tmp_path / name
        res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out", str(out),
                   "--masks", str(CASE / "truth.npz"), "--camera", str(CASE / "case.json"), "--truth", str(CASE),
                   "--stages", "2", "--no-blend", *extra], tmp_path)
        assert res.returncode == 0, res.stderr
    paper = json.loads((outs["paper"] / "report.json").read_text())
    assert paper["parameters"]["alignment"]["allow_holds"] is False
    assert paper["parameters"]["alignment"]["open_begin"] is False
    c = np.load(outs["paper"] / "alignment.npz")["correspondence"]
    assert c[0] == 0 and c[-1] == 119 and np.all(np.diff(c) > 0)
    default = json.loads((outs["default"] / "report.json").read_text())
    assert default["parameters"]["alignment"]["allow_holds"] is True
    assert len(np.unique(np.load(outs["default"] / "alignment.npz")["yaw_deg"])) == 1  # one T for the clip
    for report in (paper, default):
        assert report["figures"]["stage2"]["mean_abs_correspondence_error_frames"] < 6.0


def test_a_swing_against_a_reference_that_does_not_swing_is_reported(tmp_path, address_only_reference):
    still = address_only_reference
    out = tmp_path / "o"
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(still), "--out", str(out),
               "--masks", str(CASE / "truth.npz"), "--camera", str(CASE / "case.json"), "--stages", "2", "--no-blend"],
              tmp_path)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok"
    assert any("does not match the reference" in w for w in report["warnings"]), report["warnings"]
    assert report["figures"]["stage2"]["motion_contrast"] < 0.12


def test_a_clip_that_hardly_moves_is_not_called_a_mismatch(tmp_path):
    """The sample's first silhouette held for 12 frames (a performer at address, filmed only there): its motion
    contrast is ~0 whatever the reference, so the report says the match cannot be judged, not that it fails."""
    held = np.repeat(np.load(CASE / "truth.npz")["silhouettes"][:1], 12, axis=0)
    masks = tmp_path / "held.npz"
    np.savez_compressed(masks, silhouettes=held)
    out = tmp_path / "o"
    res = run([str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out", str(out),
               "--masks", str(masks), "--camera", str(CASE / "case.json"), "--stages", "2", "--no-blend"], tmp_path)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    stage2 = report["figures"]["stage2"]
    assert stage2["clip_motion"] == 0.0 and stage2["motion_contrast"] < 0.12
    assert any("hardly moves" in w and "cannot be judged" in w for w in report["warnings"]), report["warnings"]
    assert not any("does not match" in w for w in report["warnings"])
