"""The pipeline without a camera file: the camera solved from the sample's masks and the reference (report.json
``camera``, the warning), the user's field of view as its prior, and the fallback to the guess when the clip has no
still phase."""

import json

from pipeline_jobs import CASE, small_job


def run(job):
    from sportreg.sportreg_addon.pipeline import run_job
    return run_job(job)


def report(out):
    return json.loads((out / "report.json").read_text())


def test_no_camera_file_runs_the_solve_and_says_how_well_it_did(clean_scene, tmp_path):
    from sportreg.core.camera.pinhole import load_camera_json
    true_fx = load_camera_json(CASE / "case.json").fx_px
    out = tmp_path / "out"
    result = run(small_job(out, camera_path=None, max_video_frames=None, last_stage=2, save_blend=False))
    assert result.status == "ok", result.message
    saved = report(out)
    cam = saved["camera"]
    assert cam["source"] == "solved" and cam["estimated"] is True and cam["solve"]["status"] == "ok"
    for key in ("focal_px", "fov_x_deg", "height_m", "tilt_deg", "focal_rel_uncertainty", "height_uncertainty_m"):
        assert isinstance(cam[key], float), key
    # The sample's performer is not the reference (6.8 deg apart on average): the best focal length is 9% off the
    # true 440 px, but 0.67x to 1.5x of it fit within the noise: poorly determined, and said so.
    assert abs(cam["focal_px"] / true_fx - 1) <= 0.15, (cam["focal_px"], true_fx)
    assert cam["focal_determined"] is False and cam["focal_rel_uncertainty"] >= 0.4
    lo, hi = cam["focal_range_px"]
    assert lo <= cam["focal_px"] <= hi
    assert any("camera solved from" in w and "poorly determined" in w for w in saved["warnings"]), saved["warnings"]
    # Stage 2 searches T's yaw around the solve's best (the camera may stand on any side of the performer), and fits
    # the masks under the solved camera (measured 0.27; 0.53 under the 60 deg guess).
    assert cam["stage2_initial_yaw_deg"] == saved["parameters"]["alignment"]["initial_yaw_deg"]
    assert saved["figures"]["stage2"]["mean_cost"] < 0.4
    assert saved["cache"]["camera_solve"] == "computed"
    assert run(small_job(out, camera_path=None, max_video_frames=None, last_stage=2, save_blend=False)).status == "ok"
    assert report(out)["cache"]["camera_solve"] == "reused" and report(out)["camera"]["focal_px"] == cam["focal_px"]


def test_the_users_field_of_view_is_the_prior(clean_scene, tmp_path):
    from sportreg.core.camera.pinhole import load_camera_json
    true_fx = load_camera_json(CASE / "case.json").fx_px  # a 40.0 deg horizontal field of view
    out = tmp_path / "out"
    result = run(small_job(out, camera_path=None, max_video_frames=None, last_stage=2, save_blend=False,
                           camera_fov_deg=40.0))
    assert result.status == "ok", result.message
    saved = report(out)
    cam = saved["camera"]
    assert cam["source"] == "solved" and cam["estimated"] is True and cam["solve"]["status"] == "ok"
    assert cam["solve"]["prior"]["source"] == "a horizontal field of view of 40 deg given"
    for key in ("focal_px", "fov_x_deg", "height_m", "tilt_deg", "focal_rel_uncertainty", "height_uncertainty_m"):
        assert isinstance(cam[key], float), key
    assert abs(cam["focal_px"] / true_fx - 1) <= 0.05 and abs(cam["fov_x_deg"] - 40.0) < 2.0
    lo, hi = cam["focal_range_px"]
    assert lo <= cam["focal_px"] <= hi
    assert any("camera solved from" in w and "+-" in w and "prior" in w for w in saved["warnings"]), saved["warnings"]
    # Stage 2 finds the reference under the solved camera (measured 0.29; 0.89 when the camera stood where the
    # reference does instead of where it sees the feet there).
    assert saved["figures"]["stage2"]["mean_cost"] < 0.4


def test_a_clip_with_no_still_phase_falls_back_to_the_guess(clean_scene, tmp_path):
    from sportreg.core.camera.solve import CameraSolveParams
    out = tmp_path / "out"
    # No frame changes by less than 0.1% from its neighbours: no still phase.
    result = run(small_job(out, camera_path=None, max_video_frames=None, last_stage=2, save_blend=False,
                           camera_solve=CameraSolveParams(still_change_max=0.001)))
    assert result.status == "ok", result.message
    saved = report(out)
    assert saved["camera"]["solve"]["status"] == "no_still_phase"
    assert saved["camera"]["source"] == "estimated from the image size" and saved["camera"]["fov_x_deg"] == 60.0
    assert any("could not be solved (no_still_phase" in w and "60 deg" in w for w in saved["warnings"])
