"""Benchmark the product on phone-like video: a handheld camera (compensated) at phone resolutions (a working size).

Case: a real performance (CMU 64_04, another golfer's swing; the expert is 63_01) on the full MPFB2 body, rendered in
Blender (Workbench, ``sportreg_addon.video``) over a real background (the median of a Pose2Sim lab video, people
mostly gone), then filmed through a simulated handheld phone (``core.synthetic.handheld``: a pan, a smoothed shake,
a roll of up to 1.5 deg, a zoom from 1.05x to 1.365x of the scene, i.e. 1.3x over the clip; the athlete in frame
from the first frame). The camera given to the product is the first frame's (the reference frame of the motion
compensation). Clips: 1080x1920 (portrait), 1920x1080 and 320x240 (the same performance, camera position and
vertical framing), plus the 320x240 clip filmed by a still camera (the first frame's view throughout): the control.
The product is the batch's own job (``pipeline.run_job``, every default, the clean plate given: a view of the plate
from another handheld position).

Figures per clip and in ``overall``:
* ``motion_error_px_mean`` / ``_max``: the estimated homography against the true one, the largest image-corner
  distance per frame, in the video's pixels;
* ``mask_iou_median``: the product's masks (in the first frame's view) against the true silhouettes brought there,
  the plate given; ``mask_iou_no_plate_median``: the product's own run on the same clip without the plate
  (``no_plate_figures``; ``_first_pass``: before the registered body seeded the second segmentation pass), and
  ``overall`` ``mask_iou_moving_camera_no_plate`` (the median of the moving clips'); ``flag_recall`` (of the frames
  whose true IoU is below 0.8, the share the report's ``mask_quality`` flags) and ``false_flag_rate`` (of the others);
  ``posture_error_deg_no_plate`` against ``posture_error_deg`` (the plate's run);
* ``per_frame_s`` / ``per_frame_cpu_s``: stages 2-4 wall / CPU seconds per video frame of the clip's run (the
  report's "stage 2" + "stages 3-4", ``timings_s`` / ``cpu_timings_s``);
* ``timing`` (``--timing-repeats``, default 2; ``scripts/stage_timing.py``): the 1920x1080 and 320x240 handheld jobs
  run again back to back, alternated (A B B A ...), each in a fresh folder with its segmentation reused, stages 2-4
  computed; per clip the medians over the runs, per stage. ``overall``: ``per_frame_s_1080p`` /
  ``per_frame_s_320x240`` (wall medians), ``per_frame_cpu_s_1080p`` / ``per_frame_cpu_s_320x240`` (CPU medians),
  ``per_frame_wall_ratio_1080p_320x240`` and the target ``per_frame_ratio_1080p_320x240`` (<= 1.3): the ratio of
  the CPU medians. CPU time because the figure asks whether the stages' work grows with the video's size, and on a
  shared machine wall time also counts the time the stages' processes wait while other jobs run (wall 1.1-1.6x the
  CPU time at load 4-6 on 2 cores, varying from run to run); contention still moves CPU time, less (one clip's
  stages 3-4 2.09-2.47 CPU s per frame over five runs), which the interleaving and the medians damp. The wall
  ratio next to it: far from the CPU ratio, the clips' runs met different loads. With
  ``--timing-repeats 0`` the figures come from the clips' own runs, minutes apart (as before);
* ``posture_error_deg``: the recovered posture against the performer's capture (d_B, mean over frames), and
  ``posture_minus_still_deg`` against the still 320x240 control;
* ``working_view``: the crop and scale stages 2-3 ran at;
* the camera solve (``camera_<clip>`` and in ``overall``, medians; ``--camera only`` runs just these): the two phone
  clips from 64_04's address (frames 12-75, ``--quick`` 12-40) run with the true camera, without a camera file (the
  solve) and with the 60 deg guess (the solve off): ``focal_error_rel`` (|solved / true - 1|, target <= 0.10),
  ``camera_height_error_m`` (target <= 0.15), ``guess_focal_error_rel``, ``posture_error_{true,solved,guess}_camera_deg``
  and their differences to the true camera's, ``solve_seconds`` against ``stage2_seconds``.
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
from stage_timing import per_frame_figures, summarise, timed_runs  # noqa: E402

GOLF, GOLF2 = SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh", SHARED_DATA / "cmu_golf" / "64_04_30fps.bvh"
CLIPS = (("handheld_1080x1920", (1080, 1920), True), ("handheld_1920x1080", (1920, 1080), True),
         ("handheld_320x240", (320, 240), True), ("still_320x240", (320, 240), False))
TIMED_CLIPS = ("handheld_1920x1080", "handheld_320x240")  # the per-frame ratio's clips, timed back to back
PERSON_FILL = 0.55  # the performer's standing height as a share of the frame's height (a phone framing)
FRAMES, QUICK_FRAMES = (36, 75), (36, 53)  # 64_04 frames: the backswing to the finish; --quick: to the top


def handheld_params():
    from sportreg.core.synthetic.handheld import HandheldParams
    return HandheldParams(zoom_start=1.05, zoom_end=1.365, pan_px=(40.0, -25.0), shake_px=4.0, roll_deg=1.5)


def phone_camera(sk, truth, size, azimuth_deg=30.0):
    """A camera 4.5 m in front of the performer (``azimuth_deg`` to their left), its field of view framing them at
    PERSON_FILL of the height."""
    from sportreg.core.body.skeleton import facing_azimuth_rad, forward_kinematics
    from sportreg.core.camera.pinhole import look_at_camera
    x = forward_kinematics(sk, truth).joint_xyz_m
    centre = x[:, 0].mean(axis=0)
    target = np.array([centre[0], centre[1], 0.5 * (x[..., 2].min() + x[..., 2].max())])
    az, el, dist = facing_azimuth_rad(sk, truth) + np.radians(azimuth_deg), np.radians(5.0), 4.5
    eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    f_px = PERSON_FILL * size[1] * dist / 1.8
    return look_at_camera(eye, target, fov_x_deg=float(np.degrees(2 * np.arctan(size[0] / 2 / f_px))),
                          width_px=size[0], height_px=size[1])


def make_clip(name, size, handheld, sk, body, truth, work, fps):
    """Files of one clip (video.mp4, plate.png, camera.json) and its truth: the true motion, the true masks in the
    first frame's view."""
    import cv2
    from bench_real_pairs import plate_image
    from sportreg.core.synthetic.handheld import film, handheld_views, true_motion, view_camera
    from sportreg.sportreg_addon.video import VideoParams, render_performer_video
    work.mkdir(parents=True, exist_ok=True)
    camera = phone_camera(sk, truth, size)
    plate = plate_image(*size)
    t0 = time.perf_counter()
    video = render_performer_video(sk, body, truth, camera, None, VideoParams(fps=fps), background=plate,
                                   keep_frames=True, rng=0)
    views = handheld_views(truth.n_frames, size, handheld_params(), rng=1)
    if not handheld:
        views = np.repeat(views[:1], len(views), axis=0)
    writer = cv2.VideoWriter(str(work / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for frame, view in zip(video.frames_bgr, views):
        writer.write(film(frame, view))
    writer.release()
    ref_masks = np.array([film(s.astype(np.uint8), views[0], nearest=True) > 0 for s in video.silhouettes])
    plate_view = views[0] if not handheld else handheld_views(2, size, handheld_params(), rng=9)[1]
    cv2.imwrite(str(work / "plate.png"), film(plate, plate_view))
    (work / "camera.json").write_text(json.dumps(view_camera(camera, views[0]).to_dict()))
    return {"true_motion": true_motion(views), "ref_masks": ref_masks, "render_s": time.perf_counter() - t0}


def frame_iou(masks, truth):
    inter = (masks & truth).reshape(len(masks), -1).sum(1)
    return inter / np.maximum((masks | truth).reshape(len(masks), -1).sum(1), 1)


def iou_median(masks, truth):
    return float(np.median(frame_iou(masks, truth)))


def flag_counts(iou, report, prefix=""):
    """The report's mask-quality flags against the true per-frame IoU (below 0.8: a frame that should be flagged)."""
    quality = report.get("mask_quality") or {}
    flagged = np.zeros(len(iou), bool)
    flagged[quality.get("flagged_frames", [])] = True
    bad = iou < 0.8
    return {f"{prefix}n_frames": len(iou), f"{prefix}n_bad_frames": int(bad.sum()),
            f"{prefix}n_bad_flagged": int((bad & flagged).sum()), f"{prefix}n_good_flagged": int((~bad & flagged).sum()),
            f"{prefix}mask_quality_render_iou": quality.get("render_iou")}


def no_plate_figures(expert_path, work, ref_masks, workers, sk, truth, segmentation=None):
    """The product's own run on the clip without its plate: the masks (the final ones, and the first pass before the
    registered body seeded the second), the quality flags against the true per-frame IoU (below 0.8: should be
    flagged), and the posture error; keys end in ``_no_plate`` where the plate run has the same figure."""
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.body.skeleton import PostureSequence
    from sportreg.core.job import RegistrationJob
    from sportreg.core.refinement.registration import RegistrationParams
    from sportreg.sportreg_addon.pipeline import run_job
    out = work / "out_no_plate"
    from sportreg.core.segmentation.params import SegmentationParams
    job = RegistrationJob(str(expert_path), str(out), camera_path=str(work / "camera.json"),
                          video_path=str(work / "video.mp4"), registration=RegistrationParams(n_workers=workers),
                          segmentation=segmentation or SegmentationParams(), save_blend=False,
                          export_comparison=False, comparison_video=False)
    t0 = time.perf_counter()
    res = run_job(job)
    fig = {"no_plate_status": str(res.status), "no_plate_seconds": time.perf_counter() - t0}
    if res.status != "ok":
        fig["no_plate_message"] = res.message
        return fig
    report = json.loads((out / "report.json").read_text())
    iou = frame_iou(np.load(out / "masks.npz")["silhouettes"], ref_masks)
    fig["mask_iou_no_plate_median"] = float(np.median(iou))
    fig["mask_iou_no_plate_frames"] = np.round(iou, 4).tolist()
    if (out / "masks_first_pass.npz").is_file():
        fig["mask_iou_no_plate_first_pass_median"] = iou_median(np.load(out / "masks_first_pass.npz")["silhouettes"],
                                                                ref_masks)
    fig.update(flag_counts(iou, report), no_plate_timings_s=report["timings_s"])
    reg = np.load(out / "registration.npz")
    product = PostureSequence(reg["performer_root_translation_m"], reg["performer_local_rotations_wxyz"], truth.fps)
    fig["posture_error_deg_no_plate"] = float(np.mean(posture_error_deg(sk, truth, product).mean_deg))
    return fig


def no_plate_overall(figures):
    """``overall`` figures of the runs without a plate: the masks' IoU (median over the moving clips of their
    medians), flag recall and false flags over every frame of every clip, the posture error against the plate's."""
    ran = [f for n, f in figures.items() if n not in ("pose2sim", "ghost_case") and "mask_iou_no_plate_median" in f]
    moving = [f for f in ran if f["handheld"]]
    o = {}
    if moving:
        o["mask_iou_moving_camera_no_plate"] = float(np.median([f["mask_iou_no_plate_median"] for f in moving]))
        first = [f["mask_iou_no_plate_first_pass_median"] for f in moving if "mask_iou_no_plate_first_pass_median" in f]
        if first:
            o["mask_iou_moving_camera_no_plate_first_pass"] = float(np.median(first))
    if ran:  # every judged run: without the plate, and with it where it ran
        runs = [(f, "") for f in ran] + [(f, "plate_") for f in ran if "plate_n_frames" in f]
        bad = sum(f[p + "n_bad_frames"] for f, p in runs)
        good = sum(f[p + "n_frames"] for f, p in runs) - bad
        o["flag_recall"] = sum(f[p + "n_bad_flagged"] for f, p in runs) / bad if bad else None
        o["false_flag_rate"] = sum(f[p + "n_good_flagged"] for f, p in runs) / good if good else None
        o["n_frames_below_0_8"], o["n_frames_at_or_above_0_8"] = bad, good
        both = [f for f in ran if "posture_error_deg" in f]
        if both:
            o["posture_error_deg_no_plate"] = float(np.mean([f["posture_error_deg_no_plate"] for f in both]))
            o["posture_error_deg_plate"] = float(np.mean([f["posture_error_deg"] for f in both]))
            o["posture_no_plate_minus_plate_deg"] = o["posture_error_deg_no_plate"] - o["posture_error_deg_plate"]
    return o


def run_clip(name, size, handheld, expert_path, sk, expert, truth, body, work, workers):
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.body.skeleton import PostureSequence
    from sportreg.core.job import RegistrationJob
    from sportreg.core.refinement.registration import RegistrationParams
    from sportreg.core.synthetic.handheld import corner_error_px
    from sportreg.sportreg_addon.pipeline import run_job
    made = make_clip(name, size, handheld, sk, body, truth, work, expert.fps)
    job = RegistrationJob(str(expert_path), str(work / "out"), camera_path=str(work / "camera.json"),
                          video_path=str(work / "video.mp4"), clean_plate_path=str(work / "plate.png"),
                          registration=RegistrationParams(n_workers=workers), save_blend=False,
                          export_comparison=False)
    t0 = time.perf_counter()
    res = run_job(job)
    seconds = time.perf_counter() - t0
    report = json.loads((work / "out" / "report.json").read_text())
    fig = {"size_px": list(size), "handheld": handheld, "n_video_frames": truth.n_frames, "status": res.status,
           "message": res.message, "case_seconds": seconds, "render_s": made["render_s"],
           "warnings": report.get("warnings", []), "working_view": report.get("working_view")}
    fig.update(no_plate_figures(expert_path, work, made["ref_masks"], workers, sk, truth))
    if res.status != "ok":
        return fig
    motion = report.get("camera_motion")
    if motion is not None:
        est = np.array([f["homography"] for f in motion["frames"]])
        err = corner_error_px(est, made["true_motion"], size)
        fig.update(motion_error_px_mean=float(err.mean()), motion_error_px_max=float(err.max()),
                   max_scale=float(max(f["scale"] for f in motion["frames"])),
                   max_rotation_deg=float(max(abs(f["rotation_deg"]) for f in motion["frames"])))
    masks = np.load(work / "out" / "masks.npz")["silhouettes"]
    fig["mask_iou_median"] = iou_median(masks, made["ref_masks"])
    fig.update(flag_counts(frame_iou(masks, made["ref_masks"]), report, "plate_"))
    per_frame = per_frame_figures(report)
    fig.update(per_frame_s=per_frame["wall_s"], per_frame_cpu_s=per_frame["cpu_s"], timings_s=report["timings_s"],
               cpu_timings_s=report.get("cpu_timings_s"))
    reg = np.load(work / "out" / "registration.npz")
    product = PostureSequence(reg["performer_root_translation_m"], reg["performer_local_rotations_wxyz"], truth.fps)
    fig["posture_error_deg"] = float(np.mean(posture_error_deg(sk, truth, product).mean_deg))
    return fig


def pose2sim_figures(n_cameras, work):
    """The real Pose2Sim videos (no truth masks): segmentation without a plate (its time, status, people seen), and
    pose2sim_camNN_overlay.png in ``work`` to look at (8 frames, the performer's mask in green)."""
    import cv2
    from sportreg.core.io.video import read_video
    from sportreg.core.segmentation import segment_video_file
    from sportreg.core.segmentation.masks import overlay
    out = {}
    work.mkdir(parents=True, exist_ok=True)
    for cam in range(1, n_cameras + 1):
        path = SHARED_DATA / "pose2sim_single" / f"cam{cam:02d}.mp4"
        t0 = time.perf_counter()
        res = segment_video_file(path)
        seconds = time.perf_counter() - t0
        fig = out[path.stem] = {"status": str(res.status), "message": res.message, "seconds": seconds,
                                "n_person_tracks": res.n_person_tracks, "frames_flagged": res.frames_flagged,
                                "n_frames": 0 if res.masks is None else len(res.masks)}
        if res.masks is not None:
            frames, _ = read_video(path)
            picks = np.linspace(0, len(res.masks) - 1, 8).round().astype(int)
            tiles = [cv2.resize(overlay(frames[i], res.masks[i]), None, fx=0.25, fy=0.25) for i in picks]
            png = work / f"pose2sim_{path.stem}_overlay.png"
            cv2.imwrite(str(png), cv2.hconcat(tiles))
            fig["overlay_png"] = str(png)
            fig["mask_area_fraction_median"] = float(np.median(res.masks.mean(axis=(1, 2))))
        print(f"pose2sim {path.stem}: {fig['status']}, {seconds:.0f} s, {fig['n_person_tracks']} person tracks",
              flush=True)
    return out


def ghost_case_figures(sk, body, performer, work):
    """Issue 21's ghost case: a still camera, face-on, a plain backdrop, the performer's whole swing from the address
    (64_04 frames 0-96, the address held to ~f27); segmentation only (no registration): the median background
    against the "uncovered" one, no plate given, against the true silhouettes."""
    from sportreg.core.segmentation import SegmentationParams, segment_video
    from sportreg.sportreg_addon.video import VideoParams, render_performer_video
    camera = phone_camera(sk, performer, (320, 240), azimuth_deg=0.0)
    t0 = time.perf_counter()
    video = render_performer_video(sk, body, performer, camera, None, VideoParams(), keep_frames=True, rng=0)
    fig = {"n_frames": performer.n_frames, "size_px": [320, 240], "render_s": time.perf_counter() - t0}
    for name, params in (("median", SegmentationParams(background_method="median")), ("uncovered", SegmentationParams())):
        t0 = time.perf_counter()
        res = segment_video(video.frames_bgr, params)
        iou = frame_iou(res.masks, video.silhouettes)
        fig[name] = {"status": str(res.status), "mask_iou_median": float(np.median(iou)),
                     "frames_below_0_8": int((iou < 0.8).sum()), "seconds": time.perf_counter() - t0}
    print(f"ghost case: IoU median {fig['median']['mask_iou_median']:.3f} (median background) -> "
          f"{fig['uncovered']['mask_iou_median']:.3f} (uncovered)", flush=True)
    return fig


def timing_figures(args, sk, body, truth, work):
    """The per-frame ratio's runs (``scripts/stage_timing.py``): TIMED_CLIPS' jobs (as run_clip's, without the
    comparison video) timed back to back, interleaved, ``args.timing_repeats`` times; the clips' files are made
    where ``work`` lacks them."""
    from sportreg.core.job import RegistrationJob
    from sportreg.core.refinement.registration import RegistrationParams
    sizes = {name: (size, handheld) for name, size, handheld in CLIPS}
    for name in TIMED_CLIPS:
        if not all((work / name / f).is_file() for f in ("video.mp4", "plate.png", "camera.json")):
            make_clip(name, sizes[name][0], sizes[name][1], sk, body, truth, work / name, truth.fps)

    def make_job(name, out, last_stage):
        clip = work / name
        return RegistrationJob(str(GOLF), str(out), camera_path=str(clip / "camera.json"),
                               video_path=str(clip / "video.mp4"), clean_plate_path=str(clip / "plate.png"),
                               registration=RegistrationParams(n_workers=args.workers), save_blend=False,
                               export_comparison=False, comparison_video=False, last_stage=last_stage)
    runs = timed_runs(make_job, TIMED_CLIPS, work / "timing", args.timing_repeats)
    return {"runs": runs, "median": summarise(runs)}


def ratio_overall(o, per_clip):
    """``overall``'s per-frame figures from per-clip ``wall_s`` / ``cpu_s`` (the timing runs' medians, or the clips'
    own runs); the target is the CPU ratio (module docstring)."""
    hi, lo = (per_clip[name] for name in TIMED_CLIPS)
    o.update(per_frame_s_1080p=hi["wall_s"], per_frame_s_320x240=lo["wall_s"],
             per_frame_wall_ratio_1080p_320x240=hi["wall_s"] / lo["wall_s"])
    if hi["cpu_s"] and lo["cpu_s"]:
        o.update(per_frame_cpu_s_1080p=hi["cpu_s"], per_frame_cpu_s_320x240=lo["cpu_s"],
                 per_frame_ratio_1080p_320x240=hi["cpu_s"] / lo["cpu_s"])


# The camera solve (issue 21 item 2): the handheld phone clips with the address in them (the solve needs still frames;
# 64_04's address ends near frame 27), run three ways: with the true camera (frame 0's), without a camera file (the
# solve) and with today's guess (a 60 deg field of view, the solve off).
CAMERA_CLIPS = (("handheld_1080x1920", (1080, 1920)), ("handheld_1920x1080", (1920, 1080)))
CAMERA_FRAMES, CAMERA_QUICK_FRAMES = (12, 75), (12, 40)


def camera_case(name, size, sk, body, truth, work, workers):
    """Figures of one clip: the solved camera against the true one, and the posture error with each camera."""
    from sportreg.core.body.posture_error import posture_error_deg
    from sportreg.core.body.skeleton import PostureSequence, forward_kinematics
    from sportreg.core.camera.pinhole import PinholeCamera
    from sportreg.core.camera.solve import CameraSolveParams
    from sportreg.core.camera.sources import estimate_camera
    from sportreg.core.job import RegistrationJob
    from sportreg.core.refinement.registration import RegistrationParams
    from sportreg.sportreg_addon.pipeline import run_job
    make_clip(name, size, True, sk, body, truth, work, truth.fps)
    true_cam = PinholeCamera.from_dict(json.loads((work / "camera.json").read_text()))
    floor_z = float(body.posed_vertices(forward_kinematics(sk, truth))[..., 2].min())
    fig = {"size_px": list(size), "n_video_frames": truth.n_frames, "true_focal_px": true_cam.fx_px,
           "true_height_m": float(true_cam.center_world_m[2] - floor_z)}
    for mode in ("true", "solved", "guess"):
        out = work / f"out_{mode}"
        job = RegistrationJob(str(GOLF), str(out), camera_path=str(work / "camera.json") if mode == "true" else None,
                              video_path=str(work / "video.mp4"), clean_plate_path=str(work / "plate.png"),
                              registration=RegistrationParams(n_workers=workers), save_blend=False,
                              export_comparison=False, comparison_video=False,
                              camera_solve=CameraSolveParams(enabled=mode == "solved"))
        res = run_job(job)
        report = json.loads((out / "report.json").read_text())
        fig[f"{mode}_status"] = str(res.status)
        if res.status != "ok":
            fig[f"{mode}_message"] = res.message
            continue
        reg = np.load(out / "registration.npz")
        product = PostureSequence(reg["performer_root_translation_m"], reg["performer_local_rotations_wxyz"],
                                  truth.fps)
        fig[f"posture_error_{mode}_camera_deg"] = float(np.mean(posture_error_deg(sk, truth, product).mean_deg))
        cam = report["camera"]
        if mode == "solved":
            solve = cam.get("solve", {})
            fig.update(solve_status=solve.get("status"), solve_message=solve.get("message"),
                       # A rerun in the same --work reuses the cache: its times are not the stages'.
                       solve_seconds=(report["timings_s"].get("camera solve")
                                      if report["cache"].get("camera_solve") == "computed" else None),
                       stage2_seconds=(report["timings_s"].get("stage 2")
                                       if report["cache"].get("stage2") == "computed" else None),
                       focal_rel_uncertainty=solve.get("focal_rel_uncertainty"),
                       height_uncertainty_m=solve.get("height_uncertainty_m"), solved_focal_px=cam.get("focal_px"),
                       solved_height_m=cam.get("height_m"), solved_tilt_deg=cam.get("tilt_deg"))
            fig["focal_error_rel"] = abs(cam["focal_px"] / true_cam.fx_px - 1)
            if cam.get("height_m") is not None:
                fig["camera_height_error_m"] = abs(cam["height_m"] - fig["true_height_m"])
        elif mode == "guess":
            guess = estimate_camera(*size, job.camera_estimate).camera
            fig["guess_focal_error_rel"] = abs(guess.fx_px / true_cam.fx_px - 1)
    for mode in ("solved", "guess"):
        if f"posture_error_{mode}_camera_deg" in fig and "posture_error_true_camera_deg" in fig:
            fig[f"posture_{mode}_minus_true_camera_deg"] = (fig[f"posture_error_{mode}_camera_deg"]
                                                            - fig["posture_error_true_camera_deg"])
    return fig


def camera_figures(args, figures, overall, sk, body, work):
    """The camera solve's clips (``camera_<clip>`` in the figures) and their medians in ``overall``."""
    from sportreg.sportreg_addon.adapter import load_reference
    first, last = CAMERA_QUICK_FRAMES if args.quick else CAMERA_FRAMES
    truth = load_reference(GOLF2).postures.select(np.arange(first, last + 1))
    cases = []
    for name, size in CAMERA_CLIPS:
        f = figures[f"camera_{name}"] = camera_case(name, size, sk, body, truth, work / f"camera_{name}",
                                                     args.workers)
        cases.append(f)
        print(f"camera {name}: solve {f.get('solve_status')}; focal error {f.get('focal_error_rel', float('nan')):.3f} "
              f"(60 deg guess {f.get('guess_focal_error_rel', float('nan')):.3f}), height error "
              f"{f.get('camera_height_error_m', float('nan')):.3f} m; posture {f.get('posture_error_true_camera_deg')}"
              f" true / {f.get('posture_error_solved_camera_deg')} solved / {f.get('posture_error_guess_camera_deg')}"
              f" guess deg; solve {f.get('solve_seconds')} s, stage 2 {f.get('stage2_seconds')} s", flush=True)
    for key in ("focal_error_rel", "camera_height_error_m", "guess_focal_error_rel", "posture_error_true_camera_deg",
                "posture_error_solved_camera_deg", "posture_error_guess_camera_deg",
                "posture_solved_minus_true_camera_deg", "posture_guess_minus_true_camera_deg", "solve_seconds",
                "stage2_seconds"):
        values = [f[key] for f in cases if f.get(key) is not None]
        if values:
            overall[key] = float(np.median(values))
    overall["camera_n_frames"] = truth.n_frames


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=None, help="write the figures there")
    p.add_argument("--quick", action="store_true", help=f"{QUICK_FRAMES[1] - QUICK_FRAMES[0] + 1} frames instead "
                                                        f"of {FRAMES[1] - FRAMES[0] + 1} (a check, not the figures)")
    p.add_argument("--clips", default=None, help=f"comma-separated clip names (default: all of "
                                                 f"{', '.join(c[0] for c in CLIPS)})")
    p.add_argument("--work", default=None, help="folder for the clips' files (default: a temporary one)")
    p.add_argument("--workers", type=int, default=2, help="stage-3 processes")
    p.add_argument("--ghost", action="store_true", help="also issue 21's ghost case (a still face-on swing against a "
                                                         "plain backdrop, segmentation only)")
    p.add_argument("--pose2sim", type=int, default=0, help="also segment the first N real Pose2Sim videos (no plate; "
                                                          "time and overlays); --clips none: only those")
    p.add_argument("--timing-repeats", type=int, default=2,
                   help="times the per-frame ratio's two clips are timed again back to back, alternated (0: take "
                        "the clips' own runs)")
    p.add_argument("--timing-only", action="store_true",
                   help="only the per-frame ratio's timing runs (the clips' files in --work are reused)")
    p.add_argument("--camera", choices=("also", "only", "no"), default="also",
                   help="the camera solve's clips (run with the true camera, solved, and the 60 deg guess): also, "
                        "only them, or not")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    clips = CLIPS if not args.clips else [c for c in CLIPS if c[0] in args.clips.split(",")]
    work = Path(args.work or tempfile.mkdtemp(prefix="sportreg-phone-"))
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    from bench_real_pairs import body_for
    from sportreg.sportreg_addon.adapter import load_reference
    expert = load_reference(GOLF)
    sk = expert.skeleton
    first, last = QUICK_FRAMES if args.quick else FRAMES
    truth = load_reference(GOLF2).postures.select(np.arange(first, last + 1))
    body = body_for(sk)
    figures = {}
    if args.camera == "only" or args.timing_only:
        clips = []
    for name, size, handheld in clips:
        f = figures[name] = run_clip(name, size, handheld, GOLF, sk, expert.postures, truth, body, work / name,
                                     args.workers)
        line = f"{name}: {f['status']}"
        if f["status"] == "ok":
            line += (f"; posture {f['posture_error_deg']:.1f} deg; masks IoU {f['mask_iou_median']:.3f} (no plate "
                     f"{f.get('mask_iou_no_plate_median')}, posture {f.get('posture_error_deg_no_plate')}); stages 2-4 {f['per_frame_s']:.2f} s per frame at "
                     f"{f['working_view']['size_px']}")
            if "motion_error_px_mean" in f:
                line += f"; motion error {f['motion_error_px_mean']:.2f} px mean, {f['motion_error_px_max']:.2f} max"
        else:
            line += f": {f['message']}"
        print(line + f"; {f['case_seconds']:.0f} s", flush=True)
    if args.ghost:
        figures["ghost_case"] = ghost_case_figures(sk, body, load_reference(GOLF2).postures.select(np.arange(97)),
                                                   work / "ghost")
    if args.pose2sim:
        figures["pose2sim"] = pose2sim_figures(args.pose2sim, work / "pose2sim")
    ok = {n: f for n, f in figures.items() if f.get("status") == "ok" and "handheld" in f}
    o = figures["overall"] = {"n_frames": truth.n_frames, "quick": args.quick}
    moving = [f for f in ok.values() if f["handheld"]]
    if moving:
        o["motion_error_px_mean"] = float(np.mean([f["motion_error_px_mean"] for f in moving]))
        o["motion_error_px_max"] = float(np.max([f["motion_error_px_max"] for f in moving]))
        o["mask_iou_moving_camera_plate"] = float(np.mean([f["mask_iou_median"] for f in moving]))
        o["posture_error_deg"] = float(np.mean([f["posture_error_deg"] for f in moving]))
    if "still_320x240" in ok:
        still = ok["still_320x240"]["posture_error_deg"]
        o["still_posture_error_deg"] = still
        for f in moving:
            f["posture_minus_still_deg"] = f["posture_error_deg"] - still
        if moving:
            o["posture_minus_still_deg"] = o["posture_error_deg"] - still
    if args.timing_repeats > 0 and (args.timing_only or all(n in ok for n in TIMED_CLIPS)):
        figures["timing"] = timing_figures(args, sk, body, truth, work)
        ratio_overall(o, figures["timing"]["median"])
    elif all(n in ok for n in TIMED_CLIPS):
        ratio_overall(o, {n: {"wall_s": ok[n]["per_frame_s"], "cpu_s": ok[n]["per_frame_cpu_s"]} for n in TIMED_CLIPS})
    o.update(no_plate_overall(figures))
    if args.camera != "no" and not args.timing_only:
        camera_figures(args, figures, o, sk, body, work)
    print("overall: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in o.items()))
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    print(f"clip files in {work}" + (f"; figures in {args.json}" if args.json else ""))
    return figures


if __name__ == "__main__":
    main()
