"""Benchmark: what the decimated MPFB2 solver body costs in silhouette IoU against the full body.

Poses both bodies on frames of a reference motion (the CMU golf swing by default), rasterises
them with ``core.imaging.raster.rasterize_mask`` from two fixed cameras (front and side of the motion's
mean position) at each image size, and prints the median IoU between the two silhouettes, the
triangle counts and the median rasterisation time. Loading the BVH needs bpy (Blender's importer).
``--json PATH`` writes the figures.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402


def cameras(center_m, distance_m, fov_x_deg, width_px, height_px):
    from sportreg.core.camera.pinhole import look_at_camera
    center = np.asarray(center_m, dtype=float)
    views = {"front": (0.0, -1.0, 0.0), "side": (1.0, 0.0, 0.0)}
    return {name: look_at_camera(center + distance_m * np.array(d), center, fov_x_deg=fov_x_deg, width_px=width_px,
                                 height_px=height_px) for name, d in views.items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", default=str(SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh"))
    p.add_argument("--data-dir", default=str(SHARED_DATA / "mpfb2"), help="MPFB2 data directory")
    p.add_argument("--target-triangles", type=int, default=3500, help="solver body size")
    p.add_argument("--frames", type=int, default=20, help="frames spread evenly over the motion")
    p.add_argument("--distance-m", type=float, default=5.0, help="camera distance from the mean root position")
    p.add_argument("--fov-x-deg", type=float, default=30.0)
    p.add_argument("--sizes", default="160x120,320x240", help="image sizes WxH, comma separated")
    p.add_argument("--json", default=None, help="write figures to this JSON file")
    args = p.parse_args(argv)
    load_sportreg()
    import bpy

    from sportreg.core.body.mpfb2 import mpfb2_body
    from sportreg.core.body.decimation import decimate_body
    from sportreg.core.imaging.raster import rasterize_mask
    from sportreg.core.body.skeleton import forward_kinematics
    from sportreg.sportreg_addon.adapter import load_reference

    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = load_reference(args.reference)
    t0 = time.perf_counter()
    full = mpfb2_body(ref.skeleton, args.data_dir)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    solver = decimate_body(full, target_triangles=args.target_triangles)
    decimate_s = time.perf_counter() - t0
    frames = np.unique(np.linspace(0, ref.postures.n_frames - 1, args.frames).round().astype(int))
    fk = forward_kinematics(ref.skeleton, ref.postures.select(frames))
    center = fk.joint_xyz_m[:, 0].mean(axis=0)
    figures = {"reference": str(args.reference), "frames": [int(f) + ref.postures.start_frame for f in frames],
               "by_size": {}}
    all_iou = []
    for size in args.sizes.split(","):
        w, h = (int(x) for x in size.lower().split("x"))
        ious, t_full, t_solver = [], [], []
        for cam_name, cam in cameras(center, args.distance_m, args.fov_x_deg, w, h).items():
            for k in range(len(frames)):
                t0 = time.perf_counter()
                a = rasterize_mask(full.posed_vertices(fk, k), full.triangles, cam)
                t1 = time.perf_counter()
                b = rasterize_mask(solver.posed_vertices(fk, k), solver.triangles, cam)
                t2 = time.perf_counter()
                union = (a | b).sum()
                ious.append(float((a & b).sum() / union) if union else 1.0)
                t_full.append(t1 - t0)
                t_solver.append(t2 - t1)
        all_iou += ious
        figures["by_size"][f"{w}x{h}"] = {
            "median_iou": float(np.median(ious)), "min_iou": float(np.min(ious)),
            "median_raster_full_ms": 1e3 * float(np.median(t_full)),
            "median_raster_solver_ms": 1e3 * float(np.median(t_solver)), "n_masks": len(ious)}
        s = figures["by_size"][f"{w}x{h}"]
        print(f"{w}x{h}: median IoU {s['median_iou']:.4f} (min {s['min_iou']:.4f}) over {len(ious)} masks; "
              f"raster full {s['median_raster_full_ms']:.1f} ms, solver {s['median_raster_solver_ms']:.1f} ms")
    figures["overall"] = {"triangles_full": full.n_triangles, "triangles_solver": solver.n_triangles,
                          "vertices_full": len(full.vertices_local_m), "vertices_solver": len(solver.vertices_local_m),
                          "median_iou": float(np.median(all_iou)), "min_iou": float(np.min(all_iou)),
                          "build_full_s": build_s, "decimate_s": decimate_s}
    o = figures["overall"]
    print(f"triangles: full {o['triangles_full']}, solver {o['triangles_solver']}; overall median IoU "
          f"{o['median_iou']:.4f} (min {o['min_iou']:.4f}); build {build_s:.2f} s, decimate {decimate_s:.2f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()
