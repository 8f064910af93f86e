"""The files of a run that hold its numbers (pipeline helpers): ``report.json``, the arrays (``masks.npz``,
``alignment.npz``, ``registration.npz``) and the posture-error CSV tables.

Apart from ``pipeline`` so that its stages read as steps, not file layouts; the PNG figures are in
``figures``, the Blender files in ``outputs``. ``run`` is the pipeline's run state: ``out`` (the output
folder), ``wrote(key, path)``, ``report``, ``result``, ``job``, ``stage`` and ``t_start``. Per-frame
arguments cover all video frames (``valid``: the registered ones).
"""

import logging
import time
from dataclasses import asdict
from pathlib import Path

import bpy
import numpy as np

from ..core.io.atomic import atomic_savez, atomic_write_json, atomic_write_text
from ..core.errors import InputFileError
from ..core.status import JobStatus
from ..core.io.report import per_bone_csv, per_frame_csv, per_frame_per_bone_csv, versions
from ..core.io.cache import file_digest

log = logging.getLogger(__name__)

REPORT_NAME = "report.json"


def write_report(run):
    """``report.json``: the run's status, its report sections, parameters, versions, timings and outputs; a
    report that cannot be written fails an ok run (a run that failed already keeps its message)."""
    job, result = run.job, run.result
    payload = {"status": result.status, "message": result.message, "failed_stage": None
               if result.status == "ok" else run.stage}
    payload.update(run.report)
    payload["parameters"] = asdict(job)
    payload["versions"] = versions({"bpy": bpy.app.version_string})
    payload["timings_s"] = {h["stage"]: h["seconds"] for h in result.history}
    payload["timings_s"]["total"] = round(time.perf_counter() - run.t_start, 3)
    payload["cpu_timings_s"] = {h["stage"]: h.get("cpu_seconds", 0.0) for h in result.history}  # cached: 0
    payload.update(figures=result.figures, history=result.history, outputs=dict(result.outputs))
    path = run.out / REPORT_NAME
    try:
        atomic_write_json(path, payload)
        result.outputs["report"] = str(path)
    except InputFileError as exc:
        if result.status == "ok":
            result.status = JobStatus.FAILED
            result.message = str(exc)
        else:
            result.message += f" (and the report could not be written: {exc})"
        log.error("%s", exc)


def input_entry(path, **extra):
    """Path and content hash of an input for the report (no hash when it cannot be read: its loader says why)."""
    if path is None:
        return None
    try:
        digest = file_digest(path) if Path(path).exists() else None
    except OSError:
        digest = None
    return {"path": str(Path(path).resolve()), "sha256": digest, **extra}


def write_masks(run, masks):
    npz = run.out / "masks.npz"
    atomic_savez(npz, silhouettes=masks)
    run.wrote("masks", npz)


def write_alignment(run, res, full_c, valid):
    """Stage 2's result (an AlignmentResult on the registered frames) with C over all frames."""
    npz = run.out / "alignment.npz"
    atomic_savez(npz, correspondence=full_c, registered_frames=np.nonzero(valid)[0], yaw_deg=res.yaw_deg,
                 translation_m=res.translation_m, pivot_m=res.pivot_m, frame_cost=res.frame_cost,
                 cost=res.cost.astype(np.float32))
    run.wrote("alignment_arrays", npz)


def write_registration(run, skeleton, res, valid, full_c, chosen_full, eps, per_bone, performer, band):
    """Stages 3-4's result (``res``, a RegistrationResult on the registered frames), every frame's candidates and
    the per-bone error's noise band ``band`` (n_video_frames, J)."""
    npz = run.out / "registration.npz"
    # Every frame's candidates (the UI switches between them), NaN-padded to the largest set; NaN on skipped frames.
    n_l = max(len(cs.postures) for cs in res.candidates)
    n_j = skeleton.n_joints
    cand_root = np.full((len(valid), n_l, 3), np.nan)
    cand_rot = np.full((len(valid), n_l, n_j, 4), np.nan)
    for i, cs in zip(np.nonzero(valid)[0], res.candidates):
        for l, p in enumerate(cs.postures):
            cand_root[i, l], cand_rot[i, l] = p.root_translation_m[0], p.local_rotations_wxyz[0]
    atomic_savez(npz, correspondence=full_c, registered_frames=np.nonzero(valid)[0], chosen_candidate=chosen_full,
                 frame_error_deg=eps, per_bone_error_deg=per_bone, per_bone_band_deg=band,
                 performer_root_translation_m=performer.root_translation_m,
                 performer_local_rotations_wxyz=performer.local_rotations_wxyz,
                 candidate_root_translation_m=cand_root, candidate_local_rotations_wxyz=cand_rot,
                 joint_names=np.array(skeleton.joint_names))
    run.wrote("registration_arrays", npz)


def write_error_tables(run, valid, full_c, eps, per_bone, chosen_full, ncand_full, names, scored, summary, band):
    """The posture error per frame, per frame and bone (the ``scored`` bones, with their noise ``band``) and per
    bone (``summary``)."""
    fps = run.report["video"]["fps"]
    csv = run.out / "posture_error_per_frame.csv"
    atomic_write_text(csv, per_frame_csv({
        "time_s": [i / fps for i in range(len(valid))] if fps else [None] * len(valid),
        "registered": [int(v) for v in valid], "stage2_reference_frame": run.report["frames"]["stage2_correspondence"],
        "reference_frame": full_c.tolist(), "posture_error_deg": eps.tolist(), "chosen_candidate": chosen_full.tolist(),
        "n_candidates": ncand_full.tolist()}))
    run.wrote("per_frame_csv", csv)
    csv = run.out / "posture_error_per_bone.csv"
    atomic_write_text(csv, per_frame_per_bone_csv(full_c, eps, per_bone, names, scored, band))
    run.wrote("posture_error_csv", csv)
    csv = run.out / "bone_error_summary.csv"
    atomic_write_text(csv, per_bone_csv(summary))
    run.wrote("per_bone_csv", csv)
