"""Benchmark stage 3 on the paper's synthetic protocol: best-candidate and first-candidate posture error.

For the CMU golf swing and the CMU baseball pitch: ``--postures`` postures at regular intervals,
silhouettes of the MPFB2 solver body at 160x120, initial posture = truth with every moving joint angle
changed by U[-20, 20] deg; BP + depth-flip candidates; d_B of the best and the first candidate against the
truth (mean, std, min, max), how often the best is a flipped one, time per frame (median).
Paper: mean 7 deg, std 2.6, range 2-15. Targets here: mean <= 5 deg, max <= 12 deg, <= 2 s per frame.
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

MOTIONS = {"golf": SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh",
           "baseball": SHARED_DATA / "cmu_baseball" / "124_01_30fps.bvh"}


def stats(values):
    v = np.asarray(values, dtype=float)
    return {"mean_deg": float(v.mean()), "std_deg": float(v.std()), "min_deg": float(v.min()),
            "max_deg": float(v.max())}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--postures", type=int, default=110)
    p.add_argument("--candidates", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    from sportreg.core.bp import BPParams, run_bp
    from sportreg.core.candidates import make_candidates
    from sportreg.core.joint_limits import cmu_default_limits
    from sportreg.core.mpfb2_body import mpfb2_body
    from sportreg.core.posture_error import posture_error_deg
    from sportreg.core.synthetic_protocol import ProtocolParams, make_protocol_set, protocol_camera
    from sportreg.sportreg_addon.adapter import load_reference
    figures = {}
    for name, path in MOTIONS.items():
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ref = load_reference(path)
        body = mpfb2_body(ref.skeleton, SHARED_DATA / "mpfb2", decimate_to_triangles=3500)
        limits = cmu_default_limits(ref.skeleton)
        camera = protocol_camera(ref.skeleton, ref.postures, 160, 120)
        ps = make_protocol_set(ref.skeleton, ref.postures, body, camera,
                               ProtocolParams(n_postures=args.postures, seed=args.seed))
        best, first, init_err, flipped, seconds = [], [], [], [], []
        for i in range(len(ps.frames)):
            truth, initial = ps.truth.select([i]), ps.initial.select([i])
            t0 = time.perf_counter()
            bp, tree = run_bp(ref.skeleton, body, initial, ps.masks[i], camera, BPParams(seed=args.seed + i),
                              limits)
            cs = make_candidates(tree, bp, ps.masks[i], camera, limits, n_candidates=args.candidates)
            seconds.append(time.perf_counter() - t0)
            errs = [posture_error_deg(ref.skeleton, truth, c).mean_deg[0] for c in cs.postures]
            k = int(np.argmin(errs))
            best.append(errs[k])
            first.append(errs[0])
            flipped.append(bool(cs.flipped[k]))
            init_err.append(posture_error_deg(ref.skeleton, truth, initial).mean_deg[0])
        figures[name] = {"n_images": len(best), "best_candidate": stats(best), "first_candidate": stats(first),
                         "initial_posture": stats(init_err), "best_is_flipped_fraction": float(np.mean(flipped)),
                         "per_frame_s": float(np.median(seconds))}
        f = figures[name]
        print(f"{name}: {len(best)} images; initial error {f['initial_posture']['mean_deg']:.1f} deg; first candidate "
              f"{f['first_candidate']['mean_deg']:.1f} +- {f['first_candidate']['std_deg']:.1f}; best candidate "
              f"{f['best_candidate']['mean_deg']:.1f} +- {f['best_candidate']['std_deg']:.1f} (range "
              f"{f['best_candidate']['min_deg']:.1f}-{f['best_candidate']['max_deg']:.1f}); best is flipped in "
              f"{100 * f['best_is_flipped_fraction']:.0f}%; {f['per_frame_s']:.2f} s per frame")
    figures["overall"] = {
        "best_candidate_mean_deg": float(np.mean([figures[m]["best_candidate"]["mean_deg"] for m in MOTIONS])),
        "best_candidate_max_deg": float(max(figures[m]["best_candidate"]["max_deg"] for m in MOTIONS)),
        "per_frame_s": float(np.median([figures[m]["per_frame_s"] for m in MOTIONS]))}
    o = figures["overall"]
    print(f"overall: best candidate mean {o['best_candidate_mean_deg']:.1f} deg (target <= 5), max "
          f"{o['best_candidate_max_deg']:.1f} (target <= 12); {o['per_frame_s']:.2f} s per frame (target <= 2)")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()
