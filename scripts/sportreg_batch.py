"""Headless batch: ``python scripts/sportreg_batch.py --reference R --out DIR [--masks M --camera C ...]``.

Runs with the bpy module, or in a real Blender as
``blender -b --python scripts/sportreg_batch.py -- --reference R --out DIR``.
Exit status: 0 ok, 2 bad input or a failed stage (message on stderr; summary.json written either way).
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
    p = argparse.ArgumentParser(description="sportreg: register a performer's video against a reference motion "
                                            "(the stages that exist so far).")
    p.add_argument("--reference", required=True, help="reference motion: .bvh, .fbx, .glb/.gltf or .blend")
    p.add_argument("--out", required=True, help="output folder (created if needed)")
    p.add_argument("--masks", default=None, help="performer's body regions: .npz (silhouettes) or a PNG folder")
    p.add_argument("--camera", default=None, help="camera JSON (a performer case's case.json works)")
    p.add_argument("--video", default=None, help="performer's video (overlays and Blender background)")
    p.add_argument("--truth", default=None, help="performer case folder: compare the results with its truth")
    p.add_argument("--bvh-scale", type=float, default=None,
                   help="metres per BVH unit (default: guessed from the skeleton's height)")
    p.add_argument("--k", type=float, default=1.5, help="stage 2 window factor k (w = ceil(k L / L'))")
    p.add_argument("--yaw-deg", type=float, default=0.0,
                   help="performer's facing relative to the reference, degrees (searched +-30 around it)")
    p.add_argument("--camera-distance-m", type=float, default=5.0, help="default camera distance, metres")
    p.add_argument("--image-size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"),
                   help="default camera image size, pixels")
    p.add_argument("--stages", type=int, choices=(2, 4), default=4,
                   help="with masks: stop after stage 2 (temporal correspondence) or run stages 3-4 too")
    p.add_argument("--max-video-frames", type=int, default=None, help="use only the first N video frames")
    p.add_argument("--no-blend", action="store_true", help="do not write results.blend")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="[sportreg] %(message)s")
    load_sportreg()
    from sportreg.core.alignment import AlignmentParams
    from sportreg.core.errors import SportregError
    from sportreg.sportreg_addon.pipeline import DefaultCameraParams, RegistrationJob, run_job

    def progress(stage, i, n):
        print(f"[sportreg] {i}/{n} {stage}", flush=True)

    try:
        cam = DefaultCameraParams(distance_m=args.camera_distance_m, width_px=args.image_size[0],
                                  height_px=args.image_size[1])
        job = RegistrationJob(args.reference, args.out, args.masks, args.camera, args.video, args.truth,
                              args.bvh_scale, cam, AlignmentParams(k=args.k, initial_yaw_deg=args.yaw_deg),
                              last_stage=args.stages, max_video_frames=args.max_video_frames,
                              save_blend=not args.no_blend)
    except SportregError as exc:
        print(f"sportreg: error: {exc}", file=sys.stderr)
        return 2
    result = run_job(job, progress)
    if result.status != "ok":
        print(f"sportreg: error: {result.message}", file=sys.stderr)
        return 2
    print(f"[sportreg] {result.message}")
    for section, figures in result.figures.items():
        for k, v in figures.items():
            print(f"[sportreg]   {section}.{k}: {v}")
    for k, v in result.outputs.items():
        print(f"[sportreg]   wrote {k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
