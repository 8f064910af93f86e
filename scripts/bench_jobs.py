"""Benchmark of job lists: 8 short jobs of the sample with 1 and 2 local workers and on a Dask LocalCluster of 2,
then the same list on a fresh LocalCluster with one worker killed mid-run.

``python scripts/bench_jobs.py --json PATH [--keep DIR]``. Each job uses 1 stage-3 process (a list's parallelism is
across jobs) and a fresh output folder (no cache shared between the runs). Targets: ``speedup_2_workers`` (1 worker
over 2) >= 1.7, ``dask_overhead_ratio`` (Dask over the process pool, 2 workers) <= 1.1, and after the kill every job
ok with results equal to the clean run's (``killed_worker_results_equal``). The Dask walls are of the job list only;
starting the LocalCluster is ``dask_cluster_start_s``. Wall times on a shared machine depend on its other work: the
load average and the CPU time of the jobs' processes (``runs``) are reported beside them.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import REPO, load_sportreg  # noqa: E402

CASE = REPO / "sample_scenes" / "performer"


def job_list_text(variants):
    """The job list of the sample's variants (video frames, k); by default 8: 4-7 frames x k 1.5 / 2.0, about
    20-35 s each with one stage-3 process here."""
    head = (f'[defaults]\nreference = "{REPO / "sample_scenes" / "sample_swing.bvh"}"\n'
            f'masks = "{CASE / "truth.npz"}"\ncamera = "{CASE / "case.json"}"\nvideo = "{CASE / "video.mp4"}"\n'
            f'truth = "{CASE}"\n')
    return head + "".join(f'\n[[job]]\nname = "f{frames}_k{k:g}"\nmax_video_frames = {frames}\nk = {k}\n'
                          for frames, k in variants)


def result_differences(out_a, out_b):
    """Where two runs of one job differ: report.json's status and figures (timings aside) and every array of
    alignment.npz / registration.npz, compared exactly. An empty list: the same results."""
    diffs = []

    def figures(out):
        report = json.loads((Path(out) / "report.json").read_text())
        for section in report["figures"].values():
            section.pop("timings_s", None)
        return report["status"], report["figures"]
    if figures(out_a) != figures(out_b):
        diffs.append("report.json figures")
    for name in ("alignment.npz", "registration.npz"):
        pa, pb = Path(out_a) / name, Path(out_b) / name
        if pa.exists() != pb.exists():
            diffs.append(f"{name} in one run only")
        elif pa.exists():
            a, b = np.load(pa), np.load(pb)
            diffs += [f"{name}:{k}" for k in sorted(set(a.files) | set(b.files))
                      if k not in a.files or k not in b.files
                      or not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind in "fc")]
    return diffs


def _run(jobs_mod, list_path, root, n_workers, scheduler=None, figures=None, label=None):
    """(wall s, outcomes by name) of one run of the list; ``figures[label]`` gets its CPU time and load."""
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    outcomes = jobs_mod.run_job_list(jobs_mod.parse_job_list(list_path, root), root, n_workers, scheduler,
                                     lambda text: print(f"[bench_jobs] {text}", flush=True))
    wall = time.perf_counter() - t0
    if figures is not None:
        figures[label] = {"jobs_cpu_s": round(sum(o.cpu_s or 0.0 for o in outcomes), 1),
                          "load_average_1min_before": round(load, 2), "wall_s": round(wall, 2)}
    return wall, {o.name: o for o in outcomes}


def kill_a_worker_mid_run(cluster, root, run, timeout_s=600):
    """Runs ``run()`` (a job list on ``cluster``) in a thread and SIGKILLs the Dask worker process running the first
    job that reaches stage 3 (its log says so). Returns (outcomes of ``run``, the job's name or None, the pid)."""
    import distributed
    result, box = {}, {}
    thread = threading.Thread(target=lambda: box.setdefault("value", run()), daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout_s
    with distributed.Client(cluster) as client:
        while thread.is_alive() and time.monotonic() < deadline and "job" not in result:
            for log in Path(root).glob("*/job.log"):
                if "stage 3: posture candidates 1/" in log.read_text(errors="replace"):
                    busy = {w: keys for w, keys in client.processing().items() if keys}
                    pids = client.run(os.getpid)
                    for worker, keys in busy.items():
                        if any(log.parent.name in str(k) for k in keys):
                            os.kill(pids[worker], signal.SIGKILL)
                            result.update(job=log.parent.name, pid=pids[worker])
                            break
                    break
            time.sleep(0.2)
    thread.join(timeout=max(deadline - time.monotonic(), 1.0))
    return box.get("value"), result.get("job"), result.get("pid")


def _commit():
    res = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=REPO)
    return res.stdout.strip() or None


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=None, help="write the figures here")
    p.add_argument("--keep", default=None, help="keep the runs' output folders here (default: a temporary folder)")
    p.add_argument("--frames", type=int, nargs="+", default=[4, 5, 6, 7], help="video frames of the variants")
    p.add_argument("--k", type=float, nargs="+", default=[1.5, 2.0], help="window factors k of the variants")
    args = p.parse_args(argv)
    variants = [(frames, k) for frames in args.frames for k in args.k]
    load_sportreg()
    from sportreg.core import jobs
    from sportreg.core.executors import local_cluster
    figures = {"n_jobs": len(variants), "n_cpus": os.cpu_count(), "load_average_1min_start": os.getloadavg()[0],
               "commit": _commit()}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.keep or tmp)
        base.mkdir(parents=True, exist_ok=True)
        list_path = base / "bench_jobs.toml"
        list_path.write_text(job_list_text(variants))
        runs = figures.setdefault("runs", {})
        wall_1, out_1 = _run(jobs, list_path, base / "pool1", 1, None, runs, "pool1")
        wall_2, out_2 = _run(jobs, list_path, base / "pool2", 2, None, runs, "pool2")
        t0 = time.perf_counter()
        with local_cluster(2) as cluster:
            figures["dask_cluster_start_s"] = round(time.perf_counter() - t0, 2)
            wall_d, out_d = _run(jobs, list_path, base / "dask2", 2, cluster.scheduler_address, runs, "dask2")
        with local_cluster(2) as cluster:
            out_k, killed, pid = kill_a_worker_mid_run(
                cluster, base / "killed", lambda: _run(jobs, list_path, base / "killed", 2, cluster.scheduler_address)[1])
        outs = {"pool1": out_1, "pool2": out_2, "dask2": out_d, "killed": out_k or {}}
        figures["all_ok"] = {k: len(v) == len(variants) and all(o.status == "ok" for o in v.values())
                             for k, v in outs.items()}
        same = {k: all(not result_differences(out_2[n].output_dir, o.output_dir) for n, o in v.items())
                for k, v in outs.items() if k != "pool2" and figures["all_ok"][k]}
        figures.update(
            wall_1_worker_s=round(wall_1, 2), wall_2_workers_s=round(wall_2, 2), wall_dask_2_workers_s=round(wall_d, 2),
            speedup_2_workers=round(wall_1 / wall_2, 3), dask_overhead_ratio=round(wall_d / wall_2, 3),
            results_equal_to_pool2=same, job_wall_s={n: o.wall_s for n, o in out_1.items()},
            killed_worker_job=killed, killed_worker_pid=pid,
            killed_worker_job_attempts=(Path(out_k[killed].output_dir, jobs.JOB_LOG).read_text().count("\n=== ") + 1
                                        if out_k and killed else None),
            killed_worker_results_equal=bool(killed and figures["all_ok"]["killed"] and same.get("killed")),
            load_average_1min_end=os.getloadavg()[0])
    for k, v in figures.items():
        print(f"[bench_jobs] {k}: {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
