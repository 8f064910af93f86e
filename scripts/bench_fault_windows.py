"""Stage 3 alone on the fault windows of ``bench_faults`` clips: a quick measure of a stage-3 change (minutes, not
the quarter hour of ``bench_faults``).

Reads a ``bench_faults.py --work DIR`` folder (its clips' exact masks, cameras, and the product's stage-2 result
``out/alignment.npz`` per clip) and runs stage 3 (``refinement.registration._stage3_frame``, the product's
RegistrationParams with ``--set`` overrides) on every frame of each fault's full-amplitude window, on the clean
clip and on the faulty one, from the stage-2 start. Figures, per fault and in ``overall`` (means over the faults):
* ``shown_share`` / ``shown_share_in_image`` / ``shown_share_in_depth`` / ``image_plane_fraction``: as in
  ``bench_faults``, with each clip's first candidate as the result (no stage 4);
* ``posture_error_deg``: the faulty clip's first candidates against the faulty truth (d_B, mean over the window),
  and ``start_posture_error_deg``, the stage-2 start's: the baseline a stage 3 must beat;
  ``clean_posture_error_deg`` / ``clean_start_posture_error_deg``: the same on the clean clip (a change must not
  worsen it);
* ``faulty_bone_error_deg``: the faulty bones' d_B alone; ``silhouette_distance``: the median d_S;
* ``stage3_s_per_frame``: the wall time of one frame's stage 3 (one process), mean over all frames run;
* ``--start-blend A`` moves each start a fraction A of the way to the truth (0: the product's start; 1: the truth),
  to see how far from the truth stage 3 still finds it.

    .venv/bin/python scripts/bench_fault_windows.py --work DIR --view face_on [--set bp.prior_deg=20] --json out.json
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import load_sportreg  # noqa: E402
from bench_faults import EXPERT, PERFORMER, registration_overrides, shown_share, shown_share_split  # noqa: E402


def blend(a, b, alpha):
    """Posture sequence ``a`` moved ``alpha`` of the way to ``b`` (local rotations along the shortest turn, root
    translation linearly)."""
    from sportreg.core.body.rotations import quat_conjugate, quat_multiply, quat_to_rotvec, rotvec_to_quat
    from sportreg.core.body.skeleton import PostureSequence
    if alpha == 0:
        return a
    d = quat_multiply(quat_conjugate(a.local_rotations_wxyz), b.local_rotations_wxyz)
    q = quat_multiply(a.local_rotations_wxyz, rotvec_to_quat(alpha * quat_to_rotvec(d)))
    return PostureSequence(a.root_translation_m + alpha * (b.root_translation_m - a.root_translation_m), q, a.fps)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", required=True, help="a bench_faults --work folder (run bench_faults first)")
    p.add_argument("--view", default="face_on")
    p.add_argument("--faults", default="chicken_wing,early_extension,straight_trail_knee")
    p.add_argument("--frames", type=int, nargs=2, default=(20, 90), metavar=("FIRST", "LAST"),
                   help="the performer's frames the clips film (bench_faults --frames)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="as bench_faults --set; repeatable")
    p.add_argument("--start-blend", type=float, default=0.0)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    load_sportreg()
    from sportreg.core.body.asset import make_body
    from sportreg.core.body.joint_limits import cmu_default_limits
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.body.skeleton import PostureSequence
    from sportreg.core.camera.pinhole import PinholeCamera
    from sportreg.core.phases import detect_phases
    from sportreg.core.refinement.registration import RegistrationParams, _stage3_frame
    from sportreg.core.synthetic.faults import GOLF_FAULTS, apply_fault
    from sportreg.core.temporal.alignment import transformed_postures
    from sportreg.sportreg_addon.adapter import load_reference

    work = Path(args.work) / args.view
    if not (work / "clean" / "out" / "alignment.npz").is_file():
        raise SystemExit(f"{work}: no clean clip with its stage-2 result; run bench_faults.py --work {args.work} first")
    overrides = registration_overrides(args.set)
    params = RegistrationParams(n_workers=1, **overrides)
    expert = load_reference(EXPERT)
    sk = expert.skeleton
    clean = load_reference(PERFORMER).postures.select(np.arange(args.frames[0], args.frames[1] + 1))
    phases = detect_phases(sk, clean, motion="golf")
    camera = PinholeCamera.from_dict(json.loads((work / "clean" / "camera.json").read_text()))
    body, limits = make_body(sk, "mpfb2_solver"), cmu_default_limits(sk)

    def stage3(case, frames, truth):
        al = np.load(work / case / "out" / "alignment.npz")
        start = transformed_postures(sk, expert.postures, al["correspondence"], al["yaw_deg"], al["translation_m"],
                                     al["pivot_m"])
        start = blend(start, truth, args.start_blend)
        masks = np.load(work / case / "masks.npz")["silhouettes"]
        firsts, dists = [], []
        for t in frames:
            t3 = time.perf_counter()
            cs = _stage3_frame(sk, body, start.select([t]), masks[t], camera, params, limits, int(t))
            stage3_s.append(time.perf_counter() - t3)
            firsts.append(cs.postures[0])
            dists.append(cs.distances[0])
        result = PostureSequence(np.concatenate([f.root_translation_m for f in firsts]),
                                 np.concatenate([f.local_rotations_wxyz for f in firsts]), clean.fps)
        return result, start.select(frames), float(np.median(dists))

    t0, stage3_s = time.perf_counter(), []
    figures = {"view": args.view, "start_blend": args.start_blend,
               "registration_overrides": {k: str(v) for k, v in overrides.items()}}
    for name in args.faults.split(","):
        fault = GOLF_FAULTS[name]
        faulty, info = apply_fault(sk, clean, fault, fault.amplitude_range_deg[1], phases)
        if not (work / name / "out" / "alignment.npz").is_file():
            print(f"{name}: not in {work} (not visible in this view, or not run)")
            continue
        frames = np.arange(info.window[0], info.window[1] + 1)
        window = (0, len(frames) - 1)
        res_c, start_c, _ = stage3("clean", frames, clean)
        res_f, start_f, d_s = stage3(name, frames, faulty)
        tc, tf = clean.select(frames), faulty.select(frames)
        split = shown_share_split(sk, tc, tf, res_c, res_f, info.segments, window, camera)
        seg = [sk.index(b) for b in info.segments]
        err = posture_error_deg(sk, tf, res_f)
        row = {"shown_share": shown_share(sk, tc, tf, res_c, res_f, info.segments, window),
               "image_plane_fraction": split[0], "shown_share_in_image": split[1], "shown_share_in_depth": split[2],
               "posture_error_deg": float(np.mean(err.mean_deg)),
               "start_posture_error_deg": float(np.mean(posture_error_deg(sk, tf, start_f).mean_deg)),
               "clean_posture_error_deg": float(np.mean(posture_error_deg(sk, tc, res_c).mean_deg)),
               "clean_start_posture_error_deg": float(np.mean(posture_error_deg(sk, tc, start_c).mean_deg)),
               "faulty_bone_error_deg": float(np.mean(err.per_bone_deg[:, seg])), "silhouette_distance": d_s,
               "n_frames": len(frames)}
        figures[name] = row
        print(f"{name:20s} shown {row['shown_share']:.2f} (in the image {row['shown_share_in_image']:.2f} of its "
              f"{row['image_plane_fraction']:.2f}, in depth {row['shown_share_in_depth']:.2f}); posture "
              f"{row['posture_error_deg']:.2f} deg (start {row['start_posture_error_deg']:.2f}, clean clip "
              f"{row['clean_posture_error_deg']:.2f}), faulty bones "
              f"{row['faulty_bone_error_deg']:.1f} deg, d_S {d_s:.3f}", flush=True)
    rows = [v for v in figures.values() if isinstance(v, dict) and "shown_share" in v]
    keys = ("shown_share", "shown_share_in_image", "shown_share_in_depth", "posture_error_deg",
            "start_posture_error_deg", "clean_posture_error_deg", "clean_start_posture_error_deg", "faulty_bone_error_deg", "silhouette_distance")
    figures["overall"] = {k: float(np.mean([r[k] for r in rows])) for k in keys} if rows else {}
    figures["overall"]["seconds"] = time.perf_counter() - t0
    figures["overall"]["stage3_s_per_frame"] = float(np.mean(stage3_s)) if stage3_s else float("nan")
    o = figures["overall"]
    if rows:
        print(f"overall ({len(rows)} faults): shown {o['shown_share']:.3f} (in the image {o['shown_share_in_image']:.2f}, "
              f"in depth {o['shown_share_in_depth']:.2f}), posture {o['posture_error_deg']:.2f} deg (start "
              f"{o['start_posture_error_deg']:.2f}), faulty bones {o['faulty_bone_error_deg']:.1f} deg, "
              f"{o['seconds']:.0f} s, stage 3 {o['stage3_s_per_frame']:.2f} s per frame")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
