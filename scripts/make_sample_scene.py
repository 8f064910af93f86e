"""Regenerates the embedded sample scene (``sample_scenes/``) on purpose.

``sample_swing.bvh``: the procedural CMU-named skeleton and golf-like swing of
``core.sample_motion``, written by Blender's own BVH exporter. Deterministic.
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import REPO, load_sportreg  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(REPO / "sample_scenes"), help="output folder")
    p.add_argument("--frames", type=int, default=60, help="number of frames")
    args = p.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    from sportreg.core.sample_motion import cmu_like_skeleton, procedural_swing
    from sportreg.core.skeleton import BLENDER_TO_BVH, rotate_skeleton
    from sportreg.sportreg_addon.adapter import armature_from_skeleton, write_postures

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


if __name__ == "__main__":
    main()
