"""The pipeline's mask quality per frame (report "mask_quality", a warning naming the frames) and its second
segmentation pass seeded by the registered body (no clean plate), on the sample performer case."""

import json

import cv2
import numpy as np

from pipeline_jobs import CASE, small_job


def _run(job):
    from sportreg.sportreg_addon.pipeline import run_job
    return run_job(job)


def test_corrupted_masks_are_flagged_and_named(clean_scene, tmp_path):
    truth = np.load(CASE / "truth.npz")["silhouettes"][:12]
    masks = truth.copy()
    for f in (3, 8):  # a blob far from the body (a second person, a ghost), a third of the body's area
        blob = np.zeros(masks.shape[1:], np.uint8)
        cv2.ellipse(blob, (40, 60), (14, 30), 0, 0, 360, 1, -1)
        masks[f] |= blob > 0
    path = tmp_path / "masks.npz"
    np.savez(path, silhouettes=masks)
    out = tmp_path / "out"
    result = _run(small_job(out, masks_path=str(path), max_video_frames=None, video_path=None, last_stage=2,
                            save_blend=False))
    assert result.status == "ok", result.message
    report = json.loads((out / "report.json").read_text())
    quality = report["mask_quality"]
    assert len(quality["render_iou"]) == 12 and quality["judged_against"] == "stage 2 matched reference"
    flagged = set(quality["flagged_frames"])
    assert {3, 8} <= flagged and len(flagged - {3, 8}) <= 1, quality
    assert "far_parts" in quality["reasons"]["3"]
    warning = [w for w in report["warnings"] if "doubtful" in w]
    assert len(warning) == 1 and "masks.npz" in warning[0] and "3" in warning[0] and "8" in warning[0]
    assert "check the masks you gave" in warning[0]  # not "give a clean plate": the user gave the masks
    assert report["stage2_size_search"] == {"searched": True, "why_not": None}


def test_without_a_plate_the_video_is_segmented_again_with_the_registered_body(clean_scene, tmp_path):
    out = tmp_path / "out"
    result = _run(small_job(out, masks_path=None, max_video_frames=None, last_stage=2, save_blend=False))
    assert result.status == "ok", result.message
    report = json.loads((out / "report.json").read_text())
    second = report["segmentation"]["prior_pass"]
    assert second["status"] in ("ok", "multiple_people") and 0 <= second["median_change"] < 0.5
    assert second["rounds"] == 2  # both prior passes ran
    # Masks segmented without a plate look larger than the body (ghosts, halo): no size search on them.
    assert report["stage2_size_search"] == {"searched": False, "why_not": "masks segmented without a clean plate"}
    assert report["figures"]["stage2"]["performer_size_factor"] == 1.0
    first = np.load(out / "masks_first_pass.npz")["silhouettes"]
    final = np.load(out / "masks.npz")["silhouettes"]
    truth = np.load(CASE / "truth.npz")["silhouettes"]
    assert first.shape == final.shape == truth.shape

    def iou(m):
        return np.median((m & truth).sum(axis=(1, 2)) / np.maximum((m | truth).sum(axis=(1, 2)), 1))
    # Measured: 0.71 after the first pass, 0.77 after the second (the sample's performer stays in place; before the
    # held parts were carried, 0.54 and 0.64).
    assert iou(final) >= iou(first) + 0.05 and iou(final) > 0.6, (iou(first), iou(final))
    assert "stage 2 (pass 2)" not in report["timings_s"] and "segmentation prior pass" in report["timings_s"]
    assert len(report["mask_quality"]["render_iou"]) == len(truth)
    # The match is judged once, on the second pass's stage 2 (the first pass's poorer masks do not leave a warning).
    matched = report["figures"]["stage2"]["motion_contrast"] >= 0.12
    assert matched == (not any("does not match" in w for w in report["warnings"])), report["warnings"]
    again = _run(small_job(out, masks_path=None, max_video_frames=None, last_stage=2, save_blend=False))
    assert again.status == "ok" and json.loads((out / "report.json").read_text())["cache"]["segmentation prior pass"] \
        == "reused"
    np.testing.assert_array_equal(np.load(out / "masks.npz")["silhouettes"], final)


def test_after_stage_4_each_frame_is_judged_against_its_posture_or_a_stage3_candidate(clean_scene, tmp_path):
    out = tmp_path / "out"
    result = _run(small_job(out, save_blend=False, export_comparison=False, comparison_video=False))
    assert result.status == "ok", result.message
    report = json.loads((out / "report.json").read_text())
    quality, n_cand = report["mask_quality"], report["frames"]["n_candidates"]
    assert quality["judged_against"] == "performer" and len(quality["render_index"]) == len(n_cand)
    assert all(0 <= i <= n for i, n in zip(quality["render_index"], n_cand))
    # The true masks: every frame explained by its posture or a candidate, none flagged.
    assert quality["flagged_frames"] == [] and min(quality["render_iou"]) >= 0.77, quality
