"""A pipeline run seen from the UI: where it writes, the job's settings from the panel, the driver of the
background job (start, then a step per timer tick or a blocking wait; the end goes to the operator's report
and the panel), the session's one running job, and loading a finished run's results into the scene.

The operators (``operators``) call these; they stand apart so that the operators stay thin. The child
process's side is ``background_job``.
"""

import json
import tempfile
from pathlib import Path

import bpy
import numpy as np

from ..core.errors import InputFileError, SportregError
from ..core.job import parse_event_frames
from . import ui_results
from .adapter import camera_from_blender
from .background_job import BackgroundJob

PACKAGE = __package__.rpartition(".")[0]  # "sportreg" in development, "bl_ext.<repo>.sportreg" installed
STAGE_LABELS = {1: "reference and camera", 2: "up to stage 2 (timing)", 4: "all stages"}
_running = {"job": None}  # the one background job of this Blender session


# operators has the same two helpers; importing them from there would be a circular import.
def _path(p):
    return bpy.path.abspath(p) if p else ""


def _props(context):
    return context.scene.sportreg


def running_job():
    """The BackgroundJob this session runs, or None."""
    return _running["job"]


def cancel_running_job():
    """Stop a running job (add-on unregistration) without waiting for its operator."""
    job = _running["job"]
    if job is not None:
        job.cancel()
        _running["job"] = None


def output_dir(props):
    out = _path(props.output_dir)
    if not out or out.startswith("//"):  # an unsaved file: "//" cannot be resolved (Blender's own temp
        out = str(Path(tempfile.gettempdir()) / "sportreg_results")  # folder would vanish when it quits)
    return out


def results_dir(props):
    return _path(props.results_dir) or output_dir(props)


def load_results_into(context):
    props = _props(context)
    res, perf_ob, ref_ob = ui_results.load_results(context.scene, results_dir(props), props.comparison_offset_m)
    props.performer_armature, props.matched_reference_armature = perf_ob, ref_ob
    ui_results.colour_by_error(context.scene)
    props.results_summary = (f"{res.n_video_frames} video frames, mean posture error "
                             f"{float(np.mean(res.frame_error_deg)):.1f} deg")
    return res


def job_settings(context, last_stage):
    """The flat settings of a background job (see background_job.job_from_settings) from the panel."""
    props, scene = _props(context), context.scene
    out = Path(output_dir(props))
    reference = _path(props.reference_path)
    if not reference:
        arm = props.reference_armature
        if arm is None:
            raise InputFileError("reference", "choose a reference file or pick the reference armature.")
        out.mkdir(parents=True, exist_ok=True)
        reference = str(out / "reference_armature.blend")
        ids = {arm, arm.data} | ({arm.animation_data.action} if arm.animation_data and arm.animation_data.action
                                 else set())
        bpy.data.libraries.write(reference, ids, fake_user=True)
    camera = None
    if last_stage >= 2 or props.camera_object is not None or props.camera_path:
        if props.camera_source == "FILE" and props.camera_path:
            camera = _path(props.camera_path)
        elif props.camera_object is not None:
            out.mkdir(parents=True, exist_ok=True)
            camera = str(out / "camera.json")
            Path(camera).write_text(json.dumps(camera_from_blender(props.camera_object, scene).to_dict(), indent=2))
    masks = _path(props.masks_path) or None if props.mask_source == "MASKS" else None
    return {"reference_path": reference, "output_dir": str(out), "masks_path": masks, "camera_path": camera,
            "camera_id": (props.camera_id or None) if camera == _path(props.camera_path) else None,
            "video_path": _path(props.video_path) or None,
            "clean_plate_path": _path(props.clean_plate_path) or None,
            "truth_dir": _path(props.truth_dir) or None, "bvh_scale_m_per_unit": props.bvh_scale_m_per_unit or None,
            "k": props.window_factor_k, "initial_yaw_deg": props.initial_yaw_deg, "last_stage": last_stage,
            "max_video_frames": props.max_video_frames or None, "n_candidates": props.n_candidates,
            "smoothness_per_deg": props.smoothness_per_deg,
            "deviation_smoothing_frames": props.deviation_smoothing_frames, "save_blend": props.save_blend,
            "comparison_video": props.comparison_video,
            "body_model": props.body_model, "phase_motion": props.phase_motion, "handedness": props.handedness,
            "phase_frames": parse_event_frames([p for p in props.phase_frames.split(",") if p.strip()],
                                               "Phase Frames"),
            "working_person_height_px": props.working_person_height_px,
            "camera_solve": props.camera_solve, "camera_fov_deg": props.camera_fov_deg or None}


class RunDriver:
    """One run of the pipeline in a background process, seen from the UI: :meth:`start`, then :meth:`step`
    on every timer tick (the modal operator) or :meth:`wait` (a script), which returns the operator result.

    ``report(level_set, message)`` is the operator's ``self.report``. Progress goes to the window
    manager's progress indicator, the workspace status text and ``Scene.sportreg.job_status``.
    """

    def __init__(self, context, last_stage, report):
        self.context, self.last_stage, self.report = context, last_stage, report
        self.job = None

    def start(self):
        props = _props(self.context)
        self.job = BackgroundJob(job_settings(self.context, self.last_stage), PACKAGE).start()
        _running["job"] = self.job
        props.job_running, props.job_progress = True, 0.0
        props.job_status = f"Running {STAGE_LABELS[self.last_stage]}..."
        self.context.window_manager.progress_begin(0, 100)
        return self

    def _show_progress(self, stage, i, n):
        props = _props(self.context)
        props.job_progress = i / max(n, 1)
        props.job_status = f"{i}/{n} {stage}"
        self.context.window_manager.progress_update(props.job_progress * 100)
        if self.context.workspace is not None:
            self.context.workspace.status_text_set(f"sportreg: {props.job_status} (Esc cancels)")

    def step(self):
        """One poll of the child: {'RUNNING_MODAL'} while it runs, else the finished operator's result."""
        state = self.job.poll()
        p = self.job.progress()
        if p is not None:
            self._show_progress(*p)
        return {"RUNNING_MODAL"} if state == "running" else self._finish(state)

    def wait(self):
        state = self.job.wait(on_progress=self._show_progress)
        return self._finish(state)

    def _finish(self, state):
        props, job = _props(self.context), self.job
        _running["job"] = None
        props.job_running = False
        self.context.window_manager.progress_end()
        if self.context.workspace is not None:
            self.context.workspace.status_text_set(None)
        message = job.message()
        if state == "cancelled":
            props.job_status = "Cancelled"
            self.report({"WARNING"}, "sportreg: the run was cancelled; outputs of finished stages stay")
            return {"CANCELLED"}
        if state != "ok":
            props.job_status = f"Failed: {message}"
            self.report({"ERROR"}, f"sportreg: {message} (log: {job.out / 'job.log'})")
            return {"CANCELLED"}
        props.job_progress = 1.0
        props.job_status = f"Done: {message}"
        if self.last_stage >= 4 and (job.out / "registration.npz").is_file():
            props.results_dir = str(job.out)
            try:
                load_results_into(self.context)
            except SportregError as exc:
                self.report({"ERROR"}, str(exc))
                return {"CANCELLED"}
        for warning in _report_warnings(job.out):
            self.report({"WARNING"}, f"sportreg: {warning}")
        self.report({"INFO"}, f"sportreg: {message}")
        return {"FINISHED"}


def _report_warnings(folder):
    """The "warnings" of a finished run's report.json (a poor match, an estimated camera, several people)."""
    try:
        return list(json.loads((Path(folder) / "report.json").read_text()).get("warnings", []))
    except (OSError, ValueError):
        return []
