"""Benchmark stage 3 on the paper's synthetic protocol: best-candidate and first-candidate posture error.

For the CMU golf swing and the CMU baseball pitch: ``--postures`` postures at regular intervals,
silhouettes of the MPFB2 solver body, initial posture = truth with every moving joint angle changed by
U[-20, 20] deg; BP + depth-flip candidates; d_B of the best and the first candidate against the truth
(mean, std, min, max), how often the best is a flipped one, time per frame (median), per image size.
At 320x240 a 30 cm bone across the view spans ~36 px, the paper's scale; 160x120 is half of it. The camera
is ``--azimuth-deg`` (30) from the motion's front (``skeleton.facing_azimuth_rad``).

Baseline in the same run, the *projection floor*: candidates assembled by ``candidates.assemble`` from
the true joint projections plus Gaussian noise of ``--floor-noise-px`` px per axis, with the true depth
order of every segment (an oracle for everything but 2D precision). It is what d_B costs when the
joint projections are off by that much, whatever finds them (with no prior on the posture). Also at the
``--floor-sweep-px`` noise levels, for comparison with BP's own 2D error. Also printed: BP's own 2D error, the
median distance in px between the segment ends of the best candidate and of the truth.
With ``--energy-floor-scales``, the *energy floor*: stage 3's steps after BP (contour fit, descent) started at
the truth itself, at each similarity scale: how far from the truth the minimum of stage 3's energy lies.
Diagnostics: the best candidate's error over the bones at least ``LONG_BONE_PX`` long and over the shorter ones
(and d_B were the long ones exact), and how often stage 3's energy (``bp.posture_energy``) is lower at the truth
than at BP's first candidate (whether the energy or the search keeps BP from the truth). With ``--basin-deg``,
the best candidate from starts perturbed by those amounts instead of 20 deg (first ``--basin-postures`` postures):
how far from the truth a start may lie for stage 3 to reach it.
Paper: mean 7 deg, std 2.6, range 2-15. Targets here: mean <= 5 deg, max <= 12 deg, <= 2 s per frame
at 160x120.
"""

import argparse
import json
from dataclasses import replace
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

LONG_BONE_PX = 10.0  # bones at least this long (across the view) count as resolved by the image
MOTIONS = {"golf": SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh",
           "baseball": SHARED_DATA / "cmu_baseball" / "124_01_30fps.bvh"}


def stats(values):
    v = np.asarray(values, dtype=float)
    return {"mean_deg": float(v.mean()), "std_deg": float(v.std()), "min_deg": float(v.min()),
            "max_deg": float(v.max())}


def stage3_params(args, i):
    """BPParams of image i, from the command line (the main run and the basin runs alike)."""
    from sportreg.core.postures.bp import BPParams
    params = BPParams(seed=args.seed + i, n_starts=args.starts)
    if args.no_polish:
        params = replace(params, polish=None)
    if args.no_contour_fit:
        params = replace(params, contour_fit=None)
    return params


def run_basin(ref, body, limits, camera, args):
    """Best-candidate d_B by the start's perturbation (the first ``--basin-postures`` postures): how far from the
    truth a start may lie for stage 3 to reach it."""
    from sportreg.core.postures.bp import run_bp
    from sportreg.core.postures.candidates import make_candidates
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.synthetic.protocol import ProtocolParams, make_protocol_set
    out = {}
    for pert in args.basin_deg:
        ps = make_protocol_set(ref.skeleton, ref.postures, body, camera, ProtocolParams(
            n_postures=args.postures, perturbation_deg=pert, seed=args.seed))
        best, init = [], []
        for i in range(min(args.basin_postures, len(ps.frames))):
            truth, initial = ps.truth.select([i]), ps.initial.select([i])
            bp, tree = run_bp(ref.skeleton, body, initial, ps.masks[i], camera, stage3_params(args, i), limits)
            cs = make_candidates(tree, bp, ps.masks[i], camera, limits, n_candidates=args.candidates)
            best.append(min(posture_error_deg(ref.skeleton, truth, c).mean_deg[0] for c in cs.postures))
            init.append(posture_error_deg(ref.skeleton, truth, initial).mean_deg[0])
        out[f"{pert:g}"] = {"n_images": len(best), "initial_mean_deg": float(np.mean(init)),
                            "best_candidate_mean_deg": float(np.mean(best)), "best_candidate_max_deg": float(np.max(best))}
    return out


def run_size(name, ref, body, limits, size, args):
    from sportreg.core.postures.bp import BodyTree, posture_energy, run_bp
    from sportreg.core.postures.contour_fit import contour_fit
    from sportreg.core.postures.polish import polish
    from sportreg.core.postures.candidates import assemble, depth_signs, make_candidates, segment_ends
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.body.skeleton import forward_kinematics
    from sportreg.core.synthetic.protocol import ProtocolParams, make_protocol_set, protocol_camera
    sk = ref.skeleton
    camera = protocol_camera(sk, ref.postures, *size, azimuth_deg=args.azimuth_deg)
    ps = make_protocol_set(sk, ref.postures, body, camera, ProtocolParams(n_postures=args.postures, seed=args.seed))
    rng = np.random.default_rng(args.seed)
    best, first, init_err, flipped, seconds, uv_err, per_bone, bone_px = [], [], [], [], [], [], [], []
    energies = []  # per image: (truth, first candidate) x (energy, d_S, prior term)
    node_uv_err = {}  # BP node -> its segment end's 2D error in the best candidate, px, per image
    sweep = {noise: [] for noise in args.sweep_noise_px}
    floor = {scale: [] for scale in args.energy_floor_scales}
    for i in range(len(ps.frames)):
        truth, initial = ps.truth.select([i]), ps.initial.select([i])
        t0 = time.perf_counter()
        params = stage3_params(args, i)
        bp, tree = run_bp(sk, body, initial, ps.masks[i], camera, params, limits)
        cs = make_candidates(tree, bp, ps.masks[i], camera, limits, n_candidates=args.candidates)
        seconds.append(time.perf_counter() - t0)
        errs = [posture_error_deg(sk, truth, c) for c in cs.postures]
        k = int(np.argmin([e.mean_deg[0] for e in errs]))
        best.append(errs[k].mean_deg[0])
        per_bone.append(errs[k].per_bone_deg[0])
        # Each bone's length in px were it across the view at its head's depth: how well the image can resolve it.
        depth_m = camera.world_to_camera(forward_kinematics(sk, truth).joint_xyz_m[0])[:, 2]
        bone_px.append(sk.bone_lengths_m() * 0.5 * (camera.fx_px + camera.fy_px) / depth_m)
        first.append(errs[0].mean_deg[0])
        flipped.append(bool(cs.flipped[k]))
        init_err.append(posture_error_deg(sk, truth, initial).mean_deg[0])
        # Which posture stage 3's energy prefers: the truth or what BP found (its prior is centred on the start).
        energies.append([posture_energy(tree, p, ps.masks[i], camera, params) for p in (truth, cs.postures[0])])
        # The projection floor and BP's 2D error, against the truth's own tree.
        true_tree = BodyTree(sk, body, truth)
        ends = segment_ends(true_tree)
        seg = [k for k, e in enumerate(ends) if e is not None]
        true_uv = np.zeros((len(ends), 2))
        for s in seg:
            true_uv[s] = camera.project(true_tree.x0[s] + true_tree.r0[s] @ ends[s])[0]
        signs = depth_signs(true_tree, camera, ends)
        for noise in args.sweep_noise_px:
            noisy = true_uv + rng.normal(scale=noise, size=true_uv.shape)
            r, x, _ = assemble(true_tree, true_tree.r0, true_tree.x0, camera, signs, noisy)
            sweep[noise].append(posture_error_deg(sk, truth, true_tree.posture(r, x)).mean_deg[0])
        cand_tree = BodyTree(sk, body, cs.postures[k])
        cand_uv = np.array([camera.project(cand_tree.x0[s] + cand_tree.r0[s] @ ends[s])[0] for s in seg])
        off = np.linalg.norm(cand_uv - true_uv[seg], axis=1)
        uv_err.append(float(np.median(off)))
        for s, e in zip(seg, off):
            node_uv_err.setdefault(sk.joint_names[true_tree.nodes[s]], []).append(float(e))
        # The energy floor: stage 3's steps after BP (the contour fit, the descent) started at the truth, with the
        # prior centred on the initial posture (BP's tree): how far the energy's own minimum lies from the truth.
        for scale in args.energy_floor_scales:
            fp = replace(params, similarity_scale=scale)
            est = contour_fit(tree, truth, ps.masks[i], camera, fp, limits, fp.contour_fit).posture
            est = polish(tree, est, ps.masks[i], camera, fp, fp.polish)[0]
            floor[scale].append(posture_error_deg(sk, truth, est).mean_deg[0])
    basin = run_basin(ref, body, limits, camera, args) if args.basin_deg else {}
    per_bone = np.array(per_bone)
    scored = ~np.isnan(per_bone).all(axis=0)
    bones = np.full(per_bone.shape[1], np.nan)
    bones[scored] = np.nanmean(per_bone[:, scored], axis=0)
    worst = np.argsort(-np.where(scored, bones, -1))[:6]
    # Bones the image resolves (>= LONG_BONE_PX) and the rest: the short ones (spine and neck segments, head,
    # feet, toes, clavicles) bound d_B from below even where every long bone were exact.
    long_bone = scored & (np.median(bone_px, axis=0) >= LONG_BONE_PX)
    short_bone = scored & ~long_bone
    f = {"n_images": len(best), "best_candidate": stats(best), "first_candidate": stats(first),
         "initial_posture": stats(init_err), "projection_floor": stats(sweep[args.floor_noise_px]),
         "floor_noise_px": args.floor_noise_px,
         "projection_floor_mean_deg_by_noise_px": {f"{n:g}": float(np.mean(v)) for n, v in sweep.items()}, "best_is_flipped_fraction": float(np.mean(flipped)),
         "energy_floor_mean_deg_by_similarity_scale": {f"{k:g}": float(np.mean(v)) for k, v in floor.items()},
         "segment_end_error_px_median": float(np.median(uv_err)), "per_frame_s": float(np.median(seconds)),
         "segment_end_error_px_median_by_node": {n: float(np.median(v)) for n, v in node_uv_err.items()},
         "best_candidate_per_bone_mean_deg": {sk.joint_names[j]: float(bones[j]) for j in np.nonzero(scored)[0]},
         "best_candidate_long_bones_mean_deg": float(bones[long_bone].mean()),
         "best_candidate_short_bones_mean_deg": float(bones[short_bone].mean()),
         "long_bones": [sk.joint_names[j] for j in np.nonzero(long_bone)[0]],
         "mean_deg_if_long_bones_exact": float(bones[short_bone].sum() / scored.sum()),
         "energy_truth_lower_fraction": float(np.mean([t[0] < e[0] for t, e in energies])),
         "truth_silhouette_distance_mean": float(np.mean([t[1] for t, _ in energies])),
         "truth_prior_energy_mean": float(np.mean([t[2] for t, _ in energies])),
         "first_candidate_silhouette_distance_mean": float(np.mean([e[1] for _, e in energies])),
         "first_candidate_prior_energy_mean": float(np.mean([e[2] for _, e in energies])),
         "azimuth_from_front_deg": args.azimuth_deg, "n_starts": args.starts, "by_perturbation_deg": basin}
    print(f"{name} {size[0]}x{size[1]}: {len(best)} images; initial {f['initial_posture']['mean_deg']:.1f} deg; "
          f"first candidate {f['first_candidate']['mean_deg']:.1f} +- {f['first_candidate']['std_deg']:.1f}; best "
          f"candidate {f['best_candidate']['mean_deg']:.1f} +- {f['best_candidate']['std_deg']:.1f} (range "
          f"{f['best_candidate']['min_deg']:.1f}-{f['best_candidate']['max_deg']:.1f}); best is flipped in "
          f"{100 * f['best_is_flipped_fraction']:.0f}%; segment ends off by {f['segment_end_error_px_median']:.1f} px "
          f"(median); projection floor at {args.floor_noise_px:g} px noise {f['projection_floor']['mean_deg']:.1f} deg "
          f"(ratio best/floor {f['best_candidate']['mean_deg'] / f['projection_floor']['mean_deg']:.2f}); "
          f"{f['per_frame_s']:.2f} s per frame", flush=True)
    print("    projection floor by joint-projection noise: " + ", ".join(
        f"{n:g} px {np.mean(v):.1f} deg" for n, v in sweep.items()), flush=True)
    if floor:
        print("    energy floor (contour fit and descent started at the truth): " + ", ".join(
            f"scale {k:g} {np.mean(v):.1f} deg" for k, v in floor.items()), flush=True)
    print("    segment ends off by node (median px): " + ", ".join(
        f"{n} {v:.1f}" for n, v in f["segment_end_error_px_median_by_node"].items()), flush=True)
    print(f"    best candidate over the {long_bone.sum()} bones >= {LONG_BONE_PX:g} px long "
          f"{f['best_candidate_long_bones_mean_deg']:.1f} deg, over the {short_bone.sum()} shorter ones "
          f"{f['best_candidate_short_bones_mean_deg']:.1f}; d_B with the long ones exact "
          f"{f['mean_deg_if_long_bones_exact']:.1f} deg", flush=True)
    print(f"    stage 3's energy is lower at the truth than at the first candidate in "
          f"{100 * f['energy_truth_lower_fraction']:.0f}% of the images (truth: d_S {f['truth_silhouette_distance_mean']:.3f}, "
          f"prior term {f['truth_prior_energy_mean']:.1f}; first candidate: d_S "
          f"{f['first_candidate_silhouette_distance_mean']:.3f}, prior term {f['first_candidate_prior_energy_mean']:.1f})",
          flush=True)
    if basin:
        print(f"    by the start's perturbation (first {args.basin_postures} postures): " + ", ".join(
            f"+-{k} deg: initial {v['initial_mean_deg']:.1f} -> best candidate {v['best_candidate_mean_deg']:.1f} (max "
            f"{v['best_candidate_max_deg']:.1f})" for k, v in basin.items()), flush=True)
    print("    worst bones (mean deg): " + ", ".join(f"{sk.joint_names[j]} {bones[j]:.0f}" for j in worst), flush=True)
    return f


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--postures", type=int, default=110)
    p.add_argument("--candidates", type=int, default=16)
    p.add_argument("--sizes", default="160x120,320x240", help="image sizes, comma-separated WxH")
    p.add_argument("--motions", default="golf,baseball")
    p.add_argument("--floor-noise-px", type=float, default=0.5)
    p.add_argument("--floor-sweep-px", default="0.25,1,2", help="more noise levels for the floor, comma-separated")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--starts", type=int, default=1, help="BPParams.n_starts: independent BP runs, lowest d_S kept")
    p.add_argument("--no-polish", action="store_true", help="BP without the final descent (core/postures/polish.py)")
    p.add_argument("--no-contour-fit", action="store_true", help="BP without the contour fit (core/postures/contour_fit.py)")
    p.add_argument("--energy-floor-scales", default="",
                   help="similarity scales for the energy floor (stage 3's steps after BP started at the truth), "
                        "comma-separated, e.g. 0.02,0.005; none by default (each costs ~0.6 s per image)")
    p.add_argument("--azimuth-deg", type=float, default=30.0,
                   help="the camera's azimuth from the motion's front (where the hips face on average), degrees")
    p.add_argument("--basin-deg", default="",
                   help="more start perturbations (deg, comma-separated, e.g. 5,10) to run on the first --basin-postures")
    p.add_argument("--basin-postures", type=int, default=30)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    args.energy_floor_scales = [float(v) for v in args.energy_floor_scales.split(",") if v]
    args.basin_deg = [float(v) for v in args.basin_deg.split(",") if v]
    args.sweep_noise_px = sorted({args.floor_noise_px, *(float(v) for v in args.floor_sweep_px.split(",") if v)})
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    from sportreg.core.body.joint_limits import cmu_default_limits
    from sportreg.core.body.asset import make_body
    from sportreg.sportreg_addon.adapter import load_reference
    figures = {}
    motions = args.motions.split(",")
    for name in motions:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ref = load_reference(MOTIONS[name])
        body = make_body(ref.skeleton, "mpfb2_solver")  # the product's body
        limits = cmu_default_limits(ref.skeleton)
        for size in sizes:
            figures[f"{name}_{size[0]}x{size[1]}"] = run_size(name, ref, body, limits, size, args)
    overall = {}
    for size in sizes:
        keys = [f"{m}_{size[0]}x{size[1]}" for m in motions]
        tag = f"{size[0]}x{size[1]}"
        overall[tag] = {
            "best_candidate_mean_deg": float(np.mean([figures[k]["best_candidate"]["mean_deg"] for k in keys])),
            "best_candidate_max_deg": float(max(figures[k]["best_candidate"]["max_deg"] for k in keys)),
            "projection_floor_mean_deg": float(np.mean([figures[k]["projection_floor"]["mean_deg"] for k in keys])),
            "per_frame_s": float(np.median([figures[k]["per_frame_s"] for k in keys]))}
        o = overall[tag]
        print(f"overall {tag}: best candidate mean {o['best_candidate_mean_deg']:.1f} deg (target <= 5), max "
              f"{o['best_candidate_max_deg']:.1f} (target <= 12), projection floor {o['projection_floor_mean_deg']:.1f}; "
              f"{o['per_frame_s']:.2f} s per frame (target <= 2 at 160x120)")
    figures["overall"] = overall
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()
