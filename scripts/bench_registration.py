"""End-to-end benchmark, stages 2-4, on performer cases with known truth (CMU golf reference).

Per case and overall: (a) mean |C - C_true| in reference frames; (b) recovered vs true performer posture,
d_B mean and per bone; (c) correlation of the computed posture-error curve eps_t' with the true one;
(d) share of frames whose chosen candidate is the one nearest the truth (and, since candidates can differ by a
fraction of a degree, the share within 1 deg of it); the wall time of each stage.
Targets: (a) <= 1.0, (b) <= 8 deg, (c) >= 0.9, (d) >= 0.9.
Also: how much of the deviating joints' true deviation the result reports (``deviation_reported_ratio``;
cases with larger deviations: ``--max-deviation-deg``). ``--cases 9`` adds six cases on which no parameter was
ever chosen, and prints the overall figures of the first three and of the others apart as well.
Baselines in the same run: (b) against stage 2's posture T_t'(B_C(t')), and (b), (c) for the chosen candidates
as they are, before the deviation smoothing (``registration.smooth_deviation``).
"""

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

CASES = ({"seed": 1, "yaw_deg": 15.0, "camera_azimuth_deg": 0.0},
         {"seed": 2, "yaw_deg": 30.0, "camera_azimuth_deg": 40.0},
         {"seed": 3, "yaw_deg": -20.0, "camera_azimuth_deg": 70.0},
         # Cases 4-9 (``--cases 9``) were never used to choose a parameter: a check that the figures of the
         # first three (on which stage 2-4 parameters were measured) hold on other warps, deviations and views.
         {"seed": 11, "yaw_deg": 0.0, "camera_azimuth_deg": 20.0},
         {"seed": 12, "yaw_deg": -30.0, "camera_azimuth_deg": 90.0},
         {"seed": 13, "yaw_deg": 20.0, "camera_azimuth_deg": -40.0},
         {"seed": 14, "yaw_deg": 10.0, "camera_azimuth_deg": 60.0},
         {"seed": 15, "yaw_deg": -10.0, "camera_azimuth_deg": 0.0},
         {"seed": 16, "yaw_deg": 40.0, "camera_azimuth_deg": 30.0})


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--video-frames", type=int, default=30)
    p.add_argument("--cases", type=int, default=3, help=f"how many of the {len(CASES)} cases (see CASES)")
    p.add_argument("--max-deviation-deg", type=float, default=30.0,
                   help="the cases' largest articulation away from the reference (PerformerCaseParams)")
    p.add_argument("--workers", type=int, default=1, help="stage-3 processes (stage 3's time is per process count)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if not 1 <= args.cases <= len(CASES):
        p.error(f"--cases must be 1..{len(CASES)}, got {args.cases}")
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    from sportreg.core.temporal.alignment import AlignmentParams, align_time
    from sportreg.core.body.asset import make_body
    from sportreg.core.synthetic.performer_case import PerformerCaseParams, make_performer_case
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.synthetic.real_pairs import STILL_MM_PER_FRAME, expert_speed_mm_per_frame
    from sportreg.core.refinement.registration import RegistrationParams, register
    from sportreg.core.body.skeleton import PostureSequence
    from sportreg.sportreg_addon.adapter import load_reference
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = load_reference(SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh")
    sk, reference = ref.skeleton, ref.postures
    body = make_body(sk, "mpfb2_solver")  # the product's body
    figures = {}
    speed = expert_speed_mm_per_frame(sk, reference)
    for spec in CASES[:args.cases]:
        params = PerformerCaseParams(n_video_frames=args.video_frames, width_px=160, height_px=120,
                                     max_deviation_deg=args.max_deviation_deg,
                                     translation_m=(0.2, 0.1, 0.0), **spec)
        case = make_performer_case(sk, reference, params, body=body)
        stage2 = align_time(sk, body, reference, case.silhouettes, case.camera,
                            AlignmentParams(yaw_offsets_deg=(-30, -15, 0, 15, 30, 45)))
        res = register(sk, body, reference, case.silhouettes, case.camera, stage2,
                       RegistrationParams(n_workers=args.workers))
        c_err = np.abs(res.correspondence - case.correspondence)
        # Golf's address and finish stand still: there C cannot be observed (see bench_temporal).
        moving = speed[case.correspondence] >= STILL_MM_PER_FRAME
        vs_truth = posture_error_deg(sk, case.performer, res.performer)
        # Baseline: stage 2's posture T_t'(B_C(t')), the start that stage 3 refines.
        start = posture_error_deg(sk, case.performer, stage2.transformed_postures(sk, reference))
        true_eps = case.true_error.mean_deg
        corr = float(np.corrcoef(res.frame_error_deg, true_eps)[0, 1]) if np.std(true_eps) > 0 else float("nan")
        # Baseline for the deviation smoothing: the chosen candidates as they are (the paper's per-frame result).
        raw = PostureSequence(np.concatenate([cs.postures[l].root_translation_m for cs, l in zip(res.candidates, res.chosen)]),
                              np.concatenate([cs.postures[l].local_rotations_wxyz for cs, l in zip(res.candidates, res.chosen)]),
                              reference.fps)
        raw_eps = posture_error_deg(sk, reference.select(res.correspondence), raw).mean_deg
        raw_corr = float(np.corrcoef(raw_eps, true_eps)[0, 1]) if np.std(true_eps) > 0 else float("nan")
        to_truth = [np.array([posture_error_deg(sk, case.performer.select([i]), c).mean_deg[0] for c in cs.postures])
                    for i, cs in enumerate(res.candidates)]
        nearest = [int(np.argmin(e)) for e in to_truth]
        # How much farther from the truth the chosen candidate is than the nearest one (0 when it is the nearest).
        gap = np.array([e[c] - e.min() for e, c in zip(to_truth, res.chosen)])
        # How much of the performer's deviation the result reports: on the deviating joints, where they deviate by
        # 10 deg or more, the recovered error against B_C(t') over the true one (1: all of it; < 1: pulled back
        # towards the expert).
        dev = [sk.index(n) for n in case.deviation_joints]
        true_dev = case.true_error.per_bone_deg[:, dev]
        shown = true_dev >= 10.0
        reported = (float(res.per_bone_error_deg[:, dev][shown].sum() / true_dev[shown].sum()) if shown.any()
                    else float("nan"))
        name = f"seed{spec['seed']}_azimuth{int(spec['camera_azimuth_deg'])}"
        figures[name] = {
            "mean_abs_error_frames": float(c_err.mean()),
            "moving_mean_abs_error_frames": float(c_err[moving].mean()) if moving.any() else float("nan"),
            "n_moving_frames": int(moving.sum()), "stage2_mean_abs_error_frames":
                float(np.abs(stage2.correspondence - case.correspondence).mean()),
            "recovered_posture_error_deg": float(np.mean(vs_truth.mean_deg)),
            "unsmoothed_posture_error_deg": float(np.mean(posture_error_deg(sk, case.performer, raw).mean_deg)),
            "unsmoothed_error_curve_correlation": raw_corr,
            "stage2_start_posture_error_deg": float(np.mean(start.mean_deg)),
            "recovered_per_bone_error_deg": {n: float(np.nanmean(vs_truth.per_bone_deg[:, j]))
                                             for j, n in enumerate(sk.joint_names) if vs_truth.scored[j]},
            "error_curve_correlation": corr,
            "chosen_is_nearest_fraction": float(np.mean(np.array(nearest) == res.chosen)),
            "chosen_within_1deg_of_nearest_fraction": float(np.mean(gap < 1.0)),
            "chosen_minus_nearest_mean_deg": float(gap.mean()),
            "stage2_s": stage2.timings_s["total"], "stage3_s": res.timings_s["stage3"],
            "stage4_s": res.timings_s["stage4"], "deviation_reported_ratio": reported,
            "true_max_deviation_deg": float(np.nanmax(true_dev))}
        f = figures[name]
        print(f"{name}: (a) |C - C_true| {f['mean_abs_error_frames']:.2f} frames (stage 2: "
              f"{f['stage2_mean_abs_error_frames']:.2f}; {f['moving_mean_abs_error_frames']:.2f} on the "
              f"{f['n_moving_frames']} frames where the reference moves); (b) posture vs truth {f['recovered_posture_error_deg']:.1f} deg "
              f"(stage-2 start {f['stage2_start_posture_error_deg']:.1f}, ratio "
              f"{f['recovered_posture_error_deg'] / f['stage2_start_posture_error_deg']:.2f}; unsmoothed "
              f"{f['unsmoothed_posture_error_deg']:.1f}); (c) eps correlation {f['error_curve_correlation']:.2f} "
              f"(unsmoothed {f['unsmoothed_error_curve_correlation']:.2f}); (d) nearest chosen "
              f"{100 * f['chosen_is_nearest_fraction']:.0f}% (within 1 deg of it {100 * f['chosen_within_1deg_of_nearest_fraction']:.0f}%, "
              f"{f['chosen_minus_nearest_mean_deg']:.2f} deg farther on average); deviation reported "
              f"{f['deviation_reported_ratio']:.2f} of the true one (max {f['true_max_deviation_deg']:.0f} deg); "
              f"stages 2/3/4 {f['stage2_s']:.1f}/{f['stage3_s']:.1f}/{f['stage4_s']:.1f} s")
    keys = ("mean_abs_error_frames", "moving_mean_abs_error_frames", "stage2_mean_abs_error_frames", "recovered_posture_error_deg",
            "stage2_start_posture_error_deg", "error_curve_correlation", "chosen_is_nearest_fraction",
            "unsmoothed_posture_error_deg", "unsmoothed_error_curve_correlation",
            "chosen_within_1deg_of_nearest_fraction", "chosen_minus_nearest_mean_deg",
            "stage3_s", "deviation_reported_ratio")
    names = list(figures)
    groups = {"overall": names}
    if len(names) > 3:  # the three cases parameters were measured on, and the others
        groups.update({"overall_cases_1_3": names[:3], f"overall_cases_4_{len(names)}": names[3:]})
    for group, members in groups.items():
        cases = [figures[n] for n in members]
        o = figures[group] = {k: float(np.mean([v[k] for v in cases])) for k in keys}
        bones = cases[0]["recovered_per_bone_error_deg"]
        o["recovered_per_bone_error_deg"] = {n: float(np.mean([c["recovered_per_bone_error_deg"][n] for c in cases]))
                                             for n in bones}
        if group == "overall":
            print("(b) per bone, mean over the cases (deg): " + ", ".join(
                f"{n} {e:.1f}" for n, e in sorted(o["recovered_per_bone_error_deg"].items(), key=lambda item: -item[1])))
        print(f"{group} ({len(members)} cases): (a) {o['mean_abs_error_frames']:.2f} (target <= 1.0; "
              f"{o['moving_mean_abs_error_frames']:.2f} where the reference moves); (b) {o['recovered_posture_error_deg']:.1f} "
              f"deg (target <= 8; stage-2 start {o['stage2_start_posture_error_deg']:.1f}, unsmoothed "
              f"{o['unsmoothed_posture_error_deg']:.1f}); (c) {o['error_curve_correlation']:.2f} (target >= 0.9; unsmoothed "
              f"{o['unsmoothed_error_curve_correlation']:.2f}); (d) "
              f"{100 * o['chosen_is_nearest_fraction']:.0f}% (target >= 90%; within 1 deg of the nearest "
              f"{100 * o['chosen_within_1deg_of_nearest_fraction']:.0f}%); deviation reported "
              f"{o['deviation_reported_ratio']:.2f} of the true one")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()
