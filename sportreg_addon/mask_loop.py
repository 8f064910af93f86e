"""Segmentation and registration in a loop, and the masks' quality per frame.

* ``prior_pass``: without a clean plate, the video is segmented again with a render of the registered body as the
  person prior (``core.segmentation.background``: the pixels it covers are excluded from the background, those
  never uncovered are inpainted, mask parts far from it dropped), ``person_prior_rounds`` times, each round's body
  stage 2's matched reference fitted to the last round's masks (``core.postures.mask_fit``); then stage 2 runs again
  on the last masks. The first pass's masks go to ``masks_first_pass.npz``.
* ``judge_masks``: each frame's mask against the render of the registered body (``core.segmentation.quality``);
  "mask_quality" in the report, a warning naming the flagged frames.
"""

import logging
from dataclasses import replace

import numpy as np

from ..core.body.skeleton import PostureSequence, forward_kinematics
from ..core.imaging.raster import rasterize_mask
from ..core.imaging.working import working_view
from ..core.io.atomic import atomic_savez
from ..core.io.cache import stage_key
from ..core.postures.mask_fit import fit_to_masks
from ..core.segmentation import CameraMotion, SegmentationResult, segment_video
from ..core.segmentation.quality import mask_quality
from ..core.segmentation.segment import performer_parts
from ..core.segmentation.tracks import mask_iou
from .figures import segmentation_overlay
from .result_files import write_masks

log = logging.getLogger(__name__)


def body_renders(body, skeleton, postures, camera):
    """(N, H, W) bool: ``body`` posed by ``postures`` rendered through ``camera`` (the numpy rasteriser)."""
    verts = body.posed_vertices(forward_kinematics(skeleton, postures))
    return np.stack([rasterize_mask(v, body.triangles, camera) for v in verts])


def prior_pass(run, ref, camera, masks, valid, video, matched, stage2_fn):
    """(masks, valid, view, solve, stage 2 result) of the last prior pass, or None when none runs (user masks, a
    clean plate, ``person_prior_pass`` off) or the first fails (a warning; the first pass stands)."""
    job = run.job
    first = getattr(run, "first_segmentation", None)
    if first is None or job.clean_plate_path or not job.segmentation.person_prior_pass:
        return None
    res, frames, first_key = first
    rounds = job.segmentation.person_prior_rounds
    key = stage_key("segmentation prior pass", first_key, run.stage2_key, rounds, job.working_person_height_px,
                    job.registration.bp)
    second = run.cache.load("segmentation prior pass", key, [SegmentationResult, CameraMotion])
    run.report["cache"]["segmentation prior pass"] = "reused" if second is not None else "computed"
    if second is None:
        second = _prior_rounds(run, ref, camera, masks, valid, matched, res, frames)
        if second is not None:
            run.cache.save("segmentation prior pass", key, second)
    if second is None:
        return None
    new = second.masks[:len(masks)]
    new_valid = _valid(run, new)
    atomic_savez(run.out / "masks_first_pass.npz", silhouettes=masks)
    run.wrote("masks_first_pass", run.out / "masks_first_pass.npz")
    write_masks(run, new)
    segmentation_overlay(run, video[0], second)
    change = [1.0 - mask_iou(a, b) for a, b in zip(masks, new)]
    run.report["segmentation"]["prior_pass"] = {
        "status": second.status, "message": second.message, "timings_s": second.timings_s,
        "rounds": second.timings_s.get("prior_rounds_done", rounds),
        "median_change": float(np.median(change)), "frames_flagged": second.frames_flagged}
    run.report["segmentation"]["frames_flagged"] = second.frames_flagged
    view = working_view(new, new_valid, job.working_person_height_px)
    run.report["working_view"] = view.to_report()
    solve = (view.camera(camera), view.masks(new))
    return new, new_valid, view, solve, stage2_fn(run, ref, camera, new, new_valid, video, solve)


def _valid(run, masks):
    return masks.reshape(len(masks), -1).sum(axis=1) >= max(run.job.min_mask_area_px, 1)


def _prior_rounds(run, ref, camera, masks, valid, matched, first, frames):
    """The segmentation's prior passes: each seeded by ``matched`` (stage 2's matched reference) fitted to the
    last pass's masks and rendered. The last pass that ran to the end, or None (a warning) when the first did not."""
    job = run.job
    rounds = job.segmentation.person_prior_rounds
    last, last_valid, done = masks, valid, None
    matched_renders = run.timed("person prior (matched)", body_renders, run.body, ref.skeleton, matched, camera)
    for r in range(rounds):
        stage = "segmentation: prior pass" + (f" {r + 1} of {rounds}" if rounds > 1 else "")
        run.begin(stage, 0, len(frames))
        target = run.timed("person prior target", performer_parts, last, matched_renders, job.segmentation)
        fitted = run.timed("person prior fit", fit_to_masks, ref.skeleton, run.body, matched, target, last_valid,
                           camera, job.working_person_height_px, job.registration.bp)
        prior = run.timed("person prior", body_renders, run.body, ref.skeleton, fitted, camera)
        second = run.timed("segmentation prior pass", segment_video, frames, job.segmentation, None,
                           lambda i, n, stage=stage: run.progress(stage, i, n), person_prior=prior,
                           camera_motion=first.camera_motion)
        why = (f"{second.status}: {second.message}" if second.masks is None or second.status not in
               ("ok", "multiple_people") else None)
        if why is None and _valid(run, second.masks[:len(masks)]).sum() < 2:
            why = "it left fewer than 2 frames with a body region"
        if why is not None:
            run.warn(f"{job.video_path}: the segmentation's prior pass {r + 1} (seeded by the registered body) "
                     f"failed ({why}); the " + ("first pass's masks are kept." if done is None else
                                                f"masks of pass {r} are kept."))
            return done
        second.timings_s["prior_rounds_done"] = r + 1  # kept with the cached result: a later round may fail
        done, last = second, second.masks[:len(masks)]
        last_valid = _valid(run, last)
    return done


def judge_masks(run, skeleton, postures, solve, valid, registered=True, poor_match=False, candidates=None):
    """"mask_quality" in the report: each registered frame's mask (at the working view) against the render of
    ``postures`` (one per video frame: the performer's after stage 4, ``registered``; else stage 2's matched
    reference, whose overlap is the expert's pose against the performer's: then only the overlap against the clip's
    median, far and missing parts are judged; with the user's masks only far and missing parts); a warning names the
    flagged frames. With ``poor_match`` (stage 2 found
    the reference a poor match for the video) the warning says the reference may be what does not fit.
    ``candidates``: stage 3's CandidateSet per valid frame; each frame is judged against whichever of its posture and
    candidates explains its mask best (``mask_quality``: stage 4's smoothness may pull a posture off a good mask)."""
    job = run.job
    solve_camera, solve_masks = solve
    renders = run.timed("mask quality", _alternative_renders, run.body, skeleton, postures, solve_camera, valid,
                        candidates)
    params = job.mask_quality if registered else replace(job.mask_quality, min_render_iou=0.0)
    if job.masks_path:  # the user's masks: a low overlap is as likely the registration's, so only far and missing parts
        params = replace(params, min_render_iou=0.0, max_iou_drop=1.0)
    quality = mask_quality(solve_masks, renders, valid, params)
    run.report["mask_quality"] = dict(quality.to_report(), judged_against="performer" if registered
                                      else "stage 2 matched reference")
    if quality.flagged.any():
        frames = quality.flagged_frames
        shown = ", ".join(map(str, frames[:20])) + (", ..." if len(frames) > 20 else "")
        run.warn(f"{job.masks_path or job.video_path}: the masks of {len(frames)} of {int(valid.sum())} frames are "
                 f"doubtful (the registered body does not explain them: {_why(quality, frames)}): frames {shown}. "
                 + ("The reference does not match the video's motion either: either may be what does not fit."
                    if poor_match else
                    "Their posture errors may be the masks'; check the masks you gave." if job.masks_path else
                    "Their posture errors may be the segmentation's; check segmentation_overlay.png, or give a "
                    "clean plate or masks."))
    return quality


def _alternative_renders(body, skeleton, postures, camera, valid, candidates):
    """(N, K, H, W) bool: per frame the render of ``postures`` first, then of its stage-3 candidates (a frame with
    fewer repeats its posture's render)."""
    renders = body_renders(body, skeleton, postures, camera)[:, None]
    if not candidates:
        return renders
    frames = np.nonzero(valid)[0]
    sets = [[p for p in cs.postures] for cs in candidates]
    flat = [p for ps in sets for p in ps]
    if not flat:
        return renders
    stacked = PostureSequence(np.concatenate([p.root_translation_m for p in flat]),
                              np.concatenate([p.local_rotations_wxyz for p in flat]), postures.fps)
    drawn = body_renders(body, skeleton, stacked, camera)
    out = np.repeat(renders, 1 + max(len(ps) for ps in sets), axis=1)
    at = 0
    for f, ps in zip(frames, sets):
        out[f, 1:1 + len(ps)] = drawn[at:at + len(ps)]
        at += len(ps)
    return out


def _why(quality, frames):
    counts = {}
    for f in frames:
        for r in quality.reasons[f]:
            counts[r] = counts.get(r, 0) + 1
    return ", ".join(f"{k.replace('_', ' ')} in {v}" for k, v in counts.items())

