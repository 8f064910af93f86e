"""Benchmark: how much of a coaching fault the product shows, on real golf motion (issue 20's figures).

The expert is the real swing 63_01; the performer the golfer's other real swing 64_04 (frames ``--frames``),
clean and with one coaching fault of ``core.synthetic.faults`` at a time (its upper amplitude, its window from
``core.phases`` on the performer's motion, contacts kept). Each motion is filmed (Workbench, the full MPFB2 body,
plain backdrop, the render's exact masks given to the product) from the standard views
(``faults.standard_views``) at ``--size``; the product is the batch's own job (``pipeline.run_job``, every default).
``--motion pitch``: the expert is the real pitch 124_01 (frames 20-140), the performer the same pitch retimed as in
bench_real_pairs' pitch cases (a longer set, a held leg lift, a faster stride; its frames ``--frames``, 50-125: leg lift
to follow-through), with one pitching fault at a time, filmed from 7 m.
A fault is *visible* in a view when it moves some joint's projection by >= 3 px at that size; only visible
(fault, view) pairs are run.

Figures (``overall`` holds the medians and shares over the visible pairs):
* ``shown_share``: per frame of the fault's full-amplitude window, the change of each faulty bone's direction in
  the truth (faulty minus clean, unit vectors in the heading frame, as d_B) and in the product's result (faulty
  video minus clean video, same camera and settings); the second projected on the first, divided by the first's
  squared length, summed over the fault's bones; the mean over the window's frames. 1: the fault shown whole.
  Split along the viewing ray (``shown_share_split``): ``image_plane_fraction`` (how much of the true change lies
  across the ray, where a silhouette can see it), ``shown_share_in_image`` and ``shown_share_in_depth`` (how much
  of each part the result shows).
* ``faulty_bone_rank``: the rank of the faulty bone among the product's reported per-bone errors (against the
  expert at its C) averaged over the window; ``top3_fraction`` in ``overall``.
* ``false_alarm_deg`` (clean videos): over frames and bones whose true deviation from the expert (the truth
  against the expert at C_oracle, per-bone d_B) is under 5 deg, the mean of reported error minus true deviation.
* ``oracle_replay_deg`` / ``posture_error_deg`` (clean videos): the expert at C_oracle and the product against the
  truth; ``stage3_per_frame_s``: stage 3's time per video frame (2 workers).
* ``phase_error_frames`` (clean videos, issue 23): per golf event, |the product's video frame of the event (found on
  the expert, mapped through its C) - the event found on the performer's true motion| in video frames;
  ``phase_error_frames_median`` / ``_max`` in ``overall`` (over views and events; ``phase_events_missing``: events
  the product did not place in the clip).
* ``fault_angle_error_deg`` (visible pairs, issue 23): the joint angle the fault changes (``FaultSpec.angle``), its
  reported difference (the faulty video's performer minus the matched expert, ``joint_angles.csv``) against the
  truth's (the faulty truth minus the expert at C_oracle), each the mean over the fault's full-amplitude window:
  |reported - truth|; ``fault_angle_within_8deg_fraction`` in ``overall``.
``--quick`` runs a tiny BP (10 particles, 3 iterations, 3 candidates) to check the code paths: its figures mean
nothing.

    .venv/bin/python scripts/bench_faults.py [--motion pitch] [--faults a,b] [--views face_on,down_the_line] \
        --json out.json
"""

import argparse
import hashlib
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

EXPERT = SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh"
PERFORMER = SHARED_DATA / "cmu_golf" / "64_04_30fps.bvh"
VISIBLE_PX = 3.0
DEVIATING_DEG = 5.0


def heading_directions(sk, postures):
    """(F, J, 3) bone directions in each frame's heading frame (as d_B compares them)."""
    from sportreg.core.body.posture_error import _unyaw, heading_yaw_rad
    from sportreg.core.body.skeleton import forward_kinematics
    fk = forward_kinematics(sk, postures)
    return _unyaw(fk.bone_directions, heading_yaw_rad(fk, sk.index("LeftUpLeg"), sk.index("RightUpLeg")))


def shown_share(sk, truth_clean, truth_faulty, prod_clean, prod_faulty, bones, window):
    frames = np.arange(window[0], window[1] + 1)
    d = [heading_directions(sk, m.select(frames)) for m in (truth_clean, truth_faulty, prod_clean, prod_faulty)]
    j = [sk.index(b) for b in bones]
    true_change = (d[1] - d[0])[:, j]
    shown = (d[3] - d[2])[:, j]
    num = np.einsum("fjc,fjc->f", shown, true_change)
    den = np.einsum("fjc,fjc->f", true_change, true_change)
    ok = den > 1e-8
    return float(np.mean(num[ok] / den[ok])) if ok.any() else float("nan")


def shown_share_split(sk, truth_clean, truth_faulty, prod_clean, prod_faulty, bones, window, camera):
    """The fault's change split along the viewing ray (depth) and across it (the image plane), frame and bone
    as in ``shown_share``: (share of the true change's squared length in the image plane, share of that in-image
    part the result shows, share of the depth part it shows). The ray goes through each faulty bone's midpoint
    in the faulty truth, turned into that posture's heading frame like the directions."""
    from sportreg.core.body.posture_error import _unyaw, heading_yaw_rad
    from sportreg.core.body.skeleton import forward_kinematics
    frames = np.arange(window[0], window[1] + 1)
    d = [heading_directions(sk, m.select(frames)) for m in (truth_clean, truth_faulty, prod_clean, prod_faulty)]
    j = [sk.index(b) for b in bones]
    fk = forward_kinematics(sk, truth_faulty.select(frames))
    mid = fk.joint_xyz_m[:, j] + 0.5 * fk.bone_directions[:, j] * sk.bone_lengths_m()[j, None]
    ray = _unyaw(mid - camera.center_world_m, heading_yaw_rad(fk, sk.index("LeftUpLeg"), sk.index("RightUpLeg")))
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    true_change, shown = (d[1] - d[0])[:, j], (d[3] - d[2])[:, j]

    def parts(v):
        along = np.einsum("fjc,fjc->fj", v, ray)[..., None] * ray
        return v - along, along
    (t_img, t_dep), (s_img, s_dep) = parts(true_change), parts(shown)
    den = np.einsum("fjc,fjc->f", true_change, true_change)
    ok = den > 1e-8
    if not ok.any():
        return float("nan"), float("nan"), float("nan")
    img2, dep2 = (np.einsum("fjc,fjc->f", a, a)[ok] for a in (t_img, t_dep))
    shown_img = np.einsum("fjc,fjc->f", s_img, t_img)[ok]
    shown_dep = np.einsum("fjc,fjc->f", s_dep, t_dep)[ok]
    return (float(np.mean(img2 / den[ok])), float(shown_img.sum() / max(img2.sum(), 1e-12)),
            float(shown_dep.sum() / max(dep2.sum(), 1e-12)))


def registration_overrides(pairs):
    """``--set name=value`` pairs as RegistrationParams fields (values parsed as JSON; ``bp.name`` a BPParams
    field; ``bp.sweep`` a JSON object of LimbSweepParams fields, ``temporal_fit`` one of TemporalFitParams fields)."""
    out, bp = {}, {}
    for pair in pairs or ():
        name, _, value = pair.partition("=")
        if name.startswith("bp."):
            bp[name[3:]] = json.loads(value)
        else:
            out[name] = json.loads(value)
    if isinstance(out.get("temporal_fit"), dict):  # temporal_fit={} or {"smooth_deg": 3, ...}
        from sportreg.core.postures.contour_fit import ContourFitParams
        from sportreg.core.refinement.temporal_fit import TemporalFitParams
        tf = dict(out["temporal_fit"])
        if isinstance(tf.get("contour"), dict):
            tf["contour"] = ContourFitParams(**tf["contour"])
        out["temporal_fit"] = TemporalFitParams(**tf)
    if bp:
        from sportreg.core.postures.bp import BPParams
        from sportreg.core.postures.sweep import LimbSweepParams
        if isinstance(bp.get("sweep"), dict):  # bp.sweep={} or {"when": "before_bp", ...}
            bp["sweep"] = LimbSweepParams(**bp["sweep"])
        out["bp"] = BPParams(**bp)
    return out


def csv_column(path, name):
    """One column of a result CSV as floats (NaN for empty cells)."""
    with open(path, newline="") as f:
        return np.array([float(r[name]) if r[name] != "" else np.nan for r in csv.DictReader(f)])


def run_product(expert_path, work, camera, masks, fps, workers, overrides=None, quick=False, job_overrides=None):
    """The batch's job on one clip (RegistrationParams ``overrides`` on the defaults, or ``quick``'s tiny BP;
    RegistrationJob fields ``job_overrides``); (report, registration arrays, seconds)."""
    from sportreg.core.job import RegistrationJob
    from sportreg.core.refinement.registration import RegistrationParams
    from sportreg.sportreg_addon.pipeline import run_job
    work.mkdir(parents=True, exist_ok=True)
    (work / "camera.json").write_text(json.dumps(camera.to_dict()))
    np.savez_compressed(work / "masks.npz", silhouettes=masks)
    from bench_real_pairs import quick_registration
    params = (quick_registration(workers) if quick else
              RegistrationParams(n_workers=workers, **(overrides or {})))
    job = RegistrationJob(str(expert_path), str(work / "out"), camera_path=str(work / "camera.json"),
                          masks_path=str(work / "masks.npz"), registration=params,
                          save_blend=False, export_comparison=False, **(job_overrides or {}))
    t0 = time.perf_counter()
    res = run_job(job)
    if res.status != "ok":
        raise RuntimeError(f"{work}: {res.message}")
    report = json.loads((work / "out" / "report.json").read_text())
    return report, np.load(work / "out" / "registration.npz"), time.perf_counter() - t0


def filmed(sk, body, motion, camera, work, fps):
    """The clip's exact masks, rendered once per motion and camera (kept in ``work`` under their digest)."""
    from sportreg.sportreg_addon.video import VideoParams, render_performer_video
    digest = hashlib.sha256(json.dumps(camera.to_dict(), sort_keys=True).encode() + motion.root_translation_m.tobytes()
                            + motion.local_rotations_wxyz.tobytes()).hexdigest()[:16]
    kept = work / f"filmed-{digest}.npz"
    if kept.is_file():
        return np.load(kept)["silhouettes"]
    masks = render_performer_video(sk, body, motion, camera, work / "video.mp4", VideoParams(fps=fps),
                                   rng=0).silhouettes
    work.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(kept, silhouettes=masks)
    return masks


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, nargs=2, default=(160, 120), metavar=("W", "H"))
    p.add_argument("--motion", choices=("golf", "pitch"), default="golf")
    p.add_argument("--frames", type=int, nargs=2, default=None, metavar=("FIRST", "LAST"),
                   help="the performer's frames filmed (golf: 64_04's, default 20-90; pitch: the retimed pitch's, "
                        "default 50-125)")
    p.add_argument("--faults", default=None, help="comma-separated faults of the motion (default: all)")
    p.add_argument("--views", default="face_on,down_the_line,oblique")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--work", default=None, help="folder for the clips (default: a temporary one)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a RegistrationParams field for the product (e.g. n_passes=2, bp.prior_deg=20); repeatable")
    p.add_argument("--job", action="append", metavar="NAME=VALUE",
                   help="a RegistrationJob field for the product (e.g. working_person_height_px=0); repeatable")
    p.add_argument("--json", default=None)
    p.add_argument("--quick", action="store_true", help="a tiny BP, to check the code paths (figures meaningless)")
    args = p.parse_args(argv)
    load_sportreg()
    overrides = registration_overrides(args.set)
    job_overrides = {k: json.loads(v) for k, _, v in (pair.partition("=") for pair in args.job or ())}
    import bpy
    from sportreg.core.body.joint_angles import angle_difference_deg, joint_angles_deg
    from sportreg.core.phase_mapping import phase_timing_errors
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.body.skeleton import PostureSequence
    from sportreg.core.phases import detect_phases
    from sportreg.core.synthetic.faults import (GOLF_FAULTS, PITCH_FAULTS, apply_fault, fault_visibility_px,
                                                side_angle, standard_views)
    from sportreg.core.synthetic.real_pairs import oracle_correspondence, warped_motion
    from sportreg.sportreg_addon.adapter import load_reference
    import bench_real_pairs as rp

    bpy.ops.wm.read_factory_settings(use_empty=True)
    work = Path(args.work or tempfile.mkdtemp(prefix="sportreg-faults-"))
    work.mkdir(parents=True, exist_ok=True)
    if args.motion == "golf":
        expert_path, frames, distance_m, catalogue = EXPERT, args.frames or (20, 90), 5.5, GOLF_FAULTS
        perf = load_reference(PERFORMER).postures
    else:  # the real pitch against itself retimed (bench_real_pairs' pitch cases, without their faults)
        pitch = next(c for c in rp.CASES if c.expert == rp.PITCH)
        expert_path, frames, distance_m, catalogue = (rp.trim_bvh(rp.PITCH, work / "expert.bvh", *pitch.expert_frames),
                                                      args.frames or (50, 125), pitch.distance_m, PITCH_FAULTS)
        perf, _ = warped_motion(load_reference(rp.PITCH).postures, *pitch.warp)
    expert = load_reference(expert_path)
    sk = expert.skeleton
    truth = perf.select(np.arange(frames[0], frames[1] + 1))
    phases = detect_phases(sk, truth, motion=args.motion)
    body = rp.body_for(sk)
    views = {k: v for k, v in standard_views(sk, truth, phases.handedness, *args.size, distance_m=distance_m).items()
             if k in args.views.split(",")}
    unknown = set(args.faults.split(",") if args.faults else ()) - set(catalogue)
    if unknown:
        p.error(f"unknown {args.motion} fault(s) {sorted(unknown)}")
    faults = [catalogue[n] for n in (args.faults.split(",") if args.faults else catalogue)]
    fps = expert.postures.fps
    oracle = oracle_correspondence(sk, expert.postures, truth).correspondence
    true_dev = posture_error_deg(sk, expert.postures.select(oracle), truth).per_bone_deg
    expert_angles = joint_angles_deg(sk, expert.postures.select(oracle))
    figures, rows = {"motion": args.motion, "phases": phases.frames(),
                     "registration_overrides": {k: str(v) for k, v in overrides.items()},
                     "job_overrides": job_overrides}, []

    def product_postures(reg):
        return PostureSequence(reg["performer_root_translation_m"], reg["performer_local_rotations_wxyz"], fps)

    for view, camera in views.items():
        clean_dir = work / view / "clean"
        masks = filmed(sk, body, truth, camera, clean_dir, fps)
        report, reg, seconds = run_product(expert_path, clean_dir, camera, masks, fps, args.workers, overrides,
                                           args.quick, job_overrides)
        prod_clean = product_postures(reg)
        reported = reg["per_bone_error_deg"]
        low = true_dev < DEVIATING_DEG
        figures[f"{view}.clean"] = {
            "posture_error_deg": float(np.mean(posture_error_deg(sk, truth, prod_clean).mean_deg)),
            "oracle_replay_deg": float(np.mean(posture_error_deg(sk, truth, expert.postures.select(oracle)).mean_deg)),
            "false_alarm_deg": float(np.nanmean((reported - true_dev)[low])),
            "stage3_per_frame_s": float(report["figures"]["stages34"]["timings_s"]["stage3"]) / truth.n_frames,
            "case_seconds": seconds, "phase_error_frames": phase_timing_errors(phases, report["phases"]["events"])}
        print(f"{view} clean: posture {figures[f'{view}.clean']['posture_error_deg']:.1f} deg (oracle replay "
              f"{figures[f'{view}.clean']['oracle_replay_deg']:.1f}), false alarm "
              f"{figures[f'{view}.clean']['false_alarm_deg']:.2f} deg, {seconds:.0f} s", flush=True)
        for fault in faults:
            amp = fault.amplitude_range_deg[1]
            faulty, info = apply_fault(sk, truth, fault, amp, phases)
            window = np.arange(info.window[0], info.window[1] + 1)
            px = fault_visibility_px(sk, truth, faulty, camera, window)
            row = {"fault": fault.name, "view": view, "amplitude_deg": amp, "window": list(info.window),
                   "segments": list(info.segments), "visibility_px": px, "visible": px >= VISIBLE_PX}
            if row["visible"]:
                fdir = work / view / fault.name
                _, freg, fsec = run_product(expert_path, fdir, camera, filmed(sk, body, faulty, camera, fdir, fps), fps,
                                            args.workers, overrides, args.quick, job_overrides)
                row["shown_share"] = shown_share(sk, truth, faulty, prod_clean, product_postures(freg),
                                                 info.segments, info.window)
                split = shown_share_split(sk, truth, faulty, prod_clean, product_postures(freg), info.segments,
                                          info.window, camera)
                row.update(image_plane_fraction=split[0], shown_share_in_image=split[1],
                           shown_share_in_depth=split[2])
                mean_err = np.nanmean(freg["per_bone_error_deg"][window], axis=0)
                order = [sk.joint_names[j] for j in np.argsort(-np.nan_to_num(mean_err, nan=-1.0))]
                row["faulty_bone_rank"] = min(order.index(b) + 1 for b in info.segments)
                # The same rank in the truth (the faulty motion against the expert at C_oracle): the best a
                # product can do where the performer's other bones differ from the expert by more.
                true_faulty = np.mean(posture_error_deg(sk, expert.postures.select(oracle), faulty).per_bone_deg[window],
                                      axis=0)
                true_faulty[~np.isfinite(mean_err)] = np.nan  # the bones the product scores
                true_order = [sk.joint_names[j] for j in np.argsort(-np.nan_to_num(true_faulty, nan=-1.0))]
                row["true_faulty_bone_rank"] = min(true_order.index(b) + 1 for b in info.segments)
                row["case_seconds"] = fsec
                if fault.angle:
                    angle = row["fault_angle"] = side_angle(fault.angle, phases.handedness)
                    reported = csv_column(fdir / "out" / "joint_angles.csv", f"difference.{angle}")[window]
                    true_diff = angle_difference_deg(joint_angles_deg(sk, faulty)[angle], expert_angles[angle])[window]
                    row.update(fault_angle_reported_deg=float(np.nanmean(reported)),
                               fault_angle_truth_deg=float(np.mean(true_diff)))
                    row["fault_angle_error_deg"] = abs(row["fault_angle_reported_deg"] - row["fault_angle_truth_deg"])
            rows.append(row)
            angle_note = (f", {row['fault_angle']} reported {row['fault_angle_reported_deg']:+.1f} vs truth "
                          f"{row['fault_angle_truth_deg']:+.1f} deg" if "fault_angle_error_deg" in row else "")
            print(f"  {fault.name:20s} {view:14s} {px:5.1f} px" + (
                f"  shown {row['shown_share']:.2f} (in the image {row['shown_share_in_image']:.2f} of its "
                f"{row['image_plane_fraction']:.2f}, in depth {row['shown_share_in_depth']:.2f}), rank {row['faulty_bone_rank']} (truth "
                f"{row['true_faulty_bone_rank']}){angle_note}" if row["visible"] else
                "  (not visible)"), flush=True)
    visible = [r for r in rows if r["visible"]]
    shares = [r["shown_share"] for r in visible if np.isfinite(r["shown_share"])]
    clean = [v for k, v in figures.items() if k.endswith(".clean")]
    figures["pairs"] = rows
    timing = [e for c in clean for e in c["phase_error_frames"].values()]
    placed = [e for e in timing if e is not None]
    angled = [r["fault_angle_error_deg"] for r in visible if "fault_angle_error_deg" in r]
    figures["overall"] = {
        "n_visible_pairs": len(visible), "n_pairs": len(rows),
        "shown_share_median": float(np.median(shares)) if shares else float("nan"),
        "shown_share_min": float(np.min(shares)) if shares else float("nan"),
        "shown_share_in_image_median": float(np.nanmedian([r["shown_share_in_image"] for r in visible]))
        if visible else float("nan"),
        "shown_share_in_depth_median": float(np.nanmedian([r["shown_share_in_depth"] for r in visible]))
        if visible else float("nan"),
        "image_plane_fraction_median": float(np.nanmedian([r["image_plane_fraction"] for r in visible]))
        if visible else float("nan"),
        "top3_fraction": float(np.mean([r["faulty_bone_rank"] <= 3 for r in visible])) if visible else float("nan"),
        "true_top3_fraction": float(np.mean([r["true_faulty_bone_rank"] <= 3 for r in visible])) if visible
        else float("nan"),
        "false_alarm_deg": float(np.mean([c["false_alarm_deg"] for c in clean])),
        "posture_error_deg": float(np.mean([c["posture_error_deg"] for c in clean])),
        "oracle_replay_deg": float(np.mean([c["oracle_replay_deg"] for c in clean])),
        "stage3_per_frame_s": float(np.median([c["stage3_per_frame_s"] for c in clean])),
        "phase_error_frames_median": float(np.median(placed)) if placed else float("nan"),
        "phase_error_frames_max": float(np.max(placed)) if placed else float("nan"),
        "phase_events_missing": len(timing) - len(placed),
        "fault_angle_error_deg_median": float(np.median(angled)) if angled else float("nan"),
        "fault_angle_within_8deg_fraction": float(np.mean(np.array(angled) <= 8.0)) if angled else float("nan")}
    o = figures["overall"]
    print(f"overall ({o['n_visible_pairs']} visible of {o['n_pairs']}): shown share median "
          f"{o['shown_share_median']:.2f} (target >= 0.7), min {o['shown_share_min']:.2f} (>= 0.4), of the change in "
          f"the image {o['shown_share_in_image_median']:.2f}, in depth {o['shown_share_in_depth_median']:.2f} (the "
          f"image plane holds {o['image_plane_fraction_median']:.2f} of it); "
          f"top-3 {o['top3_fraction']:.2f} (>= 0.8); "
          f"false alarm {o['false_alarm_deg']:.2f} deg (<= 3); clean posture {o['posture_error_deg']:.1f} deg vs "
          f"oracle replay {o['oracle_replay_deg']:.1f}; stage 3 {o['stage3_per_frame_s']:.2f} s per frame; phase "
          f"timing median {o['phase_error_frames_median']:.1f}, max {o['phase_error_frames_max']:.1f} video frames "
          f"(target <= 2; {o['phase_events_missing']} events not placed); fault angle within 8 deg "
          f"{o['fault_angle_within_8deg_fraction']:.2f} (median error {o['fault_angle_error_deg_median']:.1f} deg)")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1, default=float))
    print(f"clips in {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
