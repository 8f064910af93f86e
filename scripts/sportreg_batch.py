"""Headless batch: ``python scripts/sportreg_batch.py --reference R --out DIR``.

Runs with the bpy module, or in a real Blender as
``blender -b --python scripts/sportreg_batch.py -- --reference R --out DIR``.
Exit status: 0 ok, 2 bad input or failed stage (message on stderr).
"""

import argparse
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import load_sportreg  # noqa: E402


def parse_args(argv):
    if "--" in argv:  # blender -b --python script.py -- args
        argv = argv[argv.index("--") + 1:]
    p = argparse.ArgumentParser(description="sportreg: register a reference motion (stages that exist so far).")
    p.add_argument("--reference", required=True, help="reference motion: .bvh, .fbx, .glb/.gltf or .blend")
    p.add_argument("--out", required=True, help="output folder (created if needed)")
    p.add_argument("--bvh-scale", type=float, default=None,
                   help="metres per BVH unit (default: guessed from the skeleton's height)")
    p.add_argument("--camera-distance-m", type=float, default=5.0, help="default camera distance, metres")
    p.add_argument("--image-size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"),
                   help="default camera image size, pixels")
    p.add_argument("--no-blend", action="store_true", help="do not write reference.blend")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="[sportreg] %(message)s")
    load_sportreg()
    from sportreg.core.errors import SportregError
    from sportreg.sportreg_addon.pipeline import DefaultCameraParams, ReferenceJob, run_reference_job

    def progress(stage, i, n):
        print(f"[sportreg] {i}/{n} {stage}", flush=True)

    try:
        cam = DefaultCameraParams(distance_m=args.camera_distance_m, width_px=args.image_size[0],
                                  height_px=args.image_size[1])
        job = ReferenceJob(args.reference, args.out, args.bvh_scale, cam, save_blend=not args.no_blend)
    except SportregError as exc:
        print(f"sportreg: error: {exc}", file=sys.stderr)
        return 2
    result = run_reference_job(job, progress)
    if result.status != "ok":
        print(f"sportreg: error: {result.message}", file=sys.stderr)
        return 2
    print(f"[sportreg] {result.message}")
    for k, v in result.figures.items():
        print(f"[sportreg]   {k}: {v}")
    for k, v in result.outputs.items():
        print(f"[sportreg]   wrote {k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
