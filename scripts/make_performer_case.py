"""Make a performer case with ground truth from a reference motion: truth.npz, case.json, video.mp4.

    python scripts/make_performer_case.py --reference REF.bvh --out DIR [--seed 0] [--video-frames 40] ...

The video is rendered in Blender (Workbench); its silhouettes are checked against the truth.
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", required=True, help="reference motion file (.bvh, .fbx, .glb, .blend)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--body", choices=("mannequin", "mpfb2"), default="mannequin", help="body model of the video")
    p.add_argument("--reference-frames", type=int, default=None, help="resample the reference to this many frames")
    p.add_argument("--video-frames", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warp-strength", type=float, default=0.6)
    p.add_argument("--max-deviation-deg", type=float, default=30.0)
    p.add_argument("--deviating-joints", type=int, default=4)
    p.add_argument("--yaw-deg", type=float, default=0.0)
    p.add_argument("--translation-m", type=float, nargs=3, default=(0.0, 0.0, 0.0))
    p.add_argument("--azimuth-deg", type=float, default=0.0, help="camera azimuth from the performer's front")
    p.add_argument("--elevation-deg", type=float, default=5.0)
    p.add_argument("--distance-m", type=float, default=5.0)
    p.add_argument("--size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"))
    p.add_argument("--background", default=None, help="background plate image (resized to the video size)")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    from sportreg.core.body.model import mannequin
    from sportreg.core.errors import SportregError
    from sportreg.core.synthetic.performer_case import PerformerCaseParams, make_performer_case
    from sportreg.core.body.skeleton import resample_postures
    from sportreg.sportreg_addon.adapter import load_reference
    from sportreg.sportreg_addon.cases import write_performer_case
    try:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ref = load_reference(args.reference)
        reference = ref.postures if args.reference_frames is None else resample_postures(ref.postures,
                                                                                         args.reference_frames)
        if args.body == "mpfb2":
            from sportreg.core.body.mpfb2 import mpfb2_body
            body = mpfb2_body(ref.skeleton, SHARED_DATA / "mpfb2")
        else:
            body = mannequin(ref.skeleton)
        params = PerformerCaseParams(
            n_video_frames=args.video_frames, warp_strength=args.warp_strength,
            n_deviating_joints=args.deviating_joints, max_deviation_deg=args.max_deviation_deg, yaw_deg=args.yaw_deg,
            translation_m=tuple(args.translation_m), camera_azimuth_deg=args.azimuth_deg,
            camera_elevation_deg=args.elevation_deg, camera_distance_m=args.distance_m, width_px=args.size[0],
            height_px=args.size[1], seed=args.seed)
        case = make_performer_case(ref.skeleton, reference, params, body=body)
        meta = write_performer_case(case, body, args.out, seed=args.seed, background=args.background)
    except SportregError as exc:
        print(f"sportreg: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {meta['n_video_frames']} video frames for {meta['n_ref_frames']} reference frames, "
          f"true mean error {meta['true_mean_error_deg']:.1f} deg, video silhouette IoU min "
          f"{meta['video']['silhouette_iou_min']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
