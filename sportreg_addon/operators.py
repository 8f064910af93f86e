"""Operators: each one a thin call into the adapter, the pipeline (in a background process, driven by
``run_driver``) or the results module; domain errors become reports, and ``poll_message_set`` says why one
is greyed out."""

import logging
from pathlib import Path

import bpy
import numpy as np

from ..core.io.atomic import atomic_savez
from ..core.camera.pinhole import look_at_camera
from ..core.camera.sources import load_camera, undistort_frames
from ..core.errors import InputFileError, SportregError
from ..core.segmentation import SegmentationParams, segment_video
from ..core.status import SegmentationStatus
from ..core.io.video import read_clean_plate, read_masks, read_video
from . import ui_results
from .coaching import jump_to
from .adapter import (FIRST_FRAME, camera_to_blender, export_reference, load_reference, set_scene_fps,
                      set_video_background)
from .run_driver import RunDriver, load_results_into, output_dir, results_dir, running_job

log = logging.getLogger(__name__)


def _path(p):
    return bpy.path.abspath(p) if p else ""


def _props(context):
    return context.scene.sportreg


def _need(cls, ok, message):
    """Poll helper: ``ok``, and when it is not, the message that explains the greyed-out button."""
    if not ok:
        cls.poll_message_set(message)
    return bool(ok)


class _FileOperator:
    """An operator on the file named by the scene setting ``path_property``: greyed out until one is chosen."""

    bl_options = {"REGISTER", "UNDO"}
    path_property = ""
    path_missing = ""  # the poll message

    @classmethod
    def poll(cls, context):
        return _need(cls, getattr(_props(context), cls.path_property), cls.path_missing)


def _fail(op, exc):
    op.report({"ERROR"}, str(exc))
    return {"CANCELLED"}


# --- Set up -------------------------------------------------------------------------------------

class SPORTREG_OT_import_reference(_FileOperator, bpy.types.Operator):
    """Import the expert's reference motion and check it (units, frame rate, hierarchy)"""

    bl_idname = "sportreg.import_reference"
    bl_label = "Import Reference"
    path_property = "reference_path"
    path_missing = "Choose a reference motion file first"

    def execute(self, context):
        props = _props(context)
        scale = props.bvh_scale_m_per_unit or None
        try:
            ref = load_reference(_path(props.reference_path), scale)
        except SportregError as exc:
            return _fail(self, exc)
        props.reference_armature = ref.armature
        props.reference_summary = (f"{ref.postures.n_frames} frames, {ref.skeleton.n_joints} joints, "
                                   f"{ref.postures.fps:g} fps, {ref.scale_m_per_unit:g} m/unit")
        self.report({"INFO"}, f"Reference: {props.reference_summary}")
        return {"FINISHED"}


def _ensure_camera(context):
    props = _props(context)
    cam_ob = props.camera_object
    if cam_ob is None:
        cam_ob = bpy.data.objects.new("sportreg_camera", bpy.data.cameras.new("sportreg_camera"))
        context.scene.collection.objects.link(cam_ob)
        props.camera_object = cam_ob
    context.scene.camera = cam_ob
    return cam_ob


class SPORTREG_OT_load_video(_FileOperator, bpy.types.Operator):
    """Load the performer's video as the camera background; the scene's frame rate and range follow it"""

    bl_idname = "sportreg.load_video"
    bl_label = "Load Video"
    path_property = "video_path"
    path_missing = "Choose the performer's video file first"

    def execute(self, context):
        props, scene = _props(context), context.scene
        path = Path(_path(props.video_path))
        if not path.is_file():
            return _fail(self, InputFileError(path, "video file not found."))
        try:
            clip = bpy.data.movieclips.load(str(path), check_existing=True)
        except RuntimeError as exc:
            return _fail(self, InputFileError(path, f"Blender cannot open it as a video ({exc})."))
        if clip.frame_duration < 1 or clip.fps <= 0:
            return _fail(self, InputFileError(path, "Blender reads no frames or no frame rate from it."))
        set_scene_fps(scene, clip.fps)
        scene.frame_start = FIRST_FRAME
        scene.frame_end = FIRST_FRAME + clip.frame_duration - 1
        if props.camera_object is None:  # a camera from a file sets the resolution; otherwise the video does
            scene.render.resolution_x, scene.render.resolution_y = clip.size
            scene.render.resolution_percentage = 100
        set_video_background(_ensure_camera(context), clip)
        props.video_summary = f"{clip.frame_duration} frames, {clip.fps:.3f} fps, {clip.size[0]}x{clip.size[1]} px"
        self.report({"INFO"}, f"Video: {props.video_summary}")
        return {"FINISHED"}


class SPORTREG_OT_load_camera(_FileOperator, bpy.types.Operator):
    """Set the camera (created if none is picked) and the scene resolution from the camera file (.qca, JSON,
    TOML); lens distortion is dropped here (the run undistorts the video)"""

    bl_idname = "sportreg.load_camera"
    bl_label = "Camera from File"
    path_property = "camera_path"
    path_missing = "Choose a camera file (.qca, JSON or TOML, or a performer case's case.json) first"

    def execute(self, context):
        props = _props(context)
        try:
            camera = load_camera(_path(props.camera_path), props.camera_id or None)
            if camera.has_distortion:  # a Blender camera has no lens distortion
                _, camera = undistort_frames(np.zeros((1, camera.height_px, camera.width_px), np.uint8), camera)
            cam_ob = _ensure_camera(context)
            camera_to_blender(camera, cam_ob, context.scene)
        except SportregError as exc:
            return _fail(self, exc)
        self.report({"INFO"}, f"Camera '{cam_ob.name}': {camera.width_px}x{camera.height_px} px, "
                              f"f = {camera.fx_px:.1f} px")
        return {"FINISHED"}


class SPORTREG_OT_create_camera(bpy.types.Operator):
    """Create a camera 5 m in front of the reference armature (its -Y side), looking at it"""

    bl_idname = "sportreg.create_camera"
    bl_label = "Create Camera"
    bl_options = {"REGISTER", "UNDO"}

    distance_m: bpy.props.FloatProperty(name="Distance", default=5.0, min=0.5, unit="LENGTH",
                                        description="Distance in metres from the reference to the camera")
    fov_x_deg: bpy.props.FloatProperty(name="Field of View", default=45.0, min=5.0, max=150.0,
                                       description="Horizontal field of view in degrees")

    @classmethod
    def poll(cls, context):
        return _need(cls, _props(context).reference_armature is not None,
                     "Import or pick the reference armature first: the camera is aimed at it")

    def execute(self, context):
        props, scene = _props(context), context.scene
        arm = props.reference_armature
        heads = np.array([arm.matrix_world @ pb.head for pb in arm.pose.bones])
        centre = heads.mean(axis=0)
        eye = centre + np.array([0.0, -self.distance_m, 0.0])
        width = scene.render.resolution_x * scene.render.resolution_percentage // 100
        height = scene.render.resolution_y * scene.render.resolution_percentage // 100
        try:
            camera = look_at_camera(eye, centre, fov_x_deg=self.fov_x_deg, width_px=width, height_px=height)
            props.camera_object = None
            camera_to_blender(camera, _ensure_camera(context), scene)
        except SportregError as exc:
            return _fail(self, exc)
        props.camera_source = "OBJECT"
        return {"FINISHED"}


class SPORTREG_OT_preview_mask(bpy.types.Operator):
    """Show the current frame's performer mask (from the masks file) over the camera view"""

    bl_idname = "sportreg.preview_mask"
    bl_label = "Preview Mask"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        props = _props(context)
        if not props.masks_path:
            cls.poll_message_set("Choose the masks (.npz or a folder of PNGs) first")
            return False
        if props.camera_object is None:
            cls.poll_message_set("Load or pick the camera first: the mask is shown in its view")
            return False
        return True

    def execute(self, context):
        props, scene = _props(context), context.scene
        try:
            masks = read_masks(_path(props.masks_path))
        except SportregError as exc:
            return _fail(self, exc)
        i = int(np.clip(scene.frame_current - FIRST_FRAME, 0, len(masks) - 1))
        _show_mask(props, masks[i])
        self.report({"INFO"}, f"Mask of video frame {i}: {int(masks[i].sum())} px of {masks[i].size}")
        return {"FINISHED"}


def _show_mask(props, mask):
    """``mask`` tinted over the camera view (an image in front of the camera's background)."""
    h, w = mask.shape
    img = bpy.data.images.get("sportreg_mask_preview")
    if img is not None and tuple(img.size) != (w, h):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new("sportreg_mask_preview", w, h, alpha=True)
    rgba = np.zeros((h, w, 4), np.float32)
    rgba[mask] = (1.0, 0.2, 0.8, 0.6)
    img.pixels.foreach_set(rgba[::-1].ravel())  # Blender images are bottom row first
    img.update()
    cam = props.camera_object.data
    cam.show_background_images = True
    bg = next((b for b in cam.background_images if b.source == "IMAGE" and b.image == img), None)
    if bg is None:
        bg = cam.background_images.new()
        bg.source, bg.image = "IMAGE", img
    bg.display_depth = "FRONT"
    bg.alpha = 0.6


class SPORTREG_OT_segment_video(bpy.types.Operator):
    """Segment the performer in the video frames of the scene's frame range (stationary camera); the masks
    (empty outside the range) become the masks file, the current frame's mask is shown"""

    bl_idname = "sportreg.segment_video"
    bl_label = "Segment Video"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        props = _props(context)
        return (_need(cls, props.video_path, "Choose the performer's video file first")
                and _need(cls, props.camera_object is not None,
                          "Load the video (or pick the camera) first: the mask is shown in the camera's view"))

    def execute(self, context):
        props, scene = _props(context), context.scene
        video_path = _path(props.video_path)
        try:
            frames, _ = read_video(video_path)
            first = int(np.clip(scene.frame_start - FIRST_FRAME, 0, len(frames) - 1))
            last = int(np.clip(scene.frame_end - FIRST_FRAME, first, len(frames) - 1))
            plate = read_clean_plate(_path(props.clean_plate_path)) if props.clean_plate_path else None
            res = segment_video(frames[first:last + 1], SegmentationParams(), plate)
        except SportregError as exc:
            return _fail(self, exc)
        if res.status in (SegmentationStatus.NO_PERSON, SegmentationStatus.MOVING_CAMERA):  # else the largest person
            return _fail(self, InputFileError(video_path, f"segmentation failed ({res.status}): {res.message}"))
        masks = np.zeros(frames.shape[:3], bool)
        masks[first:last + 1] = res.masks
        out = Path(output_dir(props))
        try:
            out.mkdir(parents=True, exist_ok=True)
            atomic_savez(out / "segmented_masks.npz", silhouettes=masks)
        except (OSError, SportregError) as exc:
            return _fail(self, exc)
        props.masks_path, props.mask_source = str(out / "segmented_masks.npz"), "MASKS"
        i = int(np.clip(scene.frame_current - FIRST_FRAME, 0, len(masks) - 1))
        _show_mask(props, masks[i])
        level = {"WARNING"} if res.status != "ok" else {"INFO"}
        self.report(level, f"Segmented video frames {first}-{last}: {res.message} Masks: {props.masks_path}")
        return {"FINISHED"}


# --- Run ----------------------------------------------------------------------------------------

class _RunStages:
    """Start the pipeline in a background process; modal (timer, Esc cancels) when invoked from the UI,
    blocking until the end when executed from a script."""

    bl_options = {"REGISTER"}
    last_stage = 4

    @classmethod
    def poll(cls, context):
        props = _props(context)
        camera = (props.camera_path and props.camera_source == "FILE") or props.camera_object is not None
        return (_need(cls, running_job() is None,
                      "A registration job is running: wait for it or cancel it (Esc)")
                and _need(cls, props.reference_path or props.reference_armature is not None,
                          "Choose the reference motion (file or armature) first")
                and _need(cls, cls.last_stage < 2 or props.mask_source != "MASKS" or props.masks_path,
                          "Stages 2-4 need the performer's masks: choose the masks file first (or segment the "
                          "video)")
                and _need(cls, cls.last_stage < 2 or props.mask_source != "SEGMENT" or props.video_path,
                          "Segmenting needs the performer's video: choose the video file first")
                and _need(cls, cls.last_stage < 2 or camera or props.video_path,
                          "Stages 2-4 need the video's camera: choose a camera file or pick a camera (with a "
                          "video and no camera, one is estimated)"))

    def execute(self, context):
        try:
            driver = RunDriver(context, self.last_stage, self.report).start()
        except SportregError as exc:
            return _fail(self, exc)
        return driver.wait()

    def invoke(self, context, event):
        try:
            self._driver = RunDriver(context, self.last_stage, self.report).start()
        except SportregError as exc:
            return _fail(self, exc)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._driver.job.cancel()
        if event.type not in {"TIMER", "ESC"}:
            return {"PASS_THROUGH"}
        result = self._driver.step()
        if result != {"RUNNING_MODAL"}:
            context.window_manager.event_timer_remove(self._timer)
        return result


class SPORTREG_OT_run_reference(_RunStages, bpy.types.Operator):
    """Stage 1: import the reference in the background and project it through the camera (seconds)"""

    bl_idname = "sportreg.run_reference"
    bl_label = "Run Stage 1"
    last_stage = 1


class SPORTREG_OT_run_alignment(_RunStages, bpy.types.Operator):
    """Stages 1-2: the temporal correspondence and rigid transform of the video against the reference"""

    bl_idname = "sportreg.run_alignment"
    bl_label = "Run Stages 1-2"
    last_stage = 2


class SPORTREG_OT_run_all(_RunStages, bpy.types.Operator):
    """All stages (1-4) in the background: posture candidates take seconds per video frame"""

    bl_idname = "sportreg.run_all"
    bl_label = "Run All"
    last_stage = 4


class SPORTREG_OT_cancel_run(bpy.types.Operator):
    """Stop the running registration job (outputs of finished stages stay)"""

    bl_idname = "sportreg.cancel_run"
    bl_label = "Cancel Run"

    @classmethod
    def poll(cls, context):
        return _need(cls, running_job() is not None, "No registration job is running")

    def execute(self, context):
        running_job().cancel()  # the run operator's next timer step reports it
        return {"FINISHED"}


# --- Inspect ------------------------------------------------------------------------------------

class SPORTREG_OT_load_results(bpy.types.Operator):
    """Load a finished run: the performer and the matched reference keyed on video frames, errors as curves"""

    bl_idname = "sportreg.load_results"
    bl_label = "Load Results"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _need(cls, (Path(results_dir(_props(context))) / "registration.npz").is_file(),
                     "No registration.npz in the results (or output) folder: run all stages first")

    def execute(self, context):
        try:
            load_results_into(context)
        except SportregError as exc:
            return _fail(self, exc)
        self.report({"INFO"}, f"sportreg: {_props(context).results_summary}")
        return {"FINISHED"}


def _poll_results(cls, context):
    perf = _props(context).performer_armature
    return _need(cls, perf is not None and ui_results.ERRORS_PROP in perf, "Load the results first")


class SPORTREG_OT_jump_worst_frame(bpy.types.Operator):
    """Go to one of the video frames with the highest posture error"""

    bl_idname = "sportreg.jump_worst_frame"
    bl_label = "Jump to Worst Frame"

    rank: bpy.props.IntProperty(name="Rank", default=0, min=0,
                                description="0 is the worst frame, 1 the second worst, and so on (a count)")

    @classmethod
    def poll(cls, context):
        return _poll_results(cls, context)

    def execute(self, context):
        worst = ui_results.worst_frames(_props(context).performer_armature, self.rank + 1)
        return jump_to(self, context.scene, [(f, f"Frame {f}: posture error {e:.1f} deg") for f, e in worst],
                       self.rank, "video frames")


class SPORTREG_OT_set_candidate(bpy.types.Operator):
    """Show another stage-3 candidate posture for the current video frame (the display only)"""

    bl_idname = "sportreg.set_candidate"
    bl_label = "Set Candidate"
    bl_options = {"REGISTER", "UNDO"}

    candidate: bpy.props.IntProperty(name="Candidate", default=0, min=0,
                                     description="Index of the candidate posture of this frame (0-based count)")

    @classmethod
    def poll(cls, context):
        return _poll_results(cls, context) and _need(
            cls, ui_results.n_candidates(_props(context).performer_armature, context.scene.frame_current) > 0,
            "registration.npz holds no candidate postures for this frame (a skipped frame, or results of an older run)")

    def execute(self, context):
        try:
            err = ui_results.set_candidate(context.scene, _props(context).performer_armature,
                                           context.scene.frame_current, self.candidate)
        except SportregError as exc:
            return _fail(self, exc)
        self.report({"INFO"}, f"Candidate {self.candidate}: posture error {err:.1f} deg")
        return {"FINISHED"}


class SPORTREG_OT_export_comparison(bpy.types.Operator):
    """Export the performer and the matched reference (keyed on video frames) as two FBX or GLB files"""

    bl_idname = "sportreg.export_comparison"
    bl_label = "Export Comparison"

    filepath: bpy.props.StringProperty(subtype="FILE_PATH", description="Base path of the exported files; "
                                       "_performer and _reference are added before the extension (.fbx or .glb)")
    filter_glob: bpy.props.StringProperty(default="*.fbx;*.glb", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return _poll_results(cls, context) and _need(
            cls, _props(context).matched_reference_armature is not None,
            "The matched reference armature is missing: load the results again")

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = str(Path(results_dir(_props(context))) / "comparison.fbx")
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        props, scene = _props(context), context.scene
        base = Path(_path(self.filepath))
        if base.suffix.lower() not in (".fbx", ".glb"):
            return _fail(self, InputFileError(base, "choose a .fbx or .glb file name."))
        n = len(props.performer_armature["sportreg_chosen_candidate"])
        keep = scene.frame_start, scene.frame_end, scene.frame_current
        written = []
        try:
            for ob, tag in ((props.performer_armature, "performer"), (props.matched_reference_armature, "reference")):
                path = base.with_name(f"{base.stem}_{tag}{base.suffix}")
                export_reference(ob, path, FIRST_FRAME, FIRST_FRAME + n - 1)
                written.append(str(path))
        except SportregError as exc:
            return _fail(self, exc)
        finally:
            scene.frame_start, scene.frame_end = keep[0], keep[1]
            scene.frame_set(keep[2])
        self.report({"INFO"}, f"Exported {', '.join(written)}")
        return {"FINISHED"}


classes = (
    SPORTREG_OT_import_reference, SPORTREG_OT_load_video, SPORTREG_OT_load_camera, SPORTREG_OT_create_camera,
    SPORTREG_OT_preview_mask, SPORTREG_OT_segment_video, SPORTREG_OT_run_reference, SPORTREG_OT_run_alignment,
    SPORTREG_OT_run_all, SPORTREG_OT_cancel_run, SPORTREG_OT_load_results, SPORTREG_OT_jump_worst_frame,
    SPORTREG_OT_set_candidate, SPORTREG_OT_export_comparison,
)
