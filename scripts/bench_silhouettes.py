"""Benchmark: silhouette renders (numpy, Workbench, gpu offscreen) and the one-part sample hot path.

Bodies: the procedural mannequin of the CMU golf skeleton, and the MPFB2 full and solver bodies when
``core/body/mpfb2.py`` and its data are present. Postures are golf frames, the camera frames the body
to ~80% of the image height. Hot path: N samples of one part (random rotations about its joint), each
composed with the rest of the body, by ``core.imaging.raster.rasterize_part_samples`` and scored by
``core.imaging.silhouette.PartSampleScorer``; baseline in the same run: N separate full renders with
``NumpyRenderer``. Prints medians, ratios and whether the targets are met; ``--json PATH`` writes them.

    .venv/bin/python scripts/bench_silhouettes.py [--repeats 30] [--json out.json]
    blender -b --python scripts/bench_silhouettes.py -- --json out.json
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# Before bpy is imported: keep Blender's user files out of ~/.config.
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-bench-blender-"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

GOLF_BVH = SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh"
MPFB2_DIR = SHARED_DATA / "mpfb2"
SIZES_PX = ((160, 120), (320, 240))
TARGET_NUMPY_SOLVER_MS = 1.5  # per binary silhouette of the solver body at 160x120
TARGET_HOT_PATH_US = 100.0  # per sample at 160x120, N = 100
HOT_PARTS = ("LeftForeArm", "RightUpLeg", "Spine", "Head")  # a limb, a big limb, the trunk, the head
DEFAULT_SOLVER_TRIANGLES = 4000  # unless core.body.mpfb2 names its own solver size


def median_ms(fn, items, repeats):
    """Median wall time of ``fn(item)`` in ms, cycling through ``items`` (one warm-up call)."""
    fn(items[0])
    times = []
    for k in range(repeats):
        t0 = time.perf_counter()
        fn(items[k % len(items)])
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


def framing_camera(verts_m, size_px, yaw_deg=30.0, fill=0.8, fov_x_deg=50.0):
    from sportreg.core.camera.pinhole import look_at_camera
    lo, hi = verts_m.min(axis=0), verts_m.max(axis=0)
    centre = 0.5 * (lo + hi)
    w, h = size_px
    fov_y_rad = 2 * np.arctan(np.tan(np.radians(fov_x_deg) / 2) * h / w)
    dist_m = (hi[2] - lo[2]) / (fill * 2 * np.tan(fov_y_rad / 2)) + 0.3
    a = np.radians(yaw_deg)
    eye = centre + dist_m * np.array([np.sin(a), -np.cos(a), 0.05])
    return look_at_camera(eye, centre, fov_x_deg=fov_x_deg, width_px=w, height_px=h)


def load_bodies(skeleton, solver_triangles):
    """{name: BodyModel}: the mannequin, plus the MPFB2 bodies when that module and its data exist."""
    from sportreg.core.body.model import mannequin
    bodies = {"mannequin": mannequin(skeleton)}
    try:
        from sportreg.core.body import mpfb2 as mpfb2
    except ImportError:
        print("core/body/mpfb2.py not found: MPFB2 bodies skipped")
        return bodies
    if not MPFB2_DIR.is_dir():
        print(f"{MPFB2_DIR} not found: MPFB2 bodies skipped")
        return bodies
    bodies["mpfb2_full"] = mpfb2.mpfb2_body(skeleton, MPFB2_DIR)
    n_tris = getattr(mpfb2, "SOLVER_TRIANGLES", DEFAULT_SOLVER_TRIANGLES) if solver_triangles is None \
        else solver_triangles
    bodies["mpfb2_solver"] = mpfb2.mpfb2_body(skeleton, MPFB2_DIR, decimate_to_triangles=n_tris)
    return bodies


def bench_renders(body, frame_verts, repeats):
    from sportreg.core.imaging.raster import NumpyRenderer
    from sportreg.sportreg_addon.render import OffscreenRenderer, WorkbenchRenderer
    out = {"triangles": int(body.n_triangles), "parts": int(body.n_parts)}
    renderers = {"numpy": NumpyRenderer(body), "workbench": WorkbenchRenderer(body),
                 "offscreen": OffscreenRenderer(body)}
    try:
        for w, h in SIZES_PX:
            items = [(v, framing_camera(v, (w, h))) for v in frame_verts]
            fig = {}
            for name, r in renderers.items():
                fig[f"{name}_ms_per_silhouette"] = median_ms(lambda it: r.render_mask(*it), items, repeats)
                fig[f"{name}_ms_per_label_map"] = median_ms(lambda it: r.render_labels(*it), items, repeats)
            for name in ("workbench", "offscreen"):
                fig[f"{name}_over_numpy_silhouette_time_ratio"] = (fig[f"{name}_ms_per_silhouette"]
                                                                   / fig["numpy_ms_per_silhouette"])
            out[f"{w}x{h}"] = fig
    finally:
        for name in ("workbench", "offscreen"):
            renderers[name].close()
    return out


def part_samples(skeleton, body, pose, frame, part_name, n, rng):
    """Rotations (N, 3, 3) and translations (N, 3) m for one part, about its joint's pose at ``frame``."""
    from scipy.spatial.transform import Rotation
    j = skeleton.index(part_name)
    r_joint = pose.rotation_matrices[frame, j]
    perturb = Rotation.from_rotvec(rng.normal(0.0, np.radians(15.0), (n, 3))).as_matrix()
    return perturb @ r_joint, np.repeat(pose.joint_xyz_m[frame, j][None], n, axis=0)


def bench_hot_path(skeleton, body, pose, n_samples, repeats, rng, part_name):
    from sportreg.core.imaging.raster import NumpyRenderer, rasterize_mask, rasterize_part_samples
    from sportreg.core.imaging.silhouette import PartSampleScorer, silhouette_distance
    frame = pose.joint_xyz_m.shape[0] // 2
    part = body.part_index(part_name)
    local, tris = body.part_vertices(part)
    rot, trans = part_samples(skeleton, body, pose, frame, part_name, n_samples, rng)
    verts = body.posed_vertices(pose, frame)
    rest_tris = body.triangles[body.triangle_part != part]
    in_part = body.vertex_part == part
    numpy_r = NumpyRenderer(body)
    out = {"n_samples": n_samples, "part": part_name, "part_triangles": int(len(tris))}
    for w, h in SIZES_PX:
        cam = framing_camera(verts, (w, h))
        base = rasterize_mask(verts, rest_tris, cam)
        observed = rasterize_mask(body.posed_vertices(pose, frame + 3), body.triangles, cam)

        def full_renders(_):
            v = verts.copy()
            for r_s, t_s in zip(rot, trans):
                v[in_part] = local @ r_s.T + t_s
                numpy_r.render_mask(v, cam)

        def full_renders_scored(_):
            v = verts.copy()
            for r_s, t_s in zip(rot, trans):
                v[in_part] = local @ r_s.T + t_s
                silhouette_distance(numpy_r.render_mask(v, cam), observed)

        def scorer_run(_):
            PartSampleScorer(observed, base, cam).distances(local, tris, rot, trans)

        per = 1e3 / n_samples  # ms per call -> us per sample
        fig = {
            "raster_us_per_sample": per * median_ms(
                lambda _: rasterize_part_samples(base, local, tris, rot, trans, cam), [0], repeats),
            "scorer_us_per_sample": per * median_ms(scorer_run, [0], repeats),
            "baseline_full_render_us_per_sample": per * median_ms(full_renders, [0], max(3, repeats // 5)),
            "baseline_full_render_and_score_us_per_sample": per * median_ms(full_renders_scored, [0],
                                                                            max(3, repeats // 5)),
        }
        fig["raster_speedup_vs_full_renders"] = fig["baseline_full_render_us_per_sample"] / fig["raster_us_per_sample"]
        fig["scorer_speedup_vs_full_renders_and_scores"] = (fig["baseline_full_render_and_score_us_per_sample"]
                                                            / fig["scorer_us_per_sample"])
        out[f"{w}x{h}"] = fig
    return out


def print_figures(title, fig):
    print(f"{title}: " + ", ".join(f"{k} {v:.2f}" for k, v in fig.items() if isinstance(v, float)))


def report(figures):
    sizes = [f"{w}x{h}" for w, h in SIZES_PX]
    for body, fig in figures["silhouettes"].items():
        for size in sizes:
            print_figures(f"{body} ({fig['triangles']} triangles) {size}", fig[size])
    for hot in figures["hot_path"]["parts"].values():
        for size in sizes:
            print_figures(f"hot path {size}, N = {hot['n_samples']} samples of {hot['part']} "
                          f"({hot['part_triangles']} triangles, {figures['hot_path']['body']})", hot[size])
    o = figures["overall"]
    print(f"target numpy silhouette of the solver body ({o['solver_body']}) at 160x120 <= {TARGET_NUMPY_SOLVER_MS} ms: "
          f"{o['numpy_solver_ms_per_silhouette_160x120']:.2f} ms -> "
          f"{'met' if o['numpy_solver_target_met'] else 'NOT met'}")
    print(f"target hot path at 160x120 <= {TARGET_HOT_PATH_US:.0f} us/sample (slowest of {len(HOT_PARTS)} parts): raster "
          f"{o['hot_path_raster_us_per_sample_160x120']:.1f} us -> "
          f"{'met' if o['hot_path_raster_target_met'] else 'NOT met'}; scorer "
          f"{o['hot_path_scorer_us_per_sample_160x120']:.1f} us -> "
          f"{'met' if o['hot_path_scorer_target_met'] else 'NOT met'}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=30, help="timed calls per figure (median reported)")
    p.add_argument("--samples", type=int, default=100, help="N, samples of the one-part hot path")
    p.add_argument("--solver-triangles", type=int, default=None,
                   help=f"triangles of the decimated MPFB2 solver body (default {DEFAULT_SOLVER_TRIANGLES})")
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = p.parse_args(argv)
    load_sportreg()
    import bpy

    from sportreg.core.body.skeleton import forward_kinematics
    from sportreg.sportreg_addon.adapter import load_reference

    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = load_reference(GOLF_BVH)
    pose = forward_kinematics(ref.skeleton, ref.postures)
    bodies = load_bodies(ref.skeleton, args.solver_triangles)
    frames = np.linspace(0, ref.postures.n_frames - 1, 12).astype(int)
    figures = {"bpy_version": bpy.app.version_string, "cpu_count": os.cpu_count(), "repeats": args.repeats,
               "silhouettes": {}}
    for name, body in bodies.items():
        figures["silhouettes"][name] = bench_renders(body, [body.posed_vertices(pose, f) for f in frames],
                                                     args.repeats)
    solver = "mpfb2_solver" if "mpfb2_solver" in bodies else "mannequin"
    parts = {name: bench_hot_path(ref.skeleton, bodies[solver], pose, args.samples, args.repeats,
                                  np.random.default_rng(0), name) for name in HOT_PARTS}
    figures["hot_path"] = {"body": solver, "parts": parts}
    numpy_ms = figures["silhouettes"][solver]["160x120"]["numpy_ms_per_silhouette"]
    # Judge the target on the slowest part.
    hot = {key: max(p["160x120"][key] for p in parts.values()) for key in parts[HOT_PARTS[0]]["160x120"]}
    hot["raster_speedup_vs_full_renders"] = min(p["160x120"]["raster_speedup_vs_full_renders"] for p in parts.values())
    figures["overall"] = {
        "solver_body": solver,
        "numpy_solver_ms_per_silhouette_160x120": numpy_ms,
        "numpy_solver_target_ms": TARGET_NUMPY_SOLVER_MS,
        "numpy_solver_target_met": numpy_ms <= TARGET_NUMPY_SOLVER_MS,
        "hot_path_raster_us_per_sample_160x120": hot["raster_us_per_sample"],
        "hot_path_scorer_us_per_sample_160x120": hot["scorer_us_per_sample"],
        "hot_path_target_us_per_sample": TARGET_HOT_PATH_US,
        "hot_path_raster_target_met": hot["raster_us_per_sample"] <= TARGET_HOT_PATH_US,
        "hot_path_scorer_target_met": hot["scorer_us_per_sample"] <= TARGET_HOT_PATH_US,
        "hot_path_raster_speedup_vs_full_renders_160x120": hot["raster_speedup_vs_full_renders"],
    }
    report(figures)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return figures


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)
