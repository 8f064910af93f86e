"""Operators of the coaching view: jump to a phase, export the comparison video of a finished run."""

from pathlib import Path

import bpy

from ..core.errors import SportregError
from .coaching import jump_to, phases_of
from .comparison_video import inputs_from_results, write_comparison_video
from .run_driver import results_dir


def _phases(context):
    return phases_of(context.scene.sportreg.performer_armature)


class SPORTREG_OT_jump_phase(bpy.types.Operator):
    """Go to the video frame of a motion phase (a timeline marker of the results)"""

    bl_idname, bl_label = "sportreg.jump_phase", "Jump to Phase"
    index: bpy.props.IntProperty(description="Index of the phase in the results' phase list (0 is the first)",
                                 name="Phase", min=0)

    @classmethod
    def poll(cls, context):
        if _phases(context):
            return True
        cls.poll_message_set("The loaded results have no phase that reaches the video")
        return False

    def execute(self, context):
        targets = [(frame, f"Phase {name}: frame {frame}") for name, frame in _phases(context)]
        return jump_to(self, context.scene, targets, self.index, "phases")


class SPORTREG_OT_export_comparison_video(bpy.types.Operator):
    """Write the comparison video (mp4) of the loaded results: the video with the recovered skeleton coloured by
    error beside the expert rendered from the same camera"""

    bl_idname = "sportreg.export_comparison_video"
    bl_label = "Export Comparison Video"

    filepath: bpy.props.StringProperty(subtype="FILE_PATH", description="The .mp4 file to write")
    filter_glob: bpy.props.StringProperty(default="*.mp4", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        perf = context.scene.sportreg.performer_armature
        if perf is None or "sportreg_results_dir" not in perf:
            cls.poll_message_set("Load the results of a finished run first")
            return False
        return True

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = str(Path(results_dir(context.scene.sportreg)) / "comparison.mp4")
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        path = Path(bpy.path.abspath(self.filepath))
        wm = context.window_manager
        try:
            inputs = inputs_from_results(context.scene.sportreg.performer_armature["sportreg_results_dir"])
            wm.progress_begin(0, inputs.performer.n_frames)
            fig = write_comparison_video(path, inputs, progress=lambda stage, i, n: wm.progress_update(i))
        except SportregError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        self.report({"INFO"}, f"Wrote {path} ({fig['n_frames']} frames, {fig['bytes'] / 1e6:.1f} MB)")
        return {"FINISHED"}


classes = (SPORTREG_OT_jump_phase, SPORTREG_OT_export_comparison_video)
