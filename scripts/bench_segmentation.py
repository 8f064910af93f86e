"""Segmentation and camera import on real footage (issue 8).

    .venv/bin/python scripts/bench_segmentation.py [--out DIR] [--json PATH] [--frames 30]

1. Synthetic performers over real plates: the plate of each Pose2Sim camera is the per-pixel
   temporal median of its 100 frames at 272x480 (it holds the standing second person, the clutter
   and a faint ghost of the real performer, all static in the composite). An MPFB2 body playing the
   CMU golf swing and baseball pitch, drifting sideways by ``--drift-m`` over the clip, is rendered
   by Blender Workbench over the plate (exact true silhouettes), written as mp4 and read back
   (compression artefacts included). Segmented (a) with a clean plate recorded like the clips (a
   short mp4 of the empty plate with the same noise, its temporal median) and (b)
   with the background estimated from the clip itself; two variants of (a) measure the refinement
   steps (GrabCut added, 2 iterations in a 2 px band; the edge alpha refinement removed). Mean mask
   IoU against the truth.
2. The real Pose2Sim videos (streamed from the files): segmentation overlays of 5 frames per camera
   and the background model (``DIR/real/overlay_camXX.png``), the world axes (``world_axes.png``), and the
   consistency of the imported Qualisys cameras: the performer's teal cap is found in every view
   (largest teal region), triangulated from all views and reprojected (pixel error per view), and
   predicted in each view from the other three (leave-one-out transfer error).
Prints medians; ``--json`` writes them.
"""

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

P2S = SHARED_DATA / "pose2sim_single"
CAMS = ("cam01", "cam02", "cam03", "cam04")
PLATE_SIZE = (272, 480)  # (W, H): the Pose2Sim aspect (1088x1920) at the segmentation's working height


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="output/bench_segmentation", help="folder for overlays and rendered clips")
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    p.add_argument("--frames", type=int, default=30, help="video frames per synthetic case")
    p.add_argument("--drift-m", type=float, default=1.0, help="sideways drift of the synthetic performer, metres")
    p.add_argument("--cams", nargs="+", default=list(CAMS), help="Pose2Sim cameras to use")
    p.add_argument("--skip-synthetic", action="store_true")
    p.add_argument("--skip-real", action="store_true")
    return p.parse_args(argv)


def median_plate(cam):
    from sportreg.core.io.video import read_video
    frames, _ = read_video(P2S / f"{cam}.mp4")
    small = np.stack([cv2.resize(f, PLATE_SIZE, interpolation=cv2.INTER_AREA) for f in frames])
    return np.median(small, axis=0).astype(np.uint8)


def synthetic_cases(args, out):
    import bpy
    from sportreg.core.camera.pinhole import look_at_camera
    from sportreg.core.body.mpfb2 import mpfb2_body
    from sportreg.core.segmentation.tracks import mask_iou
    from sportreg.core.segmentation import SegmentationParams, overlay, segment_video
    from sportreg.core.body.skeleton import PostureSequence, forward_kinematics, resample_postures
    from sportreg.core.io.video import read_video
    from sportreg.sportreg_addon.adapter import load_reference
    from sportreg.sportreg_addon.video import VideoParams, render_performer_video

    motions = {"golf": SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh",
               "baseball": SHARED_DATA / "cmu_baseball" / "124_01_30fps.bvh"}
    refs = {}
    for name, path in motions.items():
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ref = load_reference(path)
        body = mpfb2_body(ref.skeleton, SHARED_DATA / "mpfb2")
        post = resample_postures(ref.postures, args.frames)
        # The performer drifts sideways so that a background estimated from the clip can hold.
        fk = forward_kinematics(ref.skeleton, post)
        centre = fk.joint_xyz_m[:, 0].mean(axis=0)
        drift = np.zeros((args.frames, 3))
        drift[:, 0] = np.linspace(-args.drift_m / 2, args.drift_m / 2, args.frames)
        root = post.root_translation_m - [centre[0], centre[1], 0.0] + drift
        post = PostureSequence(root, post.local_rotations_wxyz, post.fps)
        z = fk.joint_xyz_m[..., 2]
        target = (0.0, 0.0, 0.5 * (z.min() + z.max()))
        cam = look_at_camera((0.0, -4.0, 1.1), target, fov_x_deg=32.0, width_px=PLATE_SIZE[0],
                             height_px=PLATE_SIZE[1])
        refs[name] = (ref.skeleton, body, post, cam)
    params = SegmentationParams()
    GRABCUT = dataclasses.replace(params, grabcut_iterations=2, grabcut_band_px=2)
    NO_EDGE = dataclasses.replace(params, edge_band_px=0)
    rows = []
    for cam_name in args.cams:
        plate = median_plate(cam_name)
        cv2.imwrite(str(out / f"plate_{cam_name}.png"), plate)
        clean_plate = recorded_clean_plate(plate, out / f"plate_{cam_name}.mp4")
        for k, (motion, (skel, body, post, cam)) in enumerate(refs.items()):
            case = f"{cam_name}_{motion}"
            folder = out / "synthetic" / case
            folder.mkdir(parents=True, exist_ok=True)
            video = render_performer_video(skel, body, post, cam, folder / "video.mp4", VideoParams(fps=30.0),
                                           background=plate, rng=k)
            truth = video.silhouettes
            np.savez_compressed(folder / "truth.npz", silhouettes=truth, plate=clean_plate)
            frames, _ = read_video(folder / "video.mp4")
            row = {"case": case, "n_frames": len(frames), "truth_area_fraction": float(truth.mean())}
            for mode, clean, p in (("clean_plate", clean_plate, params), ("estimated_background", None, params),
                                   ("clean_plate_grabcut", clean_plate, GRABCUT),
                                   ("clean_plate_no_edge_refinement", clean_plate, NO_EDGE)):
                t0 = time.perf_counter()
                res = segment_video(frames, p, clean_plate_bgr=clean)
                ms = 1000 * (time.perf_counter() - t0) / len(frames)
                ious = [mask_iou(m, t) for m, t in zip(res.masks, truth)] if res.masks is not None else [0.0]
                row[mode] = {"status": res.status, "mean_iou": float(np.mean(ious)),
                             "min_iou": float(np.min(ious)), "per_frame_ms": ms}
                pick = np.linspace(0, len(frames) - 1, 5).round().astype(int)
                tiles = []
                for i in pick:
                    img = overlay(frames[i], res.masks[i]) if res.masks is not None else frames[i].copy()
                    cnt, _ = cv2.findContours(truth[i].astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
                    cv2.drawContours(img, cnt, -1, (0, 0, 255), 1)
                    tiles.append(img)
                if mode in ("clean_plate", "estimated_background"):
                    cv2.imwrite(str(folder / f"overlay_{mode}.png"), np.concatenate(tiles, axis=1))
            rows.append(row)
            print(f"  {case:18s} clean plate IoU {row['clean_plate']['mean_iou']:.3f} "
                  f"(min {row['clean_plate']['min_iou']:.3f}, {row['clean_plate']['per_frame_ms']:.0f} ms/frame) | "
                  f"estimated background IoU {row['estimated_background']['mean_iou']:.3f} "
                  f"(min {row['estimated_background']['min_iou']:.3f}, "
                  f"{row['estimated_background']['per_frame_ms']:.0f} ms/frame, "
                  f"{row['estimated_background']['status']})", flush=True)
    summary = {}
    for mode in ("clean_plate", "estimated_background", "clean_plate_grabcut", "clean_plate_no_edge_refinement"):
        summary[mode] = {"mean_iou": float(np.mean([r[mode]["mean_iou"] for r in rows])),
                         "median_case_iou": float(np.median([r[mode]["mean_iou"] for r in rows])),
                         "worst_case_iou": float(np.min([r[mode]["mean_iou"] for r in rows])),
                         "per_frame_ms_median": float(np.median([r[mode]["per_frame_ms"] for r in rows])),
                         "n_ok": int(sum(r[mode]["status"] == "ok" for r in rows))}
    return {"cases": rows, "overall": summary}


def recorded_clean_plate(plate, path, n_frames=10, noise_sd_u8=2.0, seed=0):
    """The clean plate as a user would record it: a short clip of the empty scene (the plate with the
    renders' sensor noise), encoded like the performer clips, read back, temporal median."""
    from sportreg.core.io.video import read_video
    rng = np.random.default_rng(seed)
    h, w = plate.shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
    for _ in range(n_frames):
        noisy = plate.astype(np.float32) + np.float32(noise_sd_u8) * rng.standard_normal(plate.shape, np.float32)
        writer.write(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
    writer.release()
    frames, _ = read_video(path)
    return np.median(frames, axis=0).astype(np.uint8)


def cap_centroid_px(frame):
    """(col, row) centroid of the largest teal region of a frame (the performer's cap), NaN if none."""
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    m = ((hsv[..., 0] >= 80) & (hsv[..., 0] <= 100) & (hsv[..., 1] >= 120) & (hsv[..., 2] >= 80))
    n, _, stats, cent = cv2.connectedComponentsWithStats(m.astype(np.uint8))
    if n > 1:
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[k, cv2.CC_STAT_AREA] >= 800:
            return cent[k] + 0.5  # pixel centres at i + 0.5
    return np.array([np.nan, np.nan])


def real_videos(args, out):
    from sportreg.core.camera.sources import camera_info, fov_deg, load_cameras, triangulate
    from sportreg.core.segmentation import SegmentationParams, overlay, segment_video_file
    from sportreg.core.io.video import read_video

    folder = out / "real"
    folder.mkdir(parents=True, exist_ok=True)
    cams = load_cameras(P2S / "Calib.qca.txt")
    seg_rows, caps, views = {}, {}, []
    for name in args.cams:
        path = P2S / f"{name}.mp4"
        t0 = time.perf_counter()
        res = segment_video_file(path, SegmentationParams())
        n = len(res.frame_flags)
        ms = 1000 * (time.perf_counter() - t0) / n
        pick = set(np.linspace(0, n - 1, 5).round().astype(int).tolist())
        tiles, cap_uv = [], []
        cap = cv2.VideoCapture(str(path))
        for i in range(n):  # a second pass over the file: overlays and the cap, never all frames in memory
            ok, frame = cap.read()
            if not ok:
                break
            cap_uv.append(cap_centroid_px(frame))
            if i in pick:
                img = overlay(frame, res.masks[i]) if res.masks is not None else frame
                tiles.append(cv2.resize(img, (432, 768), interpolation=cv2.INTER_AREA))
            size = (frame.shape[1], frame.shape[0])
        cap.release()
        if res.background_bgr is not None:
            bg = cv2.resize(res.background_bgr, (432, 768), interpolation=cv2.INTER_LINEAR)
            cv2.putText(bg, "background model", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 255, 255), 2)
            tiles.append(bg)
        cv2.imwrite(str(folder / f"overlay_{name}.png"), np.concatenate(tiles, axis=1))
        fg = res.masks.reshape(n, -1).mean(axis=1) if res.masks is not None else np.zeros(1)
        seg_rows[name] = {"status": res.status, "message": res.message, "per_frame_ms": ms, "n_frames": n,
                          "size_px": list(size), "mask_area_fraction_median": float(np.median(fg)),
                          "n_person_tracks": res.n_person_tracks,
                          "camera_shift_px_max": float(np.nanmax(res.frame_camera_shift_px))}
        print(f"  {name}: {res.status} ({res.message}) {ms:.0f} ms/frame at {size[0]}x{size[1]} "
              f"(read, downscale and segment)", flush=True)
        # Pose2Sim's cam01/cam02 videos are 1080 px wide for a 1088 px calibration: taken as cropped.
        info = camera_info(P2S / "Calib.qca.txt", name, image_size_px=size, crop_tolerance_px=8)
        if info.camera.width_px != cams[name].width_px:
            seg_rows[name]["calibration_size_px"] = [cams[name].width_px, cams[name].height_px]
        views.append(info.camera)
        caps[name] = np.array(cap_uv)
    obs = np.stack([caps[n] for n in args.cams], axis=1)  # (N, V, 2)
    errs, loo, zs = [], [], []
    for uv in obs:
        seen = np.isfinite(uv).all(axis=1)
        if seen.sum() < 3:
            continue
        xyz, e = triangulate(views, uv)
        errs.append(e)
        zs.append(xyz[2])
        row = np.full(len(views), np.nan)
        for v in np.nonzero(seen)[0]:
            others = uv.copy()
            others[v] = np.nan
            x2, _ = triangulate(views, others)
            q, _ = views[v].project(x2)
            row[v] = float(np.hypot(*(q - uv[v])))
        loo.append(row)
    errs, loo = np.array(errs), np.array(loo)
    consistency = {
        "n_frames_triangulated": int(len(errs)),
        "reprojection_error_px_median": float(np.nanmedian(errs)),
        "reprojection_error_px_median_per_camera": dict(zip(args.cams, np.nanmedian(errs, axis=0).round(2).tolist())),
        "leave_one_out_error_px_median": float(np.nanmedian(loo)),
        "leave_one_out_error_px_median_per_camera": dict(zip(args.cams, np.nanmedian(loo, axis=0).round(2).tolist())),
        "cap_height_m_median": float(np.median(zs)),
        "image_height_px": int(views[0].height_px),
        "fov_deg": {n: [round(v, 2) for v in fov_deg(c)] for n, c in zip(args.cams, views)},
        "camera_centres_m": {n: c.center_world_m.round(3).tolist() for n, c in zip(args.cams, views)},
    }
    print(f"  cameras: cap triangulated in {len(errs)} frames, reprojection error median "
          f"{consistency['reprojection_error_px_median']:.1f} px, leave-one-out "
          f"{consistency['leave_one_out_error_px_median']:.1f} px (of {views[0].height_px} px), cap height "
          f"{consistency['cap_height_m_median']:.2f} m")
    # The world origin and axes drawn in every view: they must land on the same floor spot.
    tiles = []
    for name, cam in zip(args.cams, views):
        frames, _ = read_video(P2S / f"{name}.mp4", max_frames=1)
        img = frames[0].copy()
        uv, _ = cam.project(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float))
        for j, col in zip((1, 2, 3), ((0, 0, 255), (0, 255, 0), (255, 0, 0))):
            if np.isfinite(uv[[0, j]]).all():
                cv2.line(img, tuple(int(v) for v in uv[0] - 0.5), tuple(int(v) for v in uv[j] - 0.5), col, 6)
        tiles.append(cv2.resize(img, (432, 768), interpolation=cv2.INTER_AREA))
    cv2.imwrite(str(folder / "world_axes.png"), np.concatenate(tiles, axis=1))
    return {"segmentation": seg_rows, "cameras": consistency,
            "overall": {"per_frame_ms_median": float(np.median([r["per_frame_ms"] for r in seg_rows.values()])),
                        "n_ok": int(sum(r["status"] == "ok" for r in seg_rows.values()))}}


def main(argv=None):
    args = parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figures = {}
    t0 = time.perf_counter()
    if not args.skip_synthetic:
        print("synthetic performers over Pose2Sim median plates:", flush=True)
        figures["synthetic"] = synthetic_cases(args, out)
        s = figures["synthetic"]["overall"]
        for mode in s:
            print(f"  {mode}: mean IoU {s[mode]['mean_iou']:.3f} (median case {s[mode]['median_case_iou']:.3f}, "
                  f"worst {s[mode]['worst_case_iou']:.3f}), {s[mode]['per_frame_ms_median']:.0f} ms/frame median, "
                  f"status ok in {s[mode]['n_ok']} of {len(figures['synthetic']['cases'])}")
    if not args.skip_real:
        print("real Pose2Sim videos:", flush=True)
        figures["real"] = real_videos(args, out)
    figures["overall"] = {"seconds": time.perf_counter() - t0}
    if "synthetic" in figures:
        figures["overall"]["synthetic_mean_iou_clean_plate"] = \
            figures["synthetic"]["overall"]["clean_plate"]["mean_iou"]
        figures["overall"]["synthetic_mean_iou_estimated_background"] = \
            figures["synthetic"]["overall"]["estimated_background"]["mean_iou"]
    if "real" in figures:
        figures["overall"]["camera_reprojection_error_px_median"] = \
            figures["real"]["cameras"]["reprojection_error_px_median"]
        figures["overall"]["real_per_frame_ms_median"] = figures["real"]["overall"]["per_frame_ms_median"]
    print(f"overall: {json.dumps(figures['overall'])}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
