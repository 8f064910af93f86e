"""The "SportReg" sidebar tab of the 3D viewport: Set Up, Run, Inspect."""

import bpy

from . import coaching, ui_results


class _SportregPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "SportReg"


class SPORTREG_PT_main(_SportregPanel, bpy.types.Panel):
    bl_idname = "SPORTREG_PT_main"
    bl_label = "SportReg"

    def draw(self, context):
        props = context.scene.sportreg
        self.layout.label(text=props.job_status or "Set up the reference, the video and the camera, then run.")


class SPORTREG_PT_setup(_SportregPanel, bpy.types.Panel):
    bl_idname = "SPORTREG_PT_setup"
    bl_label = "Set Up"
    bl_parent_id = "SPORTREG_PT_main"

    def draw(self, context):
        props = context.scene.sportreg
        layout = self.layout
        box = layout.box()
        box.label(text="Reference", icon="ARMATURE_DATA")
        box.prop(props, "reference_path")
        box.prop(props, "bvh_scale_m_per_unit")
        box.operator("sportreg.import_reference", icon="IMPORT")
        box.prop(props, "reference_armature")
        if props.reference_summary:
            box.label(text=props.reference_summary)
        box = layout.box()
        box.label(text="Video and Camera", icon="CAMERA_DATA")
        box.prop(props, "video_path")
        box.operator("sportreg.load_video", icon="FILE_MOVIE")
        if props.video_summary:
            box.label(text=props.video_summary)
        box.prop(props, "camera_path")
        box.prop(props, "camera_id")
        row = box.row(align=True)
        row.operator("sportreg.load_camera", icon="IMPORT")
        row.operator("sportreg.create_camera", icon="ADD")
        box.prop(props, "camera_object")
        box.prop(props, "camera_source", expand=True)
        box = layout.box()
        box.label(text="Performer's Body Regions", icon="MOD_MASK")
        box.prop(props, "mask_source", expand=True)
        box.prop(props, "masks_path")
        box.prop(props, "clean_plate_path")
        row = box.row(align=True)
        row.operator("sportreg.preview_mask", icon="HIDE_OFF")
        row.operator("sportreg.segment_video", icon="MOD_MASK")
        box.prop(props, "truth_dir")


class SPORTREG_PT_solver(_SportregPanel, bpy.types.Panel):
    bl_idname = "SPORTREG_PT_solver"
    bl_label = "Solver Settings"
    bl_parent_id = "SPORTREG_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        props = context.scene.sportreg
        col = self.layout.column()
        for name in ("window_factor_k", "initial_yaw_deg", "n_candidates", "smoothness_per_deg",
                     "deviation_smoothing_frames", "body_model", "working_person_height_px", "camera_solve",
                     "camera_fov_deg", "max_video_frames",
                     "phase_motion", "handedness", "phase_frames", "save_blend", "comparison_video", "output_dir"):
            col.prop(props, name)


class SPORTREG_PT_run(_SportregPanel, bpy.types.Panel):
    bl_idname = "SPORTREG_PT_run"
    bl_label = "Run"
    bl_parent_id = "SPORTREG_PT_main"

    def draw(self, context):
        props = context.scene.sportreg
        col = self.layout.column()
        row = col.row(align=True)
        row.operator("sportreg.run_reference", text="Stage 1")
        row.operator("sportreg.run_alignment", text="Stages 1-2")
        col.operator("sportreg.run_all", icon="PLAY")
        if props.job_running:
            col.prop(props, "job_progress", text="Progress", slider=True)
            col.operator("sportreg.cancel_run", icon="CANCEL")
        if props.job_status:
            col.label(text=props.job_status)


class SPORTREG_PT_inspect(_SportregPanel, bpy.types.Panel):
    bl_idname = "SPORTREG_PT_inspect"
    bl_label = "Inspect"
    bl_parent_id = "SPORTREG_PT_main"

    def draw(self, context):
        props, scene = context.scene.sportreg, context.scene
        layout = self.layout
        layout.prop(props, "results_dir")
        layout.operator("sportreg.load_results", icon="FILE_REFRESH")
        perf = props.performer_armature
        if perf is None or ui_results.ERRORS_PROP not in perf:
            return
        layout.label(text=props.results_summary)
        layout.prop(props, "comparison_offset_m")
        layout.prop(props, "error_scale_deg")
        mean, bones = ui_results.frame_errors(perf, scene.frame_current)
        box = layout.box()
        box.label(text=f"Frame {scene.frame_current}: posture error {mean:.1f} deg", icon="ERROR")
        for name, err in sorted(bones.items(), key=lambda kv: -kv[1])[:10]:
            row = box.row()
            row.label(text=name)
            row.label(text=f"{err:.1f} deg")
        phases = coaching.phases_of(perf)
        if phases:
            box = layout.box()
            box.label(text="Phases", icon="MARKER_HLT")
            for index, (name, frame) in enumerate(phases):
                op = box.operator("sportreg.jump_phase", text=f"{name}: frame {frame}",
                                  depress=frame == scene.frame_current)
                op.index = index
        box = layout.box()
        box.label(text="Worst frames")
        box.prop(props, "n_worst_frames")
        for rank, (frame, err) in enumerate(ui_results.worst_frames(perf, props.n_worst_frames)):
            op = box.operator("sportreg.jump_worst_frame", text=f"Frame {frame}: {err:.1f} deg")
            op.rank = rank
        n = ui_results.n_candidates(perf, scene.frame_current)
        row = layout.row(align=True)
        if n == 0:
            row.operator("sportreg.set_candidate", text="Candidates: none saved")
        for c in range(n):
            row.operator("sportreg.set_candidate", text=str(c)).candidate = c
        layout.operator("sportreg.export_comparison", icon="EXPORT")
        layout.operator("sportreg.export_comparison_video", icon="FILE_MOVIE")


classes = (SPORTREG_PT_main, SPORTREG_PT_setup, SPORTREG_PT_solver, SPORTREG_PT_run, SPORTREG_PT_inspect)
