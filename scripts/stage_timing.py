"""Stages 2-4 of the product timed on several clips back to back and repeated: a per-frame cost to compare between
clips that the machine's load does not decide.

Two clips timed minutes apart on a shared machine also time what else ran meanwhile: on the 2-core machine the same
40-frame 320x240 clip's stages 3-4 took 86 s in one run and 142 s in another, and past ratios of the 1920x1080 clip
over it ranged 0.60-1.66 with the same code. Here every clip's job runs ``repeats`` times, the clips alternated
A B, B A, A B, ...: a load that drifts over the runs falls on both clips alike, and the median over the repeats drops
a run that a burst of load hit.

Per run: the report's "stage 2" + "stages 3-4" per video frame, in wall seconds (``timings_s``) and in CPU seconds
(``cpu_timings_s``: the main process and stage 3's worker processes). Each run starts in a fresh output folder that
holds the clip's segmentation from a first, untimed run (``last_stage`` 2, the ``seed``): segmentation is not part
of the figure, and stages 2-4 are checked to have been computed, not read from the cache.
"""

import json
import os
import shutil
from pathlib import Path

import numpy as np

TIMED_STAGES = ("stage 2", "stages 3-4")


def abba_order(names, repeats):
    """(repeat, name) in run order: the names as given, then reversed, and so on for ``repeats`` rounds."""
    if repeats < 1:
        raise ValueError(f"`repeats` must be >= 1, got {repeats}.")
    names = list(names)
    return [(r, n) for r in range(repeats) for n in (names if r % 2 == 0 else names[::-1])]


def per_frame_figures(report):
    """A run's seconds per video frame (a report.json dict): wall and CPU of each timed stage and of their sum."""
    n = report["video"]["n_frames_used"]
    wall, cpu = report["timings_s"], report.get("cpu_timings_s", {})
    fig = {}
    for stage in TIMED_STAGES:
        key = stage.replace(" ", "_").replace("-", "_")
        fig[f"{key}_wall_s"] = wall.get(stage, 0.0) / n
        fig[f"{key}_cpu_s"] = cpu[stage] / n if stage in cpu else None
    fig["wall_s"] = sum(wall.get(s, 0.0) for s in TIMED_STAGES) / n
    fig["cpu_s"] = sum(cpu[s] for s in TIMED_STAGES) / n if all(s in cpu for s in TIMED_STAGES) else None
    return fig


def summarise(runs):
    """Per clip, the median of each per-frame figure over its runs (``runs``: name -> list of per_frame_figures)."""
    out = {}
    for name, figs in runs.items():
        out[name] = {k: float(np.median([f[k] for f in figs])) if all(f[k] is not None for f in figs) else None
                     for k in figs[0] if k.endswith("_s")}
        out[name]["n_runs"] = len(figs)
    return out


def _check_computed(report, path):
    cache = report.get("cache", {})
    if cache.get("stage2") != "computed" or not str(cache.get("stage3", "")).startswith("0 of"):
        raise RuntimeError(f"{path}: stages 2-4 were read from the cache ({cache}), not timed.")
    if report["status"] != "ok":
        raise RuntimeError(f"{path}: the timed run failed: {report['message']}")


def timed_runs(make_job, names, work, repeats):
    """Time stages 2-4 of each clip's job ``repeats`` times, interleaved (``abba_order``). ``make_job(name,
    output_dir, last_stage)`` gives the job of clip ``name``; ``work``: a folder for the runs' outputs. Returns
    name -> list of run figures (``per_frame_figures`` plus the run's order, the 1-minute load average at its
    start and its output folder)."""
    from sportreg.core.io.cache import CACHE_DIRNAME
    from sportreg.sportreg_addon.pipeline import run_job
    work = Path(work)
    seeds = {}
    for name in names:
        seed = work / name / "seed"
        res = run_job(make_job(name, seed, 2))
        if res.status != "ok":
            raise RuntimeError(f"{seed}: the untimed first run failed: {res.message}")
        seeds[name] = sorted((seed / CACHE_DIRNAME).glob("segmentation-*.npz"))
    runs = {name: [] for name in names}
    for order, (r, name) in enumerate(abba_order(names, repeats)):
        out = work / name / f"run{r}"
        shutil.rmtree(out, ignore_errors=True)
        (out / CACHE_DIRNAME).mkdir(parents=True)
        for f in seeds[name]:
            shutil.copy2(f, out / CACHE_DIRNAME / f.name)
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        run_job(make_job(name, out, 4))
        report = json.loads((out / "report.json").read_text())
        _check_computed(report, out)
        fig = per_frame_figures(report)
        fig.update(order=order, load_1min=load, output_dir=str(out))
        runs[name].append(fig)
        print(f"timing {name} run {r}: stages 2-4 {fig['wall_s']:.2f} s per frame wall, {fig['cpu_s']:.2f} CPU "
              f"(load {load})", flush=True)
    return runs
