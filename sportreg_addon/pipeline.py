"""The one pipeline behind both the add-on operators and the headless batch.

Stages: reference import; the camera (stage 1: a .qca / .json / .toml file or a camera in a .blend;
without one, estimated from the video's size, or a default framing of the reference when there is no
video); forward kinematics and the joint-limit check; the performer's body regions S' (the user's masks,
or the video segmented by ``core.segmentation.segment``); stage 2, the temporal correspondence C and rigid
transform T (``core.temporal.alignment``), then stages 3-4, posture candidates per video frame and the refinement
DP (``core.refinement.registration``). Then what the user gets back: ``report.json``, arrays and CSV tables
(``result_files``), PNG plots (``figures``), ``comparison.mp4`` (``comparison_video``), ``result.blend``,
``comparison.fbx`` / ``comparison.glb`` (``outputs``).

* Progress: ``progress(stage, i, n)``, called with ``eta_s=`` (seconds left in the stage, or None)
  when the callback accepts that keyword.
* Camera distortion: the video's frames, and the user's masks (taken to be masks of the video as filmed),
  are undistorted first; every stage then uses the camera without distortion.
* Segmentation: ``multiple_people`` is a warning (the largest person is used), ``no_person`` and
  ``moving_camera`` fail naming the video. The masks go to ``masks.npz``, a look at them to
  ``segmentation_overlay.png``. Without a clean plate the video is segmented again after stage 2 with the
  registered body's render as the person prior, and stage 2 rerun (``mask_loop.prior_pass``); each frame's mask is
  then judged against the registered body (``mask_loop.judge_masks``: "mask_quality", a warning naming frames).
* Cache: the segmentation, stage 2's result and stage 3's candidates (one entry per video frame) are kept in
  ``<output>/cache`` under keys of their inputs and parameters (``core.io.cache``): a rerun reuses them,
  a changed stage-3 parameter keeps stage 2, an interrupted run resumes at the next unfinished frame.
  Stage 4 (about a second) is recomputed every run.
* Every file is written atomically; a failure leaves the finished stages' outputs and a ``report.json``
  with status "failed" and a message naming the input at fault.
* Frames whose mask is (nearly) empty are skipped by stages 2-4; the report lists them, their C is
  interpolated, their posture held from the nearest registered frame, their errors left empty.
* Body model H of stages 2-4: ``job.body_model`` (``core.body.asset.make_body``), by default the MPFB2 solver
  body (3,500 triangles) fitted to the reference skeleton from the asset shipped in ``core/assets``; built once
  per run, listed under "body_model" in the report. A skeleton the MPFB2 body cannot be bound to (CMU joints
  missing) falls back to the mannequin with a warning. ``result.blend`` and the comparison exports show one
  skinned mesh per character, the full MPFB2 body where it binds (``core.body.skinned.skinned_body``).
"""

import hashlib
import logging
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.temporal.alignment import AlignmentResult, align_time, silhouette_motion
from ..core.body.asset import default_body_asset_path, make_body
from ..core.camera.sources import undistort_frames
from ..core.postures.candidates import CandidateSet
from ..core.errors import InputFileError, ParameterError, SkeletonMismatchError, SportregError
from ..core.body.joint_limits import cmu_default_limits
from ..core.synthetic.performer_case import load_truth
from ..core.body.posture_error import posture_error_deg
from ..core.body.skinned import skinned_body
from ..core.refinement.noise_band import per_bone_band_deg
from ..core.refinement.registration import register
from ..core.io.report import per_bone_summary
from ..core.body.skeleton import PostureSequence, forward_kinematics
from ..core.io.cache import StageCache, stage_key
from ..core.io.video import read_video, video_rotation_deg
from ..core.imaging.working import working_view
from ..core.job import JobResult
from ..core.status import JobStatus, PathStatus
from .adapter import load_reference
from .camera_solve import solve_job_camera
from .coach_outputs import band_figures, check_phase_settings, coach_outputs
from .comparison_video import ComparisonInputs, write_comparison_video
from .figures import alignment_overlay, background_frames, plots, write_reference
from .outputs import ResultScene, build_result_scene, export_comparison, save_blend
from .job_inputs import load_camera, read_job_masks, stage2_params
from .mask_loop import judge_masks, prior_pass
from .progress import StageProgress
from .result_files import input_entry, write_alignment, write_error_tables, write_registration, write_report

log = logging.getLogger(__name__)

# Below this stage 2's motion contrast (core.temporal.alignment.motion_contrast) is a poor match: real pairs of one
# motion lie well above it, mismatched pairs well below (docs/experiments.md).
MIN_MOTION_CONTRAST = 0.12
# Below this the clip's silhouettes hardly change (``silhouette_motion``): a still clip cannot show whether its motion
# matches (a golf address alone 0.06; every moving clip of bench_real_pairs 0.60-1.0).
MIN_CLIP_MOTION = 0.2
MIN_FRAMES_MATCH_CHECK = 10  # a clip of a few frames shows too little motion to judge the match by
MIN_REFERENCE_TRAVEL_M = 0.02  # a reference whose joints all stay within this of their first-frame place is static

class _Run:
    def __init__(self, job, progress):
        self.job = job
        self.out = Path(job.output_dir)
        self.result = JobResult(status=JobStatus.OK, message="")
        self.progress = StageProgress(progress)
        self.cache = StageCache(self.out, job.use_cache)
        self.stage = "start"
        self.report = {"inputs": {}, "cache": {}, "video": {}, "frames": {}, "warnings": []}
        self.t_start = time.perf_counter()

    def begin(self, stage, i=0, n=1):
        self.stage = stage
        self.progress(stage, i, n)

    def timed(self, name, fn, *args, **kwargs):
        t0, cpu0 = time.perf_counter(), cpu_seconds()
        value = fn(*args, **kwargs)
        self.result.history.append({"stage": name, "seconds": round(time.perf_counter() - t0, 4),
                                    "cpu_seconds": round(cpu_seconds() - cpu0, 4)})
        return value

    def wrote(self, key, path):
        self.result.outputs[key] = str(path)

    def warn(self, message):
        """A warning the run goes on after; listed under "warnings" in the report."""
        log.warning("%s", message)
        self.report["warnings"].append(message)


def cpu_seconds():
    """CPU seconds of this process (all its threads) and of its children that have ended (stage 3's workers, once
    their pool is shut down; not a Dask cluster's, and any other child ending meanwhile counts too): a stage's work
    without the time it waited for the cores while other jobs ran."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run_job(job, progress=None):
    """Run the stages; writes into ``job.output_dir``. SportregErrors come back as a result with status
    "failed" and their message (everything written before stays on disk, finished stages stay cached).
    Ctrl-C writes the report with status "interrupted" and re-raises."""
    run = _Run(job, progress)
    try:
        run.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        run.result.status = JobStatus.FAILED
        run.result.message = f"{run.out}: the output folder cannot be created ({exc.strerror or exc})."
        log.error("%s", run.result.message)
        return run.result
    try:
        _run_stages(run)
    except SportregError as exc:
        run.result.status = JobStatus.FAILED
        run.result.message = str(exc)
        log.error("%s", exc)
    except KeyboardInterrupt:
        run.result.status = JobStatus.INTERRUPTED
        run.result.message = (f"interrupted during {run.stage}; finished stages are kept in {run.cache.root}: "
                              "run the same job again to resume.")
        write_report(run)
        raise
    write_report(run)
    return run.result


def _run_stages(run):
    job, result = run.job, run.result
    if job.masks_path and not job.camera_path and not job.video_path:
        raise ParameterError("`camera_path` is needed with `masks_path` and no `video_path`: stage 2 compares "
                             "renders with the masks through the video's camera (estimated from the video's "
                             "size when only the video is given).")
    run.begin("import reference")
    if not Path(job.reference_path).is_file():
        raise InputFileError(job.reference_path, "reference file not found.")
    run.report["inputs"]["reference"] = input_entry(job.reference_path)
    ref = run.timed("import reference", load_reference, job.reference_path, job.bvh_scale_m_per_unit,
                    job.reference_armature)
    if ref.postures.n_frames < 2:
        raise InputFileError(job.reference_path, f"the reference has {ref.postures.n_frames} frame; a motion "
                                                 "needs at least 2.")
    check_phase_settings(job.phases, job.reference_path, ref.postures.n_frames)
    fk = forward_kinematics(ref.skeleton, ref.postures)
    travel_m = float(np.linalg.norm(fk.joint_xyz_m - fk.joint_xyz_m[:1], axis=-1).max())
    if travel_m < MIN_REFERENCE_TRAVEL_M:
        raise InputFileError(job.reference_path, f"the reference does not move: no joint gets farther than "
                                                 f"{travel_m * 1000:.1f} mm from where it is in the first frame "
                                                 "(its animation is missing or static).")
    cmu = "LeftUpLeg" in ref.skeleton.joint_names and "RightUpLeg" in ref.skeleton.joint_names
    limits = cmu_default_limits(ref.skeleton) if cmu else None
    violation = limits.violation_deg(ref.postures.local_rotations_wxyz) if limits is not None else None
    result.figures["reference"] = {
        "n_frames": ref.postures.n_frames, "n_joints": ref.skeleton.n_joints, "fps": ref.postures.fps,
        "scale_m_per_unit": ref.scale_m_per_unit,
        "joint_frames_within_limits_fraction": None if violation is None else float((violation <= 1e-6).mean()),
        "max_limit_violation_deg": None if violation is None else float(violation.max())}
    video = None
    if job.video_path:
        run.begin("read video")
        run.report["inputs"]["video"] = input_entry(job.video_path)
        video = run.timed("read video", read_video, job.video_path)
        run.report["video"] = {"n_frames_in_input": len(video[0]), "fps": video[1] if video[1] > 0 else None,
                               "rotation_deg": video_rotation_deg(job.video_path)}
    run.begin("camera")
    if job.camera_path:
        run.report["inputs"]["camera"] = input_entry(job.camera_path, camera_id=job.camera_id)
    info = load_camera(job, video, fk)
    camera = info.camera
    run.report["camera"] = {"source": info.source, "estimated": info.estimated, "message": info.message,
                            "distortion": list(camera.distortion), "undistorted": bool(camera.has_distortion)}
    run.report["camera_estimated"] = info.estimated
    solving = info.estimated and job.camera_solve.enabled and job.last_stage >= 2 and video is not None
    if info.estimated and (job.masks_path or job.video_path) and not solving:
        run.warn(info.message)
    if camera.has_distortion:
        run.begin("undistort")
        if video is not None:
            frames, camera = run.timed("undistort", undistort_frames, video[0], camera)
            video = (frames, video[1])
        else:
            _, camera = undistort_frames(np.zeros((1, camera.height_px, camera.width_px), np.uint8), camera)
        run.report["camera"]["message"] += (" The frames (and given masks) are undistorted; overlays show "
                                            "undistorted frames, result.blend the video as filmed.")
    run.begin("reference outputs")
    write_reference(run, ref, fk, camera)
    if job.last_stage < 2 or not (job.masks_path or job.video_path):
        if job.save_blend:
            _outputs(run, ref, camera, video, None)
        result.message = (f"{ref.postures.n_frames} reference frames x {ref.skeleton.n_joints} joints from "
                          f"{Path(job.reference_path).name}")
        run.begin("done", 1, 1)
        return
    if not cmu:
        raise ParameterError(f"{job.reference_path}: stage 2 needs a CMU-named skeleton (LeftUpLeg/RightUpLeg) "
                             "for its body model.")
    run.body = _solver_body(run, ref)
    masks, valid, video = read_job_masks(run, camera, video, ref, info)
    if solving:  # no camera file: solved from the masks and the reference (or guessed, with a warning)
        camera = solve_job_camera(run, ref, camera, masks, valid)
    # Stages 2-3 at the working resolution (the person's box, scaled); the outputs at the video's.
    view = working_view(masks, valid, job.working_person_height_px)
    run.report["working_view"] = view.to_report()
    solve = (view.camera(camera), view.masks(masks))
    stage2 = _stage2(run, ref, camera, masks, valid, video, solve)
    looped = prior_pass(run, ref, camera, masks, valid, video, _stage2_matched(ref, stage2, valid), _stage2)
    if looped is not None:  # segmented again with the registered body as the person prior
        masks, valid, view, solve, stage2 = looped
    _judge_match(run, stage2, valid)
    reg = None
    if job.last_stage >= 4:
        reg = _stages34(run, ref, *solve, valid, stage2)
    judge_masks(run, ref.skeleton, reg["performer"] if reg else _stage2_matched(ref, stage2, valid), solve, valid,
                registered=reg is not None, poor_match=not stage2.motion_contrast >= MIN_MOTION_CONTRAST,
                candidates=reg["result"].candidates if reg else None)
    _outputs(run, ref, camera, video, (masks, valid, stage2, reg))
    n_skip = int((~valid).sum())
    result.message = (f"{ref.postures.n_frames} reference frames x {ref.skeleton.n_joints} joints from "
                      f"{Path(job.reference_path).name}; stages 2{'-4' if reg else ''} on {len(masks)} video frames"
                      + (f" ({n_skip} with an empty mask skipped)" if n_skip else ""))
    run.begin("done", 1, 1)


def _stage2(run, ref, camera, masks, valid, video, solve):
    """Stage 2 on ``solve`` (camera, masks) at the working resolution; its overlay on the video's."""
    job = run.job
    solve_camera, solve_masks = solve
    body = run.body
    params = stage2_params(run)
    masks_digest = stage_key("masks", solve_masks.shape, _array_digest(np.packbits(solve_masks)))
    run.masks_key = masks_digest
    run.ref_key = stage_key("reference", run.report["inputs"]["reference"]["sha256"], job.bvh_scale_m_per_unit,
                            job.reference_armature)
    run.camera_key = stage_key("camera", solve_camera.to_dict())
    key = stage_key("stage2", run.ref_key, run.camera_key, masks_digest, valid, params, run.body_key)
    run.stage2_key = key
    res = run.cache.load("stage2", key, [AlignmentResult])
    run.begin("stage 2: temporal correspondence", 0, len(params.yaw_offsets_deg))
    if res is not None:
        run.report["cache"]["stage2"] = "reused"
        run.result.history.append({"stage": "stage 2", "seconds": 0.0, "cached": True})
    else:
        res = run.timed("stage 2", align_time, ref.skeleton, body, ref.postures, solve_masks[valid], solve_camera,
                        params, lambda stage, i, n: run.progress("stage 2: temporal correspondence", i, n))
        run.cache.save("stage2", key, res)
        run.report["cache"]["stage2"] = "computed"
    run.begin("stage 2 outputs")
    full_c = _interp_frames(res.correspondence, valid)
    write_alignment(run, res, full_c, valid)
    fig = {"status": res.status, "mean_cost": res.mean_cost, "n_video_frames": int(len(masks)),
           "n_registered_frames": int(valid.sum()), "timings_s": res.timings_s,
           "median_yaw_deg": float(np.median(res.yaw_deg)), "performer_size_factor": res.size_factor}
    if job.truth_dir:
        truth, _ = load_truth(job.truth_dir)
        c_true = truth["correspondence"][:len(full_c)]
        if len(c_true) == len(full_c):
            err = np.abs(full_c - c_true)
            fig.update(mean_abs_correspondence_error_frames=float(err.mean()),
                       max_abs_correspondence_error_frames=int(err.max()))
    fig["motion_contrast"] = res.motion_contrast
    fig["clip_motion"] = silhouette_motion(solve_masks[valid])
    run.result.figures["stage2"] = fig
    run.report["frames"]["stage2_correspondence"] = full_c.tolist()
    alignment_overlay(run, ref, body, camera, masks, valid, res, video)
    return res


def _judge_match(run, res, valid):
    """A warning when the final stage 2 (after the segmentation's second pass, when it ran) finds the video's motion
    unexplained by the reference's, or the clip too still to tell."""
    job, fig = run.job, run.result.figures["stage2"]
    if (res.status == PathStatus.NO_PATH or valid.sum() < MIN_FRAMES_MATCH_CHECK
            or res.motion_contrast >= MIN_MOTION_CONTRAST):
        return
    c = run.report["frames"]["stage2_correspondence"]
    if not fig["clip_motion"] >= MIN_CLIP_MOTION:
        run.warn(f"{job.masks_path or job.video_path}: the video hardly moves (its silhouettes change by "
                 f"{fig['clip_motion']:.2f} at most, 1 - IoU; below {MIN_CLIP_MOTION}), so whether it matches the "
                 f"reference's motion cannot be judged; it was registered to reference frames {int(min(c))}-"
                 f"{int(max(c))}, the part of the reference it fits best.")
    else:
        run.warn(f"{job.masks_path or job.video_path}: the video's motion does not match the reference's "
                 f"({job.reference_path}): each video frame's matched reference frame fits it hardly better than "
                 f"the others do (motion contrast {res.motion_contrast:.3f}, below {MIN_MOTION_CONTRAST}; real "
                 "pairs of one motion measured 0.17-0.62). The registration is kept, but its errors may mean nothing.")


def _solver_body(run, ref):
    """Body H of stages 2-4 (``job.body_model``), once per run; the MPFB2 body falls back to the mannequin, with a
    warning, on a skeleton that lacks joints it needs. Sets ``run.body_key`` (stage 2's cache key takes the body)."""
    kind = run.job.body_model
    source = default_body_asset_path() if kind == "mpfb2_solver" else None
    run.begin("body model")
    try:
        body = run.timed("body model", make_body, ref.skeleton, kind, source)
    except SkeletonMismatchError as exc:
        run.warn(f"{run.job.reference_path}: the {kind} body cannot be bound to this skeleton, stages 2-4 use the "
                 f"mannequin instead: {exc}")
        kind, source = "mannequin", None
        body = make_body(ref.skeleton, kind)
    run.report["body_model"] = {"name": kind, "requested": run.job.body_model, "body": body.name,
                                "n_triangles": body.n_triangles, "n_parts": body.n_parts,
                                "source": str(source) if source else "procedural (core.body.model.mannequin)"}
    run.body_key = stage_key("body", kind, body.part_names, _array_digest(body.vertices_local_m),
                             _array_digest(body.triangles))
    return body


def _array_digest(a):
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _interp_frames(values, valid):
    """Per-frame integer values over all frames from those of the registered frames (interpolated)."""
    vi = np.nonzero(valid)[0]
    if len(vi) == len(valid):
        return np.asarray(values)
    return np.round(np.interp(np.arange(len(valid)), vi, np.asarray(values, float))).astype(int)


def _hold_frames(postures, valid):
    """Postures over all frames: a skipped frame holds the nearest registered frame's posture."""
    vi = np.nonzero(valid)[0]
    nearest = np.abs(np.arange(len(valid))[:, None] - vi[None, :]).argmin(axis=1)
    return postures.select(nearest)


def _nan_frames(values, valid):
    out = np.full((len(valid),) + np.shape(values)[1:], np.nan)
    out[valid] = values
    return out


def _stages34(run, ref, camera, masks, valid, stage2):
    """Candidates per frame (cached per frame) and the refinement DP."""
    job = run.job
    body = run.body
    reg_params = job.registration
    key3 = stage_key("stage3", run.stage2_key, reg_params.bp, reg_params.n_candidates)
    # A later pass starts from the last one's stage-4 result: its key takes every parameter but the workers.
    later = replace(reg_params, n_workers=1, n_passes=1)
    stores = [run.cache.frames("stage3", key3 if p == 0 else stage_key("stage3 pass", key3, later, p),
                               [CandidateSet, PostureSequence]) for p in range(reg_params.n_passes)]
    n = int(valid.sum())
    reused = sum(store.has(i) for store in stores for i in range(n)) if job.use_cache else 0
    run.report["cache"]["stage3"] = f"{reused} of {n * len(stores)} frames reused"
    run.begin("stage 3: posture candidates", reused, n * len(stores))

    def forward(stage, i, n_):
        if stage == "stage 3":
            run.progress("stage 3: posture candidates", i, n_)
    res = run.timed("stages 3-4", register, ref.skeleton, body, ref.postures, masks[valid], camera, stage2,
                    reg_params, forward, frame_store=stores.__getitem__, scheduler=job.dask_scheduler,
                    video_fps=run.report["video"].get("fps"), frame_index=np.flatnonzero(valid))
    run.begin("stage 4 outputs")
    full_c = _interp_frames(res.correspondence, valid)
    eps = _nan_frames(res.frame_error_deg, valid)
    per_bone = _nan_frames(res.per_bone_error_deg, valid)
    performer = _hold_frames(res.performer, valid)
    chosen_full = np.full(len(valid), -1)
    chosen_full[valid] = res.chosen
    band = _nan_frames(per_bone_band_deg(ref.skeleton, res.candidates, res.chosen, job.noise_band), valid)
    band[:, ~np.isfinite(per_bone).any(axis=0)] = np.nan  # unscored bones have no error to band
    write_registration(run, ref.skeleton, res, valid, full_c, chosen_full, eps, per_bone, performer, band)
    names = ref.skeleton.joint_names
    scored = np.isfinite(per_bone).any(axis=0)
    summary = per_bone_summary(per_bone, names)
    ncand_full = np.zeros(len(valid), int)
    ncand_full[valid] = [len(cs.postures) for cs in res.candidates]
    write_error_tables(run, valid, full_c, eps, per_bone, chosen_full, ncand_full, names, scored, summary, band)
    fig = {"status": res.status, "mean_posture_error_deg": float(np.nanmean(eps)), "timings_s": res.timings_s,
           "worst_bones_deg": {k: v["mean_deg"] for k, v in list(summary.items())[:5]}}
    if res.temporal_fit is not None:
        fig["temporal_fit"] = res.temporal_fit
    if job.truth_dir:
        truth, _ = load_truth(job.truth_dir)
        nv = len(valid)
        fig["mean_abs_correspondence_error_frames"] = float(np.abs(full_c - truth["correspondence"][:nv]).mean())
        true_perf = PostureSequence(truth["performer_root_translation_m"][:nv],
                                    truth["performer_local_rotations_wxyz"][:nv], ref.postures.fps)
        fig["posture_vs_truth_deg"] = float(np.mean(posture_error_deg(ref.skeleton, true_perf, performer).mean_deg))
        true_error = posture_error_deg(ref.skeleton, ref.postures.select(full_c), true_perf).per_bone_deg
        fig.update(band_figures(np.where(valid[:, None], per_bone, np.nan), true_error, band))
    run.result.figures["stages34"] = fig
    run.report["frames"].update(correspondence=full_c.tolist(), posture_error_deg=eps.tolist(),
                                chosen_candidate=chosen_full.tolist(), n_candidates=ncand_full.tolist())
    run.report["epsilon_deg"] = eps.tolist()
    run.report["per_bone_error_deg"] = {names[j]: per_bone[:, j].tolist() for j in range(len(names)) if scored[j]}
    run.report["per_bone_summary"] = summary
    return {"result": res, "correspondence": full_c, "eps": eps, "per_bone": per_bone, "performer": performer,
            "band": band}


def _matched_reference(ref, stage2, valid, correspondence):
    """T_t'(B_C(t')) over all video frames, with C the refined correspondence (T of stage 2)."""
    vi = np.nonzero(valid)[0]
    moved = replace(stage2, correspondence=np.asarray(correspondence)[vi])
    return _hold_frames(moved.transformed_postures(ref.skeleton, ref.postures), valid)


def _stage2_matched(ref, stage2, valid):
    return _matched_reference(ref, stage2, valid, _interp_frames(stage2.correspondence, valid))


def _outputs(run, ref, camera, video, staged):
    job = run.job
    run.video = video
    reg = matched = stage2 = None
    if staged is not None:
        masks, valid, stage2, reg = staged
        corr = reg["correspondence"] if reg is not None else _interp_frames(stage2.correspondence, valid)
        matched = _matched_reference(ref, stage2, valid, corr)
        if reg is not None:
            run.begin("plots")
            run.timed("plots", plots, run, ref, camera, masks, valid, reg, matched)
            run.begin("phases and joint angles")
            reg["coach"] = run.timed("phases and joint angles", coach_outputs, run, ref, reg, matched, valid)
            if job.comparison_video:
                _comparison_video(run, ref, camera, masks, reg, matched)
    if not job.save_blend and not (job.export_comparison and reg is not None):
        return
    run.begin("result.blend")
    rs = ResultScene(ref.skeleton, skinned_body(ref.skeleton) if "LeftUpLeg" in ref.skeleton.joint_names else None,
                     ref.postures, matched if matched is not None else ref.postures, camera=camera,
                     video_path=job.video_path if job.video_path and Path(job.video_path).is_file() else None,
                     video_fps=run.report["video"].get("fps"), imported=ref.imported,
                     size_factor=stage2.size_factor if stage2 is not None else 1.0)
    if reg is not None:
        rs.performer = reg["performer"]
        rs.alternatives = _alternatives(reg["result"], valid)
        rs.frame_error_deg, rs.per_bone_error_deg = reg["eps"], reg["per_bone"]
        rs.phase_events = reg["coach"]["phase_events"]
        rs.joint_angles_deg = reg["coach"]["joint_angles_deg"]
        rs.per_bone_band_deg = reg["band"]
    objects = run.timed("result scene", build_result_scene, rs)
    if job.save_blend:
        path = run.out / "result.blend"
        run.timed("write result.blend", save_blend, path)
        run.wrote("blend", path)
    if job.export_comparison and reg is not None:
        for suffix in ("fbx", "glb"):
            run.begin(f"comparison.{suffix}")
            path = run.out / f"comparison.{suffix}"
            run.timed(f"write comparison.{suffix}", export_comparison, objects, path, rs.matched_reference.n_frames)
            run.wrote(f"comparison_{suffix}", path)


def _comparison_video(run, ref, camera, masks, reg, matched):
    """comparison.mp4; a failure to encode is a warning (the registration's outputs stand without it)."""
    run.begin("comparison.mp4")
    fps = run.report["video"].get("fps") or ref.postures.fps
    inputs = ComparisonInputs(ref.skeleton, run.body, camera, background_frames(masks, run.video), reg["performer"],
                              matched, reg["correspondence"], reg["eps"], reg["per_bone"], fps,
                              (run.report.get("phases") or {}).get("events"))
    path = run.out / "comparison.mp4"
    try:
        run.result.figures["comparison_video"] = run.timed(
            "write comparison.mp4", write_comparison_video, path, inputs,
            progress=lambda stage, i, n: run.progress("comparison.mp4", i, n))
    except SportregError as exc:
        run.warn(f"{path}: not written: {exc}")
        return
    run.wrote("comparison_video", path)


def _alternatives(res, valid):
    """Per rank k = 1, 2, ...: the k-th other candidate of every frame (the first candidate where a frame has
    fewer), over all video frames."""
    n_max = max(len(cs.postures) for cs in res.candidates)
    out = []
    for k in range(1, n_max):
        picks = []
        for cs, chosen in zip(res.candidates, res.chosen):
            others = [l for l in range(len(cs.postures)) if l != max(chosen, 0)]
            picks.append(cs.postures[others[k - 1]] if k - 1 < len(others) else cs.postures[0])
        seq = PostureSequence(np.concatenate([p.root_translation_m for p in picks]),
                              np.concatenate([p.local_rotations_wxyz for p in picks]), res.performer.fps)
        out.append(_hold_frames(seq, valid))
    return out
