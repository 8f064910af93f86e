"""Benchmark the product on real expert-vs-performer pairs (CMU captures), against the simplest alternatives.

Cases: an expert trial and a different real performance (another golfer's swing, the batter's other swing,
a real pitch retimed with a longer set, a held leg lift and a faster stride, with three coaching faults), each
filmed by a virtual camera from the performer's front and from other azimuths and heights: the performer's own
motion on the full MPFB2 body, rendered in Blender (Workbench) through ``sportreg_addon.video``, on a plain
backdrop (the render's exact masks given to the product) or on a real plate (the product segments the video,
given the plate).
Variants: a clip that starts late and ends early, one filmed at twice the reference's frame rate (L' > L), a
performer 0.9 times the expert's size (skeleton, body and root path scaled; ``performer_size_factor``: stage 2's
estimate), the golf roles swapped (64_04 the expert) seen from 45 deg and 20 deg above, the golfer seen from the
side opposite down-the-line at 7 m (the figure ~55 px tall at 160x120), the bat swing from an oblique view.
The product is the batch's own job (``pipeline.run_job``, every default), on the expert's BVH.

Truth: the performer's capture. C_oracle (``core.synthetic.real_pairs.oracle_correspondence``): the monotone path
through the matrix of d_B between the performer's true posture and every expert frame, holds allowed, open
ends, least total d_B. "Moving" frames are those where the expert at C_oracle moves (``STILL_MM_PER_FRAME``).

Per case and in ``overall`` (means over the cases):
* ``moving_mean_abs_error_vs_oracle_frames``, ``mean_abs_error_vs_oracle_frames``: |C - C_oracle| of the product's
  final C (``stage2_...``: stage 2's C), in reference frames;
* ``posture_error_deg``: the product's recovered posture against the truth (d_B, mean over frames), and in the
  same run ``uniform_replay_deg`` (the expert resampled uniformly onto the clip), ``oracle_replay_deg`` (the
  expert at C_oracle) and ``product_c_replay_deg`` (the expert at the product's own C);
* ``stage2_mean_cost`` (E_C of the match), ``stage2_motion_contrast`` (``core.temporal.alignment.motion_contrast``),
  ``case_seconds`` (the product's run) per case;
* ``phase_error_frames`` (issue 23): per key event, |the product's video frame of the event (found on the expert,
  mapped through its C; report "phases") - the same event found on the performer's true motion (``core.phases``,
  the product's motion kind and handedness)|, in video frames; None for an event the product did not place in the
  clip. ``overall``: ``phase_error_frames_median`` / ``_max`` over the golf and pitch cases' events
  (``phase_events_missing``: the events not placed).
``--quick`` runs a tiny BP (10 particles, 3 iterations, 3 candidates) to check the code paths: its figures mean
nothing.
Mismatched pairs (``--mismatch``: a swing against the golfer standing at address or bending down, a lay-up
against the golf expert) run stage 2 only and report their E_C and the product's warning.
"""

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

GOLF, GOLF2 = SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh", SHARED_DATA / "cmu_golf" / "64_04_30fps.bvh"
BAT, PITCH = SHARED_DATA / "cmu_baseball" / "124_07_30fps.bvh", SHARED_DATA / "cmu_baseball" / "124_01_30fps.bvh"
STILL, BEND = SHARED_DATA / "cmu_golf" / "63_15_30fps.bvh", SHARED_DATA / "cmu_golf" / "63_16_30fps.bvh"
LAYUP = SHARED_DATA / "cmu_misc" / "124_06_30fps.bvh"
PLATE_VIDEO = SHARED_DATA / "pose2sim_single" / "cam02.mp4"


@dataclass(frozen=True)
class Case:
    name: str
    expert: Path
    performer: Path
    expert_frames: tuple | None = None  # (first, last) of the expert's file; None: all
    performer_frames: tuple | None = None  # (first, last) of the performer's file
    warp: tuple | None = None  # (knots_out, knots_src) retiming the performer's frames (after the cut)
    faults: tuple = ()  # core.synthetic.real_pairs.JointFault specs (name, joint, component, delta_deg, first, last)
    fps_factor: int = 1  # the clip filmed at this multiple of the capture's rate (slerp between frames)
    performer_scale: float = 1.0  # the performer this many times the expert's size (skeleton, body, root path)
    azimuth_deg: float = 0.0  # camera azimuth from the performer's front (90: their left)
    elevation_deg: float = 5.0
    distance_m: float = 5.5
    plate: bool = False  # a real background plate, segmented by the product; False: plain, exact masks
    mismatch: bool = False  # not the same motion: stage 2 only, a warning expected


# The pitch retimed: a longer set, the leg lift held 4 frames, a faster stride (source frames of 124_01).
PITCH_WARP = ((0, 26, 68, 80, 84, 98, 112, 129), (20, 37, 79, 91, 91, 109, 123, 140))
# Coaching faults on the retimed pitch (its frames: stride 84-98, foot plant ~98, release ~100); each moves its bone
# by 15-20 deg (RightArm swing_a +20 lowers the elbow by 10 cm at foot plant; LeftLeg swing_a is knee flexion).
PITCH_FAULTS = (("early_trunk_rotation", "Spine", "twist", 15.0, 86, 96),
                ("low_throwing_elbow", "RightArm", "swing_a", 20.0, 94, 102),
                ("collapsing_front_knee", "LeftLeg", "swing_a", 20.0, 98, 110))
CASES = (
    Case("golf_64_04_face_on", GOLF, GOLF2),
    Case("golf_64_04_down_the_line_plate", GOLF, GOLF2, azimuth_deg=90.0, elevation_deg=15.0, plate=True),
    Case("golf_64_04_late_start_early_end", GOLF, GOLF2, performer_frames=(18, 84), azimuth_deg=30.0),
    Case("golf_64_04_60fps", GOLF, GOLF2, performer_frames=(10, 95), fps_factor=2, azimuth_deg=-30.0),
    Case("golf_64_04_smaller_performer", GOLF, GOLF2, performer_scale=0.9, azimuth_deg=15.0),
    Case("bat_124_07_face_on", BAT, BAT, expert_frames=(55, 105), performer_frames=(228, 272)),
    Case("bat_124_07_side_plate", BAT, BAT, expert_frames=(55, 105), performer_frames=(228, 272),
         azimuth_deg=-70.0, elevation_deg=20.0, plate=True),
    Case("pitch_124_01_retimed_faults_face_on", PITCH, PITCH, expert_frames=(20, 140), warp=PITCH_WARP,
         faults=PITCH_FAULTS, distance_m=7.0),
    Case("pitch_124_01_retimed_faults_side_plate", PITCH, PITCH, expert_frames=(20, 140), warp=PITCH_WARP,
         faults=PITCH_FAULTS, azimuth_deg=90.0, elevation_deg=10.0, distance_m=7.0, plate=True),
    # Views and roles chosen without running the product first (session of 2026-12-21, seventh).
    Case("golf_63_01_as_performer_oblique_high", GOLF2, GOLF, azimuth_deg=45.0, elevation_deg=20.0),
    Case("golf_64_04_far_behind", GOLF, GOLF2, azimuth_deg=-90.0, elevation_deg=10.0, distance_m=7.0),
    Case("bat_124_07_oblique", BAT, BAT, expert_frames=(55, 105), performer_frames=(228, 272), azimuth_deg=-45.0,
         elevation_deg=12.0),
)
MISMATCHES = (
    Case("golf_swing_vs_still_address", STILL, GOLF2, mismatch=True),
    Case("golf_swing_vs_bending", BEND, GOLF2, mismatch=True),
    Case("layup_vs_golf", GOLF, LAYUP, distance_m=11.0, azimuth_deg=90.0, mismatch=True),
)


def trim_bvh(src, dst, first, last):
    """A copy of a BVH file holding only frames first..last (inclusive)."""
    lines = Path(src).read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.strip().upper() == "MOTION")
    frames = lines[at + 3:]
    body = [ln for ln in frames if ln.strip()][first:last + 1]
    Path(dst).write_text("\n".join(lines[:at + 1] + [f"Frames: {len(body)}", lines[at + 2]] + body) + "\n")
    return Path(dst)


def plate_image(width, height):
    """A real background: the median of a real lab video (people move, so they mostly drop out), cropped to the
    clip's aspect and resized."""
    import cv2
    from sportreg.core.io.video import read_video
    frames, _ = read_video(PLATE_VIDEO, max_frames=100)
    plate = np.median(frames, axis=0).astype(np.uint8)
    h, w = plate.shape[:2]
    crop_h = int(round(w * height / width))
    top = max((h - crop_h) // 2, 0)
    return cv2.resize(plate[top:top + crop_h], (width, height), interpolation=cv2.INTER_AREA)


def case_camera(sk, performer, case, size):
    from sportreg.core.camera.pinhole import look_at_camera
    from sportreg.core.body.skeleton import facing_azimuth_rad, forward_kinematics
    x = forward_kinematics(sk, performer).joint_xyz_m
    centre = x[:, 0].mean(axis=0)
    target = np.array([centre[0], centre[1], 0.5 * (x[..., 2].min() + x[..., 2].max())])
    az = facing_azimuth_rad(sk, performer) + np.radians(case.azimuth_deg)
    el = np.radians(case.elevation_deg)
    eye = target + case.distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at_camera(eye, target, fov_x_deg=40.0, width_px=size[0], height_px=size[1])


def case_motions(case, work):
    """(expert BVH path, skeleton, expert postures, the performer's true postures) of a case."""
    from sportreg.core.synthetic.real_pairs import JointFault, warped_motion, with_faults
    from sportreg.core.body.skeleton import resample_postures
    from sportreg.sportreg_addon.adapter import load_reference
    work.mkdir(parents=True, exist_ok=True)
    expert_path = case.expert if case.expert_frames is None else trim_bvh(case.expert, work / "expert.bvh",
                                                                          *case.expert_frames)
    expert = load_reference(expert_path)
    perf = load_reference(case.performer)
    sk = expert.skeleton
    same = perf.skeleton.joint_names == sk.joint_names and np.allclose(perf.skeleton.rest_offsets_m,
                                                                       sk.rest_offsets_m, atol=1e-3)
    if not same and not case.mismatch:  # the truth is compared bone by bone with the expert
        raise ValueError(f"{case.name}: the performer's skeleton differs from the expert's")
    perf_sk = sk if same else perf.skeleton
    truth = perf.postures
    if case.performer_frames is not None:
        truth = truth.select(np.arange(case.performer_frames[0], case.performer_frames[1] + 1))
    if case.warp is not None:
        truth, _ = warped_motion(truth, *case.warp)
    if case.faults:
        truth = with_faults(sk, truth, [JointFault(*f) for f in case.faults])
    if case.fps_factor > 1:
        truth = resample_postures(truth, (truth.n_frames - 1) * case.fps_factor + 1)
    if case.performer_scale != 1.0:  # bone directions, the truth's measure, do not change with the size
        f = case.performer_scale
        perf_sk = replace(perf_sk, rest_offsets_m=perf_sk.rest_offsets_m * f,
                          rest_tail_offsets_m=perf_sk.rest_tail_offsets_m * f)
        truth = replace(truth, root_translation_m=truth.root_translation_m * f)
    return expert_path, sk, expert, truth, perf_sk


def body_for(skeleton):
    """The full MPFB2 body on ``skeleton``: it films the performer (the product solves with its own body)."""
    from sportreg.core.body.mpfb2 import mpfb2_body
    return mpfb2_body(skeleton, SHARED_DATA / "mpfb2")


def make_case(case, work, size, body, plate):
    """The case's files: expert BVH, video, masks, camera; and the performer's truth."""
    from sportreg.sportreg_addon.video import VideoParams, render_performer_video
    expert_path, sk, expert, truth, perf_sk = case_motions(case, work)
    fps = expert.postures.fps * case.fps_factor
    camera = case_camera(perf_sk, truth, case, size)
    (work / "camera.json").write_text(json.dumps(camera.to_dict()))
    if perf_sk is not sk:
        body = body_for(perf_sk)  # another subject: the MPFB2 body fitted to the performer's own skeleton
    video = render_performer_video(perf_sk, body, truth, camera, work / "video.mp4", VideoParams(fps=fps),
                                   background=plate if case.plate else None, rng=0)
    np.savez_compressed(work / "masks.npz", silhouettes=video.silhouettes)
    if case.plate:
        import cv2
        cv2.imwrite(str(work / "plate.png"), plate)
    return expert_path, sk, expert.postures, truth, video.silhouettes


def quick_registration(workers):
    """A tiny BP (``--quick``): the code paths run in minutes, the figures mean nothing."""
    from sportreg.core.postures.bp import BPParams
    from sportreg.core.refinement.registration import RegistrationParams
    return RegistrationParams(bp=BPParams(n_particles=10, n_iterations=3), n_candidates=3, n_workers=workers)


def phase_figures(sk, truth, report):
    """{"phase_motion", "phase_error_frames"} of a finished run (empty when the product found no phase)."""
    from sportreg.core.phase_mapping import phase_timing_errors
    from sportreg.core.phases import detect_phases
    found = report.get("phases") or {}
    if found.get("status") != "ok":
        return {"phase_motion": found.get("motion"), "phase_error_frames": {}}
    true_phases = detect_phases(sk, truth, motion=found["motion"], handedness=found["handedness"])
    return {"phase_motion": found["motion"], "phase_error_frames": phase_timing_errors(true_phases, found["events"])}


def run_case(case, work, size, body, plate, workers, quick=False, overrides=None):
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.synthetic.real_pairs import STILL_MM_PER_FRAME, expert_speed_mm_per_frame, oracle_correspondence
    from sportreg.core.refinement.registration import RegistrationParams
    from sportreg.core.body.skeleton import PostureSequence
    from sportreg.core.job import RegistrationJob
    from sportreg.sportreg_addon.pipeline import run_job
    t0 = time.perf_counter()
    expert_path, sk, expert, truth, true_masks = make_case(case, work, size, body, plate)
    t_made = time.perf_counter()
    job = RegistrationJob(str(expert_path), str(work / "out"), camera_path=str(work / "camera.json"),
                          video_path=str(work / "video.mp4"),
                          masks_path=None if case.plate else str(work / "masks.npz"),
                          clean_plate_path=str(work / "plate.png") if case.plate else None,
                          registration=(quick_registration(workers) if quick else
                                        RegistrationParams(n_workers=workers, **(overrides or {}))),
                          last_stage=2 if case.mismatch else 4,
                          save_blend=False, export_comparison=False)
    res = run_job(job)
    seconds = time.perf_counter() - t_made
    report = json.loads((work / "out" / "report.json").read_text())
    fig = {"n_video_frames": truth.n_frames, "n_expert_frames": expert.n_frames, "status": res.status,
           "message": res.message, "warnings": report.get("warnings", []), "case_seconds": seconds,
           "make_case_seconds": t_made - t0}
    if res.status != "ok":
        return fig
    align = np.load(work / "out" / "alignment.npz")
    fig["stage2_mean_cost"] = float(res.figures["stage2"]["mean_cost"])
    fig["stage2_motion_contrast"] = float(res.figures["stage2"]["motion_contrast"])
    fig["performer_size_factor"] = float(res.figures["stage2"]["performer_size_factor"])
    if case.plate:
        masks = np.load(work / "out" / "masks.npz")["silhouettes"]
        inter = (masks & true_masks).reshape(len(masks), -1).sum(1)
        union = (masks | true_masks).reshape(len(masks), -1).sum(1)
        fig["mask_iou_median"] = float(np.median(inter / np.maximum(union, 1)))
    if case.mismatch:
        return fig
    oracle = oracle_correspondence(sk, expert, truth)
    c_or = oracle.correspondence
    moving = expert_speed_mm_per_frame(sk, expert)[c_or] >= STILL_MM_PER_FRAME
    reg = np.load(work / "out" / "registration.npz")
    c_prod, c2 = reg["correspondence"], align["correspondence"]
    product = PostureSequence(reg["performer_root_translation_m"], reg["performer_local_rotations_wxyz"], truth.fps)

    def replay(c):
        return float(np.mean(posture_error_deg(sk, truth, expert.select(np.asarray(c))).mean_deg))
    uniform = np.round(np.linspace(0, expert.n_frames - 1, truth.n_frames)).astype(int)
    err, err2 = np.abs(c_prod - c_or), np.abs(c2 - c_or)
    fig.update({
        "moving_mean_abs_error_vs_oracle_frames": float(err[moving].mean()) if moving.any() else float("nan"),
        "mean_abs_error_vs_oracle_frames": float(err.mean()),
        "stage2_moving_mean_abs_error_vs_oracle_frames": float(err2[moving].mean()) if moving.any() else float("nan"),
        "stage2_mean_abs_error_vs_oracle_frames": float(err2.mean()),
        "n_moving_frames": int(moving.sum()),
        "posture_error_deg": float(np.mean(posture_error_deg(sk, truth, product).mean_deg)),
        "uniform_replay_deg": replay(uniform), "oracle_replay_deg": replay(c_or),
        "product_c_replay_deg": replay(c_prod), "stage2_c_replay_deg": replay(c2),
        "yaw_deg": float(np.median(align["yaw_deg"])), "yaw_distinct": int(len(np.unique(align["yaw_deg"]))),
        "oracle_c_first_last": [int(c_or[0]), int(c_or[-1])], "product_c_first_last": [int(c_prod[0]), int(c_prod[-1])],
        "timings_s": {h: v for h, v in report.get("timings_s", {}).items()}})
    fig.update(phase_figures(sk, truth, report))
    np.savez_compressed(work / "bench.npz", oracle=c_or, product=c_prod, stage2=c2, moving=moving)
    return fig


KEYS = ("moving_mean_abs_error_vs_oracle_frames", "mean_abs_error_vs_oracle_frames",
        "stage2_moving_mean_abs_error_vs_oracle_frames", "stage2_mean_abs_error_vs_oracle_frames",
        "posture_error_deg", "uniform_replay_deg", "oracle_replay_deg", "product_c_replay_deg",
        "stage2_c_replay_deg", "stage2_mean_cost", "case_seconds")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, nargs=2, default=(160, 120), metavar=("W", "H"), help="video size in px")
    p.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    p.add_argument("--mismatch", action="store_true", help="also run the mismatched pairs (stage 2 only)")
    p.add_argument("--workers", type=int, default=2, help="stage-3 processes")
    p.add_argument("--work", default=None, help="folder for the cases' files (default: a temporary one)")
    p.add_argument("--json", default=None)
    p.add_argument("--quick", action="store_true", help="a tiny BP, to check the code paths (figures meaningless)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a RegistrationParams field for the product, as bench_faults --set (e.g. bp.prior_deg=20)")
    args = p.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    from bench_faults import registration_overrides
    from sportreg.sportreg_addon.adapter import load_reference
    overrides = registration_overrides(args.set)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cases = list(CASES) + (list(MISMATCHES) if args.mismatch else [])
    if args.cases:
        wanted = args.cases.split(",")
        unknown = set(wanted) - {c.name for c in list(CASES) + list(MISMATCHES)}
        if unknown:
            p.error(f"unknown case(s) {sorted(unknown)}")
        cases = [c for c in list(CASES) + list(MISMATCHES) if c.name in wanted]
    work = Path(args.work or tempfile.mkdtemp(prefix="sportreg-real-pairs-"))
    sk = load_reference(GOLF).skeleton
    body = body_for(sk)
    plate = plate_image(*args.size)
    figures = {}
    for case in cases:
        f = figures[case.name] = run_case(case, work / case.name, args.size, body, plate, args.workers, args.quick,
                                              overrides)
        if f["status"] != "ok":
            print(f"{case.name}: {f['status']}: {f['message']}")
        elif case.mismatch:
            print(f"{case.name}: E_C {f['stage2_mean_cost']:.3f}, motion contrast {f['stage2_motion_contrast']:.3f}, "
                  f"warnings {f['warnings']}")
        else:
            print(f"{case.name} ({f['n_video_frames']} frames, expert {f['n_expert_frames']}): |C - C_oracle| "
                  f"{f['moving_mean_abs_error_vs_oracle_frames']:.2f} moving / "
                  f"{f['mean_abs_error_vs_oracle_frames']:.2f} "
                  f"all (stage 2 {f['stage2_moving_mean_abs_error_vs_oracle_frames']:.2f} / "
                  f"{f['stage2_mean_abs_error_vs_oracle_frames']:.2f}); posture {f['posture_error_deg']:.1f} deg vs "
                  f"replays: uniform {f['uniform_replay_deg']:.1f}, oracle {f['oracle_replay_deg']:.1f}, product C "
                  f"{f['product_c_replay_deg']:.1f} (stage-2 C {f['stage2_c_replay_deg']:.1f}); E_C "
                  f"{f['stage2_mean_cost']:.3f}, motion contrast {f['stage2_motion_contrast']:.3f}; "
                  f"yaw {f['yaw_deg']:.1f}"
                  + (f"; masks IoU {f['mask_iou_median']:.2f}" if "mask_iou_median" in f else "")
                  + f"; phases ({f['phase_motion']}) off by {f['phase_error_frames']} video frames"
                  + f"; {f['case_seconds']:.0f} s")
    done = [n for n, f in figures.items() if f["status"] == "ok" and "posture_error_deg" in f]
    if done:
        o = figures["overall"] = {k: float(np.mean([figures[n][k] for n in done])) for k in KEYS}
        o["median_posture_error_deg"] = float(np.median([figures[n]["posture_error_deg"] for n in done]))
        o["n_cases"] = len(done)
        o["registration_overrides"] = {k: str(v) for k, v in overrides.items()}
        o["product_c_minus_oracle_replay_deg"] = o["product_c_replay_deg"] - o["oracle_replay_deg"]
        timing = [e for n in done if figures[n]["phase_motion"] in ("golf", "pitch")
                  for e in figures[n]["phase_error_frames"].values()]
        placed = [e for e in timing if e is not None]
        o.update(phase_error_frames_median=float(np.median(placed)) if placed else float("nan"),
                 phase_error_frames_max=float(np.max(placed)) if placed else float("nan"),
                 phase_events_missing=len(timing) - len(placed))
        print(f"overall ({len(done)} cases): |C - C_oracle| {o['moving_mean_abs_error_vs_oracle_frames']:.2f} moving "
              f"(target <= 1.0) / {o['mean_abs_error_vs_oracle_frames']:.2f} all (target <= 2.0); posture "
              f"{o['posture_error_deg']:.1f} deg (median {o['median_posture_error_deg']:.1f}) vs replays: uniform "
              f"{o['uniform_replay_deg']:.1f}, oracle {o['oracle_replay_deg']:.1f}, product C "
              f"{o['product_c_replay_deg']:.1f} (target within 0.5 of the oracle's); phase timing median "
              f"{o['phase_error_frames_median']:.1f}, max {o['phase_error_frames_max']:.1f} video frames (target <= 2; "
              f"{o['phase_events_missing']} events not placed)")
    print(f"case files in {work}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()
