"""Job lists (core.jobs): parsing with errors naming the file and the job, and runs of the sample's jobs here and on a
Dask LocalCluster of 2 workers with identical results; a bad job fails alone."""

import json
import os
import subprocess
import sys

import pytest

from sportreg.core import jobs
from sportreg.core.errors import InputFileError
from sportreg_paths import REPO

CASE = REPO / "sample_scenes" / "performer"
SAMPLE_JOBS = f"""
[defaults]
reference = "{REPO / 'sample_scenes' / 'sample_swing.bvh'}"
masks = "{CASE / 'truth.npz'}"
camera = "{CASE / 'case.json'}"
truth = "{CASE}"
max_video_frames = 2
no_blend = true
no_export = true

[[job]]
name = "frames2"

[[job]]
name = "stage2_k2"
k = 2.0
stages = 2

[[job]]
name = "missing_reference"
reference = "missing.bvh"
"""


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_toml_list_takes_defaults_and_resolves_paths(tmp_path):
    path = write(tmp_path, "jobs.toml", """
[defaults]
camera = "cams/case.json"
max_video_frames = 8
no_blend = true

[[job]]
name = "swing1"
reference = "expert.bvh"
image_size = [160, 120]

[[job]]
reference = "/data/expert.bvh"
out = "elsewhere/two"
no_blend = false
k = 2
""")
    first, second = jobs.parse_job_list(path, tmp_path / "runs")
    assert first.name == "swing1" and first.output_dir == str((tmp_path / "runs" / "swing1").resolve())
    assert first.option("reference") == str(tmp_path / "expert.bvh")
    assert first.option("camera") == str(tmp_path / "cams" / "case.json")
    assert first.option("workers") == jobs.JOB_WORKERS  # parallelism across jobs, one stage-3 process each
    argv = first.argv()
    assert argv[argv.index("--image-size") + 1:argv.index("--image-size") + 3] == ["160", "120"]
    assert "--no-blend" in argv and argv[argv.index("--max-video-frames") + 1] == "8"
    assert argv[-2:] == ["--out", first.output_dir]
    assert second.name == "job02" and second.output_dir.endswith("elsewhere/two")
    assert "--no-blend" not in second.argv() and second.option("k") == 2


def test_a_csv_list_gives_the_same_jobs_as_toml(tmp_path):
    toml = write(tmp_path, "jobs.toml", """
[[job]]
name = "a"
reference = "r.bvh"
k = 1.5
no_export = true
image_size = [320, 240]
""")
    csv = write(tmp_path, "jobs.csv", "name,reference,k,no_export,image_size,video\na,r.bvh,1.5,yes,320x240,\n\n")
    assert jobs.parse_job_list(csv, tmp_path) == [
        jobs.JobSpec(**{**vars(j), "source": str(csv)}) for j in jobs.parse_job_list(toml, tmp_path)]


@pytest.mark.parametrize("name, text, message", [
    ("jobs.toml", '[[job]]\nname = "a"\nreference = "r.bvh"\nmax_frames = 3\n',
     r"\[\[job\]\] 1 \(a\): unknown setting `max_frames`"),
    ("jobs.toml", '[[job]]\nreference = "r.bvh"\nstages = "4"\n', r"\(job01\): `stages` must be a whole number"),
    ("jobs.toml", '[[job]]\nname = "a"\nvideo = "v.mp4"\n', r"\(a\): no `reference`"),
    ("jobs.toml", '[[job]]\nname = "a"\nreference = "r"\n[[job]]\nname = "a"\nreference = "r"\n',
     "the name 'a' is taken"),
    ("jobs.toml", '[[job]]\nname = "a"\nreference = "r"\nout = "x"\n[[job]]\nname = "b"\nreference = "r"\nout = "x"\n',
     "as job 'a' does: each job needs its own folder"),
    ("jobs.toml", '[[job]]\nname = "../up"\nreference = "r"\n', "`name` must be letters"),
    ("jobs.toml", '[defaults]\nname = "a"\n[[job]]\nreference = "r"\n', r"\[defaults\]: `name` is set per job"),
    ("jobs.toml", '[jobs]\nreference = "r"\n', "unknown table or key `jobs`"),
    ("jobs.toml", '[[job]\nreference = "r"\n', "not valid TOML"),
    ("jobs.toml", '[defaults]\nk = 2\n', "holds no job"),
    ("jobs.csv", "name,reference,frames\na,r.bvh,3\n", "unknown column `frames`"),
    ("jobs.csv", "name,reference,max_video_frames\na,r.bvh,three\n", "line 2: `max_video_frames` must be a whole"),
    ("jobs.csv", "name,reference,no_blend\na,r.bvh,maybe\n", "line 2: `no_blend` must be true or false"),
    ("jobs.csv", "name,reference\na,r.bvh,extra\n", "line 2: more cells than the header"),
    ("jobs.json", "{}", "a .toml or a .csv file"),
])
def test_job_list_errors_name_the_file_and_the_job(tmp_path, name, text, message):
    path = write(tmp_path, name, text)
    with pytest.raises(InputFileError, match=message) as err:
        jobs.parse_job_list(path, tmp_path / "out")
    assert str(path) in str(err.value)


def test_a_missing_job_list_is_named(tmp_path):
    with pytest.raises(InputFileError, match="missing.toml: cannot read the job list"):
        jobs.parse_job_list(tmp_path / "missing.toml", tmp_path)


def _batch(args, tmp_path):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender_user"))
    return subprocess.run([sys.executable, str(REPO / "scripts" / "sportreg_batch.py"), *args], capture_output=True,
                          text=True, timeout=600, env=env, cwd=REPO)


def test_job_options_beside_a_job_list_are_refused(tmp_path):
    res = _batch(["--jobs", str(tmp_path / "jobs.toml"), "--out", str(tmp_path), "--k", "2"], tmp_path)
    assert res.returncode == 2 and "with --jobs, set --k per job" in res.stderr


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """The sample's job list through the batch CLI, 2 jobs at a time on this machine."""
    tmp = tmp_path_factory.mktemp("jobs_local")
    path = write(tmp, "jobs.toml", SAMPLE_JOBS)
    res = _batch(["--jobs", str(path), "--out", str(tmp / "out"), "--workers", "2"], tmp)
    return path, tmp / "out", res


def test_a_job_list_runs_every_job_and_a_bad_one_fails_alone(local_run):
    _, out, res = local_run
    assert res.returncode == 2, res.stderr  # one job failed
    assert "[sportreg] jobs: 0 done, 0 failed, 3 left" in res.stdout
    assert "[sportreg] jobs: 2 done, 1 failed, 0 left" in res.stdout and "left, about " in res.stdout
    summary = json.loads((out / jobs.SUMMARY_JSON).read_text())
    assert summary["counts"] == {"ok": 2, "failed": 1, "interrupted": 0, "pending": 0}
    by_name = {j["name"]: j for j in summary["jobs"]}
    assert [j["name"] for j in summary["jobs"]] == ["frames2", "stage2_k2", "missing_reference"]
    bad = by_name["missing_reference"]
    assert bad["status"] == "failed" and bad["exit_code"] == 2 and "missing.bvh: reference file not found" in bad[
        "message"] and bad["failed_stage"] == "import reference"
    ok = by_name["frames2"]
    assert ok["status"] == "ok" and ok["n_video_frames"] == 2 and ok["posture_vs_truth_deg"] < 15.0
    assert 1.0 < ok["cpu_s"] < 4 * ok["wall_s"]  # the job's own process (bpy import alone takes ~0.5 s)
    assert by_name["stage2_k2"]["mean_posture_error_deg"] is None  # stopped after stage 2
    rows = (out / jobs.SUMMARY_CSV).read_text().splitlines()
    assert rows[0].startswith("name,status,exit_code,wall_s,cpu_s,") and len(rows) == 4
    assert "stage 3: posture candidates 2/2" in (out / "frames2" / jobs.JOB_LOG).read_text()
    report = json.loads((out / "frames2" / "report.json").read_text())
    assert report["parameters"]["registration"]["n_workers"] == jobs.JOB_WORKERS


def test_the_same_jobs_on_a_dask_local_cluster_give_identical_results(local_run, tmp_path):
    pytest.importorskip("distributed")
    from bench_jobs import result_differences
    from sportreg.core.executors import local_cluster
    path, local_out, _ = local_run
    # The cluster: 2 worker processes, 1 thread each (local_cluster adds the sportreg preload).
    with local_cluster(2) as cluster:
        outcomes = jobs.run_job_list(jobs.parse_job_list(path, tmp_path / "out"), tmp_path / "out", 2,
                                     cluster.scheduler_address)
    assert [o.status for o in outcomes] == ["ok", "ok", "failed"]
    assert "reference file not found" in outcomes[2].message
    for name in ("frames2", "stage2_k2"):
        assert result_differences(local_out / name, tmp_path / "out" / name) == []
    assert (local_out / "frames2" / "registration.npz").exists()  # the comparison covered stage 3's arrays


def test_a_job_whose_dask_worker_is_killed_is_rerun_and_gives_the_same_results(local_run, tmp_path):
    pytest.importorskip("distributed")
    from bench_jobs import kill_a_worker_mid_run, result_differences
    from sportreg.core.executors import local_cluster
    path, local_out, _ = local_run
    job = [j for j in jobs.parse_job_list(path, tmp_path / "out") if j.name == "frames2"]
    with local_cluster(2) as cluster:
        outcomes, killed, _ = kill_a_worker_mid_run(
            cluster, tmp_path / "out", lambda: jobs.run_job_list(job, tmp_path / "out", 2, cluster.scheduler_address),
            timeout_s=300)
    assert killed == "frames2" and [o.status for o in outcomes] == ["ok"]
    log = (tmp_path / "out" / "frames2" / jobs.JOB_LOG).read_text()
    assert log.count("=== ") == 2  # the killed attempt and the rerun, which resumed from the cache
    assert json.loads((tmp_path / "out" / "frames2" / "report.json").read_text())["cache"]["stage2"] == "reused"
    assert result_differences(local_out / "frames2", tmp_path / "out" / "frames2") == []
