"""Headless batch: ``python scripts/sportreg_batch.py --reference R --out DIR [--video V] [--masks M] [--camera C]``,
or many jobs: ``python scripts/sportreg_batch.py --jobs JOBS.toml --out DIR [--workers N] [--dask-scheduler ADDR]``.

Runs with the bpy module, or in a real Blender as
``blender -b --python scripts/sportreg_batch.py -- --reference R --out DIR``.
Exit status: 0 ok, 2 bad input or a failed stage (message on stderr; report.json written either way),
130 interrupted (Ctrl-C; run the same command again to resume). A job list exits 0 when every job is ok, else 2
(130 when interrupted); its summary is DIR/jobs_summary.csv and .json (``core.jobs``).
"""

import argparse
import dataclasses
import logging
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import load_sportreg  # noqa: E402


def parse_args(argv):
    if "--" in argv:  # blender -b --python script.py -- args
        argv = argv[argv.index("--") + 1:]
    p = argparse.ArgumentParser(description="sportreg: register a performer's video against a reference motion.")
    p.add_argument("--reference", help="reference motion: .bvh, .fbx, .glb/.gltf or .blend (required without --jobs)")
    p.add_argument("--reference-armature", default=None, help="armature name in a .blend reference")
    p.add_argument("--out", required=True,
                   help="output folder (created if needed); with --jobs the jobs' folders and the summary")
    p.add_argument("--jobs", default=None,
                   help="a job list (.toml or .csv, see docs/cli.md): many jobs, each in its own folder, --workers at "
                        "a time; the other job options go in the list")
    p.add_argument("--dask-scheduler", default=None,
                   help="run on Dask: 'local' (a LocalCluster of --workers processes) or a scheduler address "
                        "(tcp://host:8786); with --jobs whole jobs are the tasks, else stage-3 frames")
    p.add_argument("--masks", default=None,
                   help="performer's body regions: .npz (silhouettes) or a PNG folder; without it the video is "
                        "segmented")
    p.add_argument("--camera", default=None,
                   help="the video's camera: .qca/.qca.txt (Qualisys), .json or .toml (OpenCV K, distortion, R, t; "
                        "a performer case's case.json works) or a .blend; without it, estimated from the video")
    p.add_argument("--camera-id", default=None,
                   help="camera in a multi-camera file: Qualisys serial, JSON/TOML key or name, or the camera "
                        "object's name in a .blend (default: its active camera)")
    p.add_argument("--video", default=None,
                   help="performer's video (mp4/mov, or a folder of images): segmented when --masks is not given")
    p.add_argument("--clean-plate", default=None,
                   help="image (or video) of the scene without people, from the same camera: the background for "
                        "segmentation")
    p.add_argument("--truth", default=None, help="performer case folder: compare the results with its truth")
    p.add_argument("--config", default=None,
                   help="TOML file of solver settings: top-level job settings and [alignment], [registration], "
                        "[registration.bp], [segmentation], [camera_estimate], [camera_solve], [camera] tables (field names of the "
                        "parameter dataclasses)")
    p.add_argument("--bvh-scale", type=float, default=None,
                   help="metres per BVH unit (default: guessed from the skeleton's height)")
    p.add_argument("--k", type=float, default=None, help="window factor k (w = ceil(k L / L')); default 1.5")
    p.add_argument("--yaw-deg", type=float, default=None,
                   help="performer's facing relative to the reference, degrees (searched +-30 around it); default 0")
    p.add_argument("--camera-fov-deg", type=float, default=None,
                   help="the video's horizontal field of view, degrees, when known (no camera file): the prior of "
                        "the camera solve")
    p.add_argument("--no-camera-solve", action="store_true",
                   help="no camera file: guess the camera (60 deg, or --camera-fov-deg) instead of solving it from "
                        "the video and the reference")
    p.add_argument("--camera-distance-m", type=float, default=5.0, help="default camera distance, metres")
    p.add_argument("--image-size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"),
                   help="default camera image size, pixels")
    p.add_argument("--working-person-height-px", type=int, default=None,
                   help="stages 2-3 run on the person's box scaled to this height in px (never upscaled; 0: the "
                        "video's own size); default 80, the size the benchmarks measured")
    p.add_argument("--stages", type=int, choices=(2, 4), default=4,
                   help="with masks or a video: stop after stage 2 (temporal correspondence) or run stages 3-4 too")
    p.add_argument("--max-video-frames", type=int, default=None, help="use only the first N video frames")
    p.add_argument("--body", choices=("mpfb2_solver", "mannequin"), default=None,
                   help="body model of stages 2-4: the MPFB2 body decimated to 3,500 triangles (default; the "
                        "mannequin, with a warning, for a skeleton it cannot be bound to) or the capsule mannequin; "
                        "also `body_model` in --config (this option wins)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes for stage 3 (frames are independent; the result does not depend on it); with "
                        "--jobs, jobs at a time")
    p.add_argument("--paper-timing", action="store_true",
                   help="stage 2 as the paper's eq. 5-6 exactly: no holds, closed ends, no step or curvature penalty, "
                        "T chosen per frame (the default follows real performers: see docs)")
    p.add_argument("--motion", choices=("auto", "golf", "pitch", "generic"), default=None,
                   help="kind of motion whose key events (phases) are found on the reference and mapped to the video "
                        "(default auto: golf, then pitch, else the still poses); also `phases.motion` in --config")
    p.add_argument("--handedness", choices=("auto", "right", "left"), default=None,
                   help="the performer's handedness for the phases (default: found from the motion)")
    p.add_argument("--phase", action="append", default=None, metavar="NAME=FRAME",
                   help="a key event at a reference frame (0-based), replacing the detected one of that name or "
                        "adding one; repeat for several (e.g. --phase top=64 --phase impact=82.5)")
    p.add_argument("--no-cache", action="store_true", help="recompute every stage (ignore DIR/cache)")
    p.add_argument("--no-blend", action="store_true", help="do not write result.blend")
    p.add_argument("--no-export", action="store_true", help="do not write comparison.fbx / comparison.glb")
    p.add_argument("--no-video", action="store_true",
                   help="do not write comparison.mp4 (the video beside the expert; about 0.15 s per video frame at 320x240)")
    args = p.parse_args(argv)
    if args.jobs is None and args.reference is None:
        p.error("the following arguments are required: --reference (or --jobs)")
    list_options = ("help", "jobs", "out", "workers", "dask_scheduler")
    given = [a.option_strings[0] for a in p._actions
             if a.dest not in list_options and getattr(args, a.dest) != a.default]
    if args.jobs is not None and given:
        p.error(f"with --jobs, set {', '.join(given)} per job or under [defaults] in the job list")
    return args


def build_job(args):
    from sportreg.core.errors import ParameterError
    from sportreg.core.io.settings import apply_settings, read_settings
    from sportreg.core.job import DefaultCameraParams, RegistrationJob, parse_event_frames
    from sportreg.core.refinement.registration import RegistrationParams
    from sportreg.core.temporal.alignment import AlignmentParams

    job = RegistrationJob(
        args.reference, args.out, masks_path=args.masks, camera_path=args.camera, video_path=args.video,
        truth_dir=args.truth, bvh_scale_m_per_unit=args.bvh_scale,
        camera=DefaultCameraParams(distance_m=args.camera_distance_m, width_px=args.image_size[0],
                                   height_px=args.image_size[1]),
        alignment=AlignmentParams.paper() if args.paper_timing else AlignmentParams(),
        registration=RegistrationParams(n_workers=max(args.workers, 1)),
        last_stage=args.stages, max_video_frames=args.max_video_frames, save_blend=not args.no_blend,
        camera_id=args.camera_id, reference_armature=args.reference_armature, use_cache=not args.no_cache,
        export_comparison=not args.no_export, comparison_video=not args.no_video, clean_plate_path=args.clean_plate)
    if args.config:
        settings = read_settings(args.config)
        for fixed in ("reference_path", "output_dir"):
            if fixed in settings:
                raise ParameterError(f"{args.config}: `{fixed}` is given on the command line, not in the config.")
        job = apply_settings(job, settings, args.config)
    overrides = {k: v for k, v in (("k", args.k), ("initial_yaw_deg", args.yaw_deg)) if v is not None}
    if overrides:
        job = dataclasses.replace(job, alignment=dataclasses.replace(job.alignment, **overrides))
    if args.body is not None:
        job = dataclasses.replace(job, body_model=args.body)
    phases = {}
    if args.motion is not None:
        phases["motion"] = args.motion
    if args.handedness is not None:
        phases["handedness"] = args.handedness
    if args.phase:
        phases["event_frames"] = {**job.phases.event_frames, **parse_event_frames(args.phase, "--phase")}
    if phases:
        job = dataclasses.replace(job, phases=dataclasses.replace(job.phases, **phases))
    if args.working_person_height_px is not None:
        job = dataclasses.replace(job, working_person_height_px=args.working_person_height_px)
    if args.camera_fov_deg is not None:
        job = dataclasses.replace(job, camera_fov_deg=args.camera_fov_deg)
    if args.no_camera_solve:
        job = dataclasses.replace(job, camera_solve=dataclasses.replace(job.camera_solve, enabled=False))
    return job


def _duration(seconds):
    seconds = int(round(seconds))
    return f"{seconds // 60} min {seconds % 60:02d} s" if seconds >= 60 else f"{seconds} s"


def progress_line(stage, i, n, eta_s=None):
    text = f"[sportreg] {stage}" + (f" {i}/{n}" if n > 1 else "")
    if eta_s is not None and i < n:
        text += f", about {_duration(eta_s)} left"
    print(text, flush=True)


def run_job_list(args):
    """--jobs: every job in its own process (core.jobs), here or on Dask; the exit status of the list."""
    from sportreg.core import jobs
    from sportreg.core.errors import SportregError
    try:
        outcomes = jobs.run_job_list(jobs.parse_job_list(args.jobs, args.out), args.out, args.workers,
                                     args.dask_scheduler, lambda text: print(f"[sportreg] {text}", flush=True))
    except SportregError as exc:
        print(f"sportreg: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sportreg: interrupted; run the same command again to resume (summary in {args.out}).", file=sys.stderr)
        return 130
    print(f"[sportreg] summary: {Path(args.out).resolve() / jobs.SUMMARY_CSV} (and {jobs.SUMMARY_JSON})")
    return jobs.exit_status(outcomes)


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    # Our messages at INFO; Blender's exporters log every primitive at INFO, keep those quiet.
    logging.basicConfig(level=logging.WARNING, format="[sportreg] %(message)s")
    logging.getLogger("sportreg").setLevel(logging.INFO)
    load_sportreg()
    from sportreg.core.errors import SportregError
    if args.jobs is not None:
        return run_job_list(args)
    try:
        job = build_job(args)
        if args.dask_scheduler is not None:
            from sportreg.core.executors import check_scheduler
            job = dataclasses.replace(job, dask_scheduler=check_scheduler(args.dask_scheduler))
    except SportregError as exc:
        print(f"sportreg: error: {exc}", file=sys.stderr)
        return 2
    import bpy
    from sportreg.sportreg_addon.pipeline import run_job
    bpy.ops.wm.read_factory_settings(use_empty=True)  # the result files hold the job's objects only
    try:
        result = run_job(job, progress_line)
    except KeyboardInterrupt:
        print(f"sportreg: interrupted; run the same command again to resume (finished stages are in "
              f"{Path(job.output_dir) / 'cache'}).", file=sys.stderr)
        return 130
    if result.status != "ok":
        print(f"sportreg: error: {result.message}", file=sys.stderr)
        return 2
    print(f"[sportreg] {result.message}")
    for section, figures in result.figures.items():
        for k, v in figures.items():
            print(f"[sportreg]   {section}.{k}: {v}")
    for k, v in result.outputs.items():
        print(f"[sportreg]   wrote {k}: {v}")
    print(f"[sportreg] results are in {Path(job.output_dir).resolve()} (start with report.json"
          + (", result.blend" if "blend" in result.outputs else "") + ")")
    return 0


if __name__ == "__main__":
    sys.exit(main())
