"""The stage cache, through the batch as users run it: a run killed in stage 3 resumes at the next frame
and ends with the arrays of an uninterrupted run; changed parameters recompute only what depends on them."""

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from sportreg_paths import REPO

SAMPLE = REPO / "sample_scenes" / "sample_swing.bvh"
CASE = REPO / "sample_scenes" / "performer"
N_FRAMES = 3
CONFIG = """\
[registration]
n_candidates = 3
[registration.bp]
n_particles = 16
n_iterations = 4
"""


def command(out, config):
    return [sys.executable, str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE), "--out",
            str(out), "--masks", str(CASE / "truth.npz"), "--camera", str(CASE / "case.json"),
            "--max-video-frames", str(N_FRAMES), "--workers", "1", "--no-blend", "--no-export", "--config",
            str(config)]


def env(tmp_path):
    return dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender_user"))


def batch(out, config, tmp_path):
    res = subprocess.run(command(out, config), capture_output=True, text=True, timeout=300, env=env(tmp_path),
                         cwd=REPO)
    assert res.returncode == 0, res.stderr
    return json.loads((out / "report.json").read_text())


def registration(out):
    with np.load(out / "registration.npz") as data:
        return {k: data[k] for k in data.files}


@pytest.mark.slow
def test_killed_run_resumes_and_matches_an_uninterrupted_run(tmp_path):
    config = tmp_path / "small.toml"
    config.write_text(CONFIG)
    whole = batch(tmp_path / "whole", config, tmp_path)
    assert whole["cache"] == {"stage2": "computed", "stage3": f"0 of {N_FRAMES} frames reused"}

    out = tmp_path / "killed"
    proc = subprocess.Popen(command(out, config), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=env(tmp_path), cwd=REPO, start_new_session=True)
    try:
        for line in proc.stdout:
            if f"stage 3: posture candidates 1/{N_FRAMES}" in line:
                os.killpg(proc.pid, signal.SIGKILL)  # mid stage 3, like a power cut: no clean-up runs
                break
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "registration.npz").exists()
    frames = sorted((out / "cache").glob("stage3-*/frame_*.npz"))
    assert 1 <= len(frames) < N_FRAMES
    for f in frames:  # whatever is under a result name is complete
        np.load(f)["__meta__"]

    resumed = batch(out, config, tmp_path)
    assert resumed["cache"]["stage2"] == "reused"
    assert resumed["cache"]["stage3"] == f"{len(frames)} of {N_FRAMES} frames reused"
    a, b = registration(tmp_path / "whole"), registration(out)
    assert a.keys() == b.keys()
    for k in a:
        if a[k].dtype.kind == "f":  # a CI run under load once differed by 3e-15 deg (docs/experiments.md)
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-9, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)

    # A stage-4 parameter: stage 3 is kept whole. A stage-3 parameter: stage 2 is kept, stage 3 recomputed.
    config.write_text(CONFIG.replace("n_candidates = 3", "n_candidates = 3\nsmoothness_per_deg = 0.5"))
    stage4 = batch(out, config, tmp_path)
    assert stage4["cache"] == {"stage2": "reused", "stage3": f"{N_FRAMES} of {N_FRAMES} frames reused"}
    assert stage4["parameters"]["registration"]["smoothness_per_deg"] == 0.5
    config.write_text(CONFIG.replace("n_iterations = 4", "n_iterations = 2"))
    stage3 = batch(out, config, tmp_path)
    assert stage3["cache"] == {"stage2": "reused", "stage3": f"0 of {N_FRAMES} frames reused"}

    # The body model (MPFB2 by default) is part of stage 2's key: the mannequin, set in the config, recomputes
    # stages 2 and 3; --body on the command line wins over the config and finds the MPFB2 entries again.
    assert stage3["body_model"]["name"] == "mpfb2_solver"
    config.write_text('body_model = "mannequin"\n' + CONFIG.replace("n_iterations = 4", "n_iterations = 2"))
    other_body = batch(out, config, tmp_path)
    assert other_body["cache"] == {"stage2": "computed", "stage3": f"0 of {N_FRAMES} frames reused"}
    assert other_body["body_model"]["name"] == other_body["parameters"]["body_model"] == "mannequin"
    res = subprocess.run(command(out, config) + ["--body", "mpfb2_solver"], capture_output=True, text=True,
                         timeout=300, env=env(tmp_path), cwd=REPO)
    assert res.returncode == 0, res.stderr
    again = json.loads((out / "report.json").read_text())
    assert again["body_model"]["name"] == "mpfb2_solver"
    assert again["cache"] == {"stage2": "reused", "stage3": f"{N_FRAMES} of {N_FRAMES} frames reused"}


def test_unknown_config_setting_is_refused(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("[registration.bp]\nn_particle = 3\n")
    res = subprocess.run(command(tmp_path / "out", config), capture_output=True, text=True, timeout=120,
                         env=env(tmp_path), cwd=REPO)
    assert res.returncode == 2
    assert "bad.toml" in res.stderr and "`registration.bp.n_particle`" in res.stderr


def test_ctrl_c_in_stage_3_workers_reports_and_exits_130(tmp_path):
    config = tmp_path / "small.toml"
    config.write_text(CONFIG)
    out = tmp_path / "out"
    cmd = command(out, config)
    cmd[cmd.index("--workers") + 1] = "2"
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(tmp_path),
                            cwd=REPO, start_new_session=True)
    for line in proc.stdout:
        if f"stage 3: posture candidates 1/{N_FRAMES}" in line:
            os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends to the job's processes
            break
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "run the same command again to resume" in err, err[-3000:]
    assert "Traceback" not in err
    saved = json.loads((out / "report.json").read_text())
    assert saved["status"] == "interrupted" and "stage 3" in saved["failed_stage"]
    assert list((out / "cache").glob("stage3-*/frame_*.npz"))
