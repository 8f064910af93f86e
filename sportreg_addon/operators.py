"""Operators: each one a thin call into the adapter / pipeline; domain errors become reports."""

import bpy

from ..core.errors import SportregError
from .adapter import load_reference


class SPORTREG_OT_import_reference(bpy.types.Operator):
    """Import the expert's reference motion and check it (units, frame rate, hierarchy)"""

    bl_idname = "sportreg.import_reference"
    bl_label = "Import Reference"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        props = context.scene.sportreg
        if not props.reference_path:
            cls.poll_message_set("Choose a reference motion file first")
            return False
        return True

    def execute(self, context):
        props = context.scene.sportreg
        scale = props.bvh_scale_m_per_unit or None
        try:
            ref = load_reference(bpy.path.abspath(props.reference_path), scale)
        except SportregError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        props.reference_armature = ref.armature
        props.reference_summary = (f"{ref.postures.n_frames} frames, {ref.skeleton.n_joints} joints, "
                                   f"{ref.postures.fps:g} fps, {ref.scale_m_per_unit:g} m/unit")
        self.report({"INFO"}, f"Reference: {props.reference_summary}")
        return {"FINISHED"}
