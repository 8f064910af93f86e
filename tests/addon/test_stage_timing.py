"""The stages' CPU seconds in report.json (stage 3's worker processes counted) and scripts/stage_timing.py: the
interleaved, repeated timing runs behind bench_phone_video's per-frame ratio."""

import json
import multiprocessing
import time

import pytest

from pipeline_jobs import N_FRAMES, small_job


def _spin(seconds):
    t0 = time.process_time()
    while time.process_time() - t0 < seconds:
        pass


def test_cpu_seconds_counts_finished_worker_processes():
    from sportreg.sportreg_addon.pipeline import cpu_seconds
    before = cpu_seconds()
    ctx = multiprocessing.get_context("fork")
    workers = [ctx.Process(target=_spin, args=(0.3,)) for _ in range(2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    # 0.6 s of the children's CPU, whatever the load made their wall time; this process only waited.
    assert cpu_seconds() - before >= 0.55


def test_abba_order():
    from stage_timing import abba_order
    assert abba_order(["a", "b"], 3) == [(0, "a"), (0, "b"), (1, "b"), (1, "a"), (2, "a"), (2, "b")]
    assert abba_order(("x",), 2) == [(0, "x"), (1, "x")]
    with pytest.raises(ValueError, match="`repeats`"):
        abba_order(["a"], 0)


def test_per_frame_figures_and_medians():
    from stage_timing import per_frame_figures, summarise
    report = {"video": {"n_frames_used": 4}, "timings_s": {"stage 2": 2.0, "stages 3-4": 10.0, "plots": 5.0},
              "cpu_timings_s": {"stage 2": 1.0, "stages 3-4": 15.0}}
    fig = per_frame_figures(report)
    assert fig == {"stage_2_wall_s": 0.5, "stage_2_cpu_s": 0.25, "stages_3_4_wall_s": 2.5, "stages_3_4_cpu_s": 3.75,
                   "wall_s": 3.0, "cpu_s": 4.0}
    # A report from before the CPU timings: no CPU figure rather than a wrong one.
    old = per_frame_figures({**report, "cpu_timings_s": {}})
    assert old["cpu_s"] is None and old["wall_s"] == 3.0
    runs = {"a": [fig, {**fig, "wall_s": 5.0, "cpu_s": 6.0}, {**fig, "wall_s": 9.0, "cpu_s": 5.0}], "b": [old]}
    med = summarise(runs)
    assert med["a"]["wall_s"] == 5.0 and med["a"]["cpu_s"] == 5.0 and med["a"]["n_runs"] == 3
    assert med["b"]["cpu_s"] is None and med["b"]["wall_s"] == 3.0


def test_timed_runs_recompute_stages_2_to_4(tmp_path):
    """Real jobs (the pipeline tests' small one): every run computes stages 2-4 in its own folder; a run that read
    them from the cache would be refused."""
    import bpy
    from stage_timing import _check_computed, timed_runs
    bpy.ops.wm.read_factory_settings(use_empty=True)
    runs = timed_runs(lambda name, out, last_stage: small_job(out, last_stage=last_stage, save_blend=False,
                                                              comparison_video=False, export_comparison=False),
                      ["a", "b"], tmp_path, 1)
    assert [f["order"] for f in runs["a"] + runs["b"]] == [0, 1]
    for name, (fig,) in runs.items():
        assert fig["wall_s"] > 0 and fig["cpu_s"] > 0 and fig["stages_3_4_cpu_s"] > 0
        report = json.loads((tmp_path / name / "run0" / "report.json").read_text())
        assert report["cache"] == {"stage2": "computed", "stage3": f"0 of {N_FRAMES} frames reused"}
        assert set(report["cpu_timings_s"]) == set(report["timings_s"]) - {"total"}
        with pytest.raises(RuntimeError, match="read from the cache"):
            _check_computed({**report, "cache": {"stage2": "reused", "stage3": "3 of 3 frames reused"}}, name)


def test_bench_ratio_is_the_cpu_medians():
    from bench_phone_video import ratio_overall
    o = {}
    ratio_overall(o, {"handheld_1920x1080": {"wall_s": 3.0, "cpu_s": 2.2}, "handheld_320x240": {"wall_s": 4.0,
                                                                                              "cpu_s": 2.0}})
    assert o["per_frame_ratio_1080p_320x240"] == pytest.approx(1.1)  # the target: CPU
    assert o["per_frame_wall_ratio_1080p_320x240"] == pytest.approx(0.75)
    assert (o["per_frame_s_1080p"], o["per_frame_cpu_s_320x240"]) == (3.0, 2.0)
    # Runs without CPU timings (an older report): the wall figures only, no target figure made up from them.
    o = {}
    ratio_overall(o, {"handheld_1920x1080": {"wall_s": 3.0, "cpu_s": None}, "handheld_320x240": {"wall_s": 4.0,
                                                                                               "cpu_s": None}})
    assert "per_frame_ratio_1080p_320x240" not in o and o["per_frame_wall_ratio_1080p_320x240"] == pytest.approx(0.75)
