import bpy


class SPORTREG_PT_main(bpy.types.Panel):
    bl_idname = "SPORTREG_PT_main"
    bl_label = "sportreg"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "sportreg"

    def draw(self, context):
        props = context.scene.sportreg
        col = self.layout.column()
        col.prop(props, "reference_path")
        col.prop(props, "bvh_scale_m_per_unit")
        col.operator("sportreg.import_reference")
        if props.reference_summary:
            col.label(text=props.reference_summary)
