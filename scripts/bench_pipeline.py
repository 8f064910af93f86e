"""Benchmark of the main job's time: the sample end to end through the batch, fresh and from the cache,
and stage 3 with 1 and 2 worker processes (wall and CPU time, the machine's load beside them).

Target: ``./scripts/run_sample.sh`` (40 frames, 2 workers) <= 3 min on the 2-core development machine.
CPU seconds are reported because the wall time on a shared machine depends on the other jobs.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import REPO  # noqa: E402

CASE = REPO / "sample_scenes" / "performer"


def _timed(cmd):
    """(wall s, CPU s of the children) of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise SystemExit(f"failed: {' '.join(cmd)}\n{res.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def batch(out, frames, workers, extra=()):
    cmd = [sys.executable, str(REPO / "scripts" / "sportreg_batch.py"), "--reference",
           str(REPO / "sample_scenes" / "sample_swing.bvh"), "--out", str(out), "--masks", str(CASE / "truth.npz"),
           "--camera", str(CASE / "case.json"), "--video", str(CASE / "video.mp4"), "--workers", str(workers)]
    if frames is not None:
        cmd += ["--max-video-frames", str(frames)]
    return _timed(cmd + list(extra))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=None, help="video frames (default: all 40, as run_sample.sh)")
    p.add_argument("--stage3-frames", type=int, default=4, help="frames for the 1-vs-2-worker comparison")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    figures = {"load_average_1min_start": os.getloadavg()[0], "n_cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "sample"
        wall, cpu = batch(out, args.frames, 2)
        report = json.loads((out / "report.json").read_text())
        figures["end_to_end"] = {"video_frames": len(report["epsilon_deg"]), "wall_s": wall, "cpu_s": cpu,
                                 "stage3_wall_s": report["timings_s"]["stages 3-4"]}
        wall, cpu = batch(out, args.frames, 2)
        figures["end_to_end_cached"] = {"wall_s": wall, "cpu_s": cpu}
        for workers in (1, 2):
            wall, cpu = batch(Path(tmp) / f"w{workers}", args.stage3_frames, workers,
                              ["--no-blend", "--no-export", "--no-cache"])
            rep = json.loads((Path(tmp) / f"w{workers}" / "report.json").read_text())
            figures[f"stage3_workers_{workers}"] = {
                "per_frame_wall_s": rep["timings_s"]["stages 3-4"] / args.stage3_frames,
                "job_cpu_s": cpu, "job_wall_s": wall}
    figures["load_average_1min_end"] = os.getloadavg()[0]
    e2e = figures["end_to_end"]
    print(f"end to end, {e2e['video_frames']} frames, 2 workers: {e2e['wall_s']:.0f} s wall, {e2e['cpu_s']:.0f} s CPU "
          f"(target <= 180 s wall); from the cache {figures['end_to_end_cached']['wall_s']:.1f} s")
    for w in (1, 2):
        s = figures[f"stage3_workers_{w}"]
        print(f"stage 3, {w} worker(s): {s['per_frame_wall_s']:.1f} s per frame wall, job CPU {s['job_cpu_s']:.0f} s")
    print(f"load average {figures['load_average_1min_start']:.1f} -> {figures['load_average_1min_end']:.1f} "
          f"on {figures['n_cpus']} CPUs")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
