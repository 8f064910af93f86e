"""Regenerates the embedded sample scene (``sample_scenes/``) on purpose. Deterministic.

* ``sample_swing.bvh``: the procedural CMU-named skeleton and golf-like swing of
  ``core.synthetic.sample_motion`` (120 frames at 30 fps), written by Blender's own BVH exporter.
* ``performer/``: a performer case made from that BVH as the batch reads it (40 video
  frames, a time warp with the top of the backswing held 3 frames and a 3-frame longer finish,
  joint deviations up to 30 deg, a rigid offset, a camera 20 deg off the performer's front), filmed
  on the full MPFB2 body (the product solves with its 3,500-triangle version): ``video.mp4``
  (Workbench), ``truth.npz`` and ``case.json``.
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import REPO, load_sportreg  # noqa: E402

SAMPLE_CASE = dict(n_video_frames=40, warp_strength=0.6, n_deviating_joints=4, max_deviation_deg=30.0, yaw_deg=15.0,
                   translation_m=(0.3, 0.2, 0.0), camera_azimuth_deg=20.0, width_px=320, height_px=240, seed=0,
                   holds=((0.55, 3), (1.0, 3)))


def sample_body(skeleton):
    """The body that films the sample performer: the full MPFB2 body from the package's asset."""
    from sportreg.core.body.asset import default_body_asset_path
    from sportreg.core.body.mpfb2 import mpfb2_body
    return mpfb2_body(skeleton, default_body_asset_path())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(REPO / "sample_scenes"), help="output folder")
    p.add_argument("--frames", type=int, default=120, help="number of reference frames")
    p.add_argument("--no-video", action="store_true", help="only the reference BVH")
    args = p.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    from sportreg.core.synthetic.performer_case import PerformerCaseParams, make_performer_case
    from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
    from sportreg.core.body.skeleton import BLENDER_TO_BVH, rotate_skeleton
    from sportreg.sportreg_addon.adapter import armature_from_skeleton, load_reference, write_postures
    from sportreg.sportreg_addon.cases import write_performer_case

    bpy.ops.wm.read_factory_settings(use_empty=True)
    # The armature is built lying in BVH axes so that the exported file is a standard Y-up BVH.
    sk_blender = cmu_like_skeleton()
    sk, postures = rotate_skeleton(sk_blender, procedural_swing(sk_blender, n_frames=args.frames), BLENDER_TO_BVH)
    ob = armature_from_skeleton(sk, name="sample_swing")
    write_postures(ob, sk, postures)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "sample_swing.bvh"
    bpy.ops.export_anim.bvh(filepath=str(path), frame_start=1, frame_end=postures.n_frames, global_scale=1.0,
                            rotate_mode="NATIVE", root_transform_only=True)
    print(f"wrote {path}")
    if args.no_video:
        return
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = load_reference(path)
    body = sample_body(ref.skeleton)
    case = make_performer_case(ref.skeleton, ref.postures, PerformerCaseParams(**SAMPLE_CASE), body=body)
    meta = write_performer_case(case, body, out / "performer", seed=0)
    print(f"wrote {out / 'performer'}: true mean error {meta['true_mean_error_deg']:.1f} deg, "
          f"video silhouette IoU min {meta['video']['silhouette_iou_min']:.4f}")


if __name__ == "__main__":
    main()
