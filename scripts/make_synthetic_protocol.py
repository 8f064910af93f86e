"""The paper's synthetic protocol (section 8): 110 postures per motion rendered as input images.

For the CMU golf swing and the CMU baseball pitch: truth postures, initial postures (every joint
angle changed by U[-20, 20] deg), silhouettes and part-label maps (MPFB2 body, numpy renderer,
320x240), saved per motion as ``DIR/<motion>/protocol.npz`` plus PNG masks; prints how many
images contain self-occlusion and near depth ambiguity. ``--json PATH`` writes the counts.
"""

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

MOTIONS = {"golf": SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh",
           "baseball": SHARED_DATA / "cmu_baseball" / "124_01_30fps.bvh"}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--postures", type=int, default=110)
    p.add_argument("--body", choices=("mpfb2", "mannequin"), default="mpfb2")
    p.add_argument("--azimuth-deg", type=float, default=30.0, help="camera azimuth from the body's front")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    from sportreg.core.body.model import mannequin
    from sportreg.core.synthetic.protocol import ProtocolParams, make_protocol_set, protocol_camera
    from sportreg.sportreg_addon.adapter import load_reference
    figures = {}
    for name, path in MOTIONS.items():
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ref = load_reference(path)
        if args.body == "mpfb2":
            from sportreg.core.body.mpfb2 import mpfb2_body
            body = mpfb2_body(ref.skeleton, SHARED_DATA / "mpfb2")
        else:
            body = mannequin(ref.skeleton)
        camera = protocol_camera(ref.skeleton, ref.postures, azimuth_deg=args.azimuth_deg)
        ps = make_protocol_set(ref.skeleton, ref.postures, body, camera,
                               ProtocolParams(n_postures=args.postures, seed=args.seed))
        folder = Path(args.out) / name
        (folder / "masks").mkdir(parents=True, exist_ok=True)
        for i, m in enumerate(ps.masks):
            cv2.imwrite(str(folder / "masks" / f"{i:04d}.png"), m.astype(np.uint8) * 255)
        np.savez_compressed(folder / "protocol.npz", frames=ps.frames, labels=ps.labels,
                            truth_root_translation_m=ps.truth.root_translation_m,
                            truth_local_rotations_wxyz=ps.truth.local_rotations_wxyz,
                            initial_root_translation_m=ps.initial.root_translation_m,
                            initial_local_rotations_wxyz=ps.initial.local_rotations_wxyz,
                            self_occluded=ps.self_occluded, depth_ambiguous=ps.depth_ambiguous,
                            worst_occluded_fraction=ps.worst_occluded_fraction,
                            min_bone_to_ray_deg=ps.min_bone_to_ray_deg)
        (folder / "camera.json").write_text(json.dumps({"camera": camera.to_dict(), "body": body.name}, indent=2))
        n = len(ps.frames)
        figures[name] = {"n_images": n, "n_self_occluded": int(ps.self_occluded.sum()),
                         "n_depth_ambiguous": int(ps.depth_ambiguous.sum()),
                         "n_both": int((ps.self_occluded & ps.depth_ambiguous).sum()),
                         "n_part_hidden_90pct": int((ps.worst_occluded_fraction >= 0.9).sum()),
                         "median_worst_occluded_fraction": float(np.median(ps.worst_occluded_fraction))}
        f = figures[name]
        print(f"{name}: {n} images ({body.name} body); self-occlusion in {f['n_self_occluded']}, near depth "
              f"ambiguity (a bone within 15 deg of the view ray) in {f['n_depth_ambiguous']}, both in {f['n_both']}; "
              f"a part >= 90% hidden in {f['n_part_hidden_90pct']}")
    figures["overall"] = {key: int(sum(f[key] for f in figures.values()))
                          for key in ("n_images", "n_self_occluded", "n_depth_ambiguous", "n_both",
                                      "n_part_hidden_90pct")}
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()
