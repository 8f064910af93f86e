"""Benchmark stage 2 (temporal correspondence): accuracy on performer cases, DP speed, whole-stage speed.

1. Accuracy: CMU golf reference, performer cases with known C (3 warps x 2 camera views, with
   articulation up to 30 deg and a rigid offset; and the same with the top held and a longer finish), 160x120
   numpy silhouettes of the product's MPFB2 body: mean and max |C - C_true|, for the product's default, the
   previous default and the paper's eq. 5-6, in one run.
2. DP speed on a 339 x 2251 cost matrix against dtaidistance's C DTW (same sizes, same run).
3. The whole stage at tai chi scale (L = 2250, L' = 339, 160x120): golf resampled to 2250 frames.
Needs bpy (to read the BVH) and dtaidistance (``pip install -r requirements-bench.txt``).
"""

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import median_time_s  # noqa: E402
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402


def load_golf():
    import bpy
    from sportreg.sportreg_addon.adapter import load_reference
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = load_reference(SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh")
    return ref.skeleton, ref.postures


def accuracy(skeleton, reference, body, n_video, params, holds=()):
    from sportreg.core.temporal.alignment import align_time
    from sportreg.core.synthetic.performer_case import PerformerCaseParams, make_performer_case
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.synthetic.real_pairs import STILL_MM_PER_FRAME, expert_speed_mm_per_frame
    speed = expert_speed_mm_per_frame(skeleton, reference)
    cases = {}
    for seed in (1, 2, 3):
        for azimuth in (0.0, 60.0):
            case_params = PerformerCaseParams(n_video_frames=n_video, warp_strength=0.7, yaw_deg=15.0 * seed,
                                              translation_m=(0.3 * seed - 0.6, 0.2, 0.0), camera_azimuth_deg=azimuth,
                                              width_px=160, height_px=120, seed=seed, holds=holds)
            case = make_performer_case(skeleton, reference, case_params, body=body)
            res = align_time(skeleton, body, reference, case.silhouettes, case.camera, params)
            err = np.abs(res.correspondence - case.correspondence)
            moving = speed[case.correspondence] >= STILL_MM_PER_FRAME
            # How different the matched reference posture is from the true one (0 where the reference holds still).
            posture = posture_error_deg(skeleton, reference.select(case.correspondence),
                                        reference.select(res.correspondence)).mean_deg
            name = f"warp{seed}_azimuth{int(azimuth)}"
            cases[name] = {"mean_abs_error_frames": float(err.mean()), "max_abs_error_frames": int(err.max()),
                           "moving_mean_abs_error_frames": float(err[moving].mean()),
                           "moving_max_abs_error_frames": int(err[moving].max()),
                           "n_moving_frames": int(moving.sum()),
                           "matched_posture_error_deg": float(posture.mean()),
                           "median_yaw_error_deg": float(np.median(res.yaw_deg) - case_params.yaw_deg),
                           "stage_s": res.timings_s["total"]}
            print(f"  {name}: |C - C_true| mean {err.mean():.2f} max {err.max()} (all frames); "
                  f"mean {err[moving].mean():.2f} max {err[moving].max()} on the {moving.sum()} frames where the "
                  f"reference moves; matched-posture error {posture.mean():.2f} deg; yaw error "
                  f"{cases[name]['median_yaw_error_deg']:+.0f} deg; {res.timings_s['total']:.1f} s")
    overall = {key: float(np.mean([c[key] for c in cases.values()]))
               for key in ("mean_abs_error_frames", "moving_mean_abs_error_frames", "matched_posture_error_deg")}
    overall["max_abs_error_frames"] = int(max(c["max_abs_error_frames"] for c in cases.values()))
    overall["moving_max_abs_error_frames"] = int(max(c["moving_max_abs_error_frames"] for c in cases.values()))
    return cases, overall


def dp_speed(repeats):
    from sportreg.core.temporal.dp import correspondence_dp
    rng = np.random.default_rng(0)
    cost = rng.random((339, 2251))
    ours = median_time_s(lambda: correspondence_dp(cost, 1.0), repeats)
    out = {"dp_ms": ours * 1e3}
    try:
        from dtaidistance import dtw
    except ImportError:
        print("  dtaidistance is not installed: pip install -r requirements-bench.txt")
        return out
    a, b = rng.random(2251), rng.random(339)
    dist = median_time_s(lambda: dtw.distance_fast(a, b, use_pruning=False), repeats)
    paths = median_time_s(lambda: dtw.best_path(dtw.warping_paths_fast(a, b)[1]), repeats)
    out.update({"dtaidistance_distance_ms": dist * 1e3, "dtaidistance_path_ms": paths * 1e3,
                "ratio_vs_dtaidistance_distance": ours / dist, "ratio_vs_dtaidistance_path": ours / paths})
    return out


def tai_chi_scale(skeleton, reference, body, params):
    from sportreg.core.temporal.alignment import align_time
    from sportreg.core.synthetic.performer_case import PerformerCaseParams, make_performer_case
    from sportreg.core.body.skeleton import resample_postures
    long_ref = resample_postures(reference, 2251)
    case = make_performer_case(skeleton, long_ref, PerformerCaseParams(n_video_frames=339, width_px=160,
                                                                      height_px=120, seed=7), body=body)
    res = align_time(skeleton, body, long_ref, case.silhouettes, case.camera, params)
    err = np.abs(res.correspondence - case.correspondence)
    t = res.timings_s
    return {"stage_s": t["total"], "renders_s": t["renders"], "costs_s": t["costs"], "dp_s": t["dp"],
            "n_renders": 2251 * 5, "mean_abs_error_frames": float(err.mean())}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--video-frames", type=int, default=40)
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--skip-tai-chi", action="store_true")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    from dataclasses import replace
    from sportreg.core.temporal.alignment import AlignmentParams
    from sportreg.core.body.asset import make_body
    skeleton, reference = load_golf()
    body = make_body(skeleton, "mpfb2_solver")  # the product's body, filming and solving
    yaws = {"yaw_offsets_deg": (0.0, 15.0, 30.0, 45.0, 60.0)}  # the cases turn the performer by 15-45 deg
    # The product's default; the previous default (closed ends, no holds, a yaw per pair, whole frames); eq. 6.
    runs = (("default", AlignmentParams(**yaws), "the product's default"),
            ("previous_default", AlignmentParams(allow_holds=False, open_begin=False, open_end=False, one_yaw=False,
                                                 yaw_refine_deg=0.0, translation_smoothing_frames=0.0,
                                                 min_mean_step=0, **yaws), "closed ends, no holds, yaw per pair"),
            ("paper_eq6", AlignmentParams.paper(**yaws), "eq. 5-6 exactly"))
    print(f"1. accuracy: golf reference ({reference.n_frames} frames), {args.video_frames} video frames, MPFB2 body")
    from sportreg.core.synthetic.real_pairs import STILL_MM_PER_FRAME, expert_speed_mm_per_frame
    moving = expert_speed_mm_per_frame(skeleton, reference) >= STILL_MM_PER_FRAME
    print(f"   {int((~moving).sum())} of {len(moving)} reference frames move less than {STILL_MM_PER_FRAME} mm/frame")
    figures = {}
    for holds, group in (((), ""), (((0.55, 4), (1.0, 4)), "_holds")):
        print(f"   cases {'with the top held 4 frames and a 4-frame longer finish' if holds else 'without holds'}")
        for label, params, what in runs:
            print(f"  {label}: {what}")
            cases, overall = accuracy(skeleton, reference, body, args.video_frames, params, holds)
            print(f"   overall: mean |C - C_true| {overall['mean_abs_error_frames']:.2f} frames on all frames, "
                  f"{overall['moving_mean_abs_error_frames']:.2f} where the reference moves (target <= 1.0); "
                  f"matched-posture error {overall['matched_posture_error_deg']:.2f} deg")
            figures[label + group] = {"cases": cases, "overall": overall}
    print("2. DP alone, 339 x 2251")
    speed = dp_speed(args.repeats)
    if "ratio_vs_dtaidistance_path" in speed:
        print(f"   ours {speed['dp_ms']:.2f} ms; dtaidistance distance_fast {speed['dtaidistance_distance_ms']:.2f} ms "
              f"(ratio {speed['ratio_vs_dtaidistance_distance']:.2f}), warping_paths_fast + best_path "
              f"{speed['dtaidistance_path_ms']:.2f} ms (ratio {speed['ratio_vs_dtaidistance_path']:.2f}); target <= 2")
    figures["overall"] = figures["default"]["overall"]
    figures["dp_speed"] = speed
    if not args.skip_tai_chi:
        print("3. whole stage at tai chi scale: L = 2250, L' = 338, 160x120, 5 yaws")
        big = tai_chi_scale(skeleton, reference, body, replace(runs[0][1], yaw_offsets_deg=(-30, -15, 0, 15, 30)))
        print(f"   {big['stage_s']:.1f} s (renders {big['renders_s']:.1f} s, costs {big['costs_s']:.1f} s, "
              f"DP {big['dp_s'] * 1e3:.1f} ms); target <= 60 s; mean |C - C_true| {big['mean_abs_error_frames']:.2f}")
        figures["tai_chi_scale"] = big
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()
