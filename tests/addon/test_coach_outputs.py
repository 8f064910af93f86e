"""The coach's outputs of a run (sportreg_addon/coach_outputs.py) on hand-made registrations: a motion without
the asked phases gets a warning and no times; the phase table, the CSVs and the report sections agree."""

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest

from sportreg.core.job import PhaseSettings, RegistrationJob
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing


def _run(tmp_path, **phases):
    from sportreg.sportreg_addon.pipeline import _Run
    return _Run(RegistrationJob("ref.bvh", str(tmp_path), phases=PhaseSettings(**phases)), None)


def _registration(n_video=20):
    skel = cmu_like_skeleton()
    motion = procedural_swing(skel, 60)
    corr = np.round(np.linspace(10, 59, n_video)).astype(int)  # the clip starts late, at reference frame 10
    per_bone = np.full((n_video, skel.n_joints), np.nan)
    per_bone[:, skel.index("LeftArm")] = np.linspace(1, 20, n_video)
    per_bone[:, skel.index("RightLeg")] = 3.0
    band = np.where(np.isfinite(per_bone), 5.0, np.nan)
    reg = {"correspondence": corr, "per_bone": per_bone, "band": band, "performer": motion.select(corr)}
    return SimpleNamespace(skeleton=skel, postures=motion), reg, motion.select(corr)


def test_no_detectable_phase_warns_and_invents_no_time(tmp_path):
    from sportreg.sportreg_addon.coach_outputs import coach_outputs
    ref, reg, matched = _registration()
    run = _run(tmp_path, motion="pitch")  # the sample's golf-like swing has no leg lift
    shown = coach_outputs(run, ref, reg, matched, np.ones(20, bool))
    phases = run.report["phases"]
    assert phases["status"] == "no_phase" and phases["events"] == [] and shown["phase_events"] == []
    assert len(run.report["warnings"]) == 1 and "no phase found (pitch)" in run.report["warnings"][0]
    assert "No phase times" in run.report["warnings"][0]
    assert run.report["phase_differences"] == {} and not (tmp_path / "phase_table.png").exists()
    rows = list(csv.DictReader((tmp_path / "phase_differences.csv").open()))
    assert rows == []
    # The joint angles are there all the same; performer = expert here, so every difference is 0.
    angles = list(csv.DictReader((tmp_path / "joint_angles.csv").open()))
    assert len(angles) == 20 and float(angles[5]["difference.left_hip.flexion_deg"]) == 0.0


def test_user_events_map_through_c_and_fill_the_table(tmp_path):
    import cv2
    from sportreg.sportreg_addon.coach_outputs import coach_outputs
    ref, reg, matched = _registration()
    run = _run(tmp_path, motion="generic", event_frames={"top": 30.0, "before_clip": 2.0})
    valid = np.ones(20, bool)
    valid[3] = False  # a skipped frame: no measured performer angles there
    coach_outputs(run, ref, reg, matched, valid)
    events = {e["name"]: e for e in run.report["phases"]["events"]}
    c = reg["correspondence"]
    assert events["top"]["video_frame"] == int(np.nonzero(c >= 30)[0][0])
    assert events["before_clip"]["video_frame"] is None and "before_clip" in run.report["phases"]["message"]
    top = run.report["phase_differences"]["top"]
    v = events["top"]["video_frame"]
    arm = top["bones"]["LeftArm"]
    assert arm["error_deg"] == pytest.approx(reg["per_bone"][v, ref.skeleton.index("LeftArm")])
    assert arm["within_noise"] is (arm["window_mean_error_deg"] < 5.0)
    assert top["bones"]["RightLeg"]["within_noise"] is True  # 3 deg inside a 5 deg band
    assert set(top["bones"]) == {"LeftArm", "RightLeg"}
    angles = list(csv.DictReader((tmp_path / "joint_angles.csv").open()))
    assert angles[3]["performer.left_knee.flexion_deg"] == "" and angles[3]["expert.left_knee.flexion_deg"] != ""
    img = cv2.imread(str(tmp_path / "phase_table.png"))
    assert img is not None and img.shape[1] > 130
    json.dumps(run.report)  # the sections are plain JSON


def test_a_user_event_beyond_the_reference_fails_before_any_stage(tmp_path):
    import bpy
    from pipeline_jobs import small_job
    from sportreg.sportreg_addon.pipeline import run_job
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = run_job(small_job(tmp_path, phases=PhaseSettings(event_frames={"top": 5000})))
    assert result.status == "failed" and "phases.event_frames.top" in result.message
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["failed_stage"] == "import reference"
