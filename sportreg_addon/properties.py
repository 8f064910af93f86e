import bpy


class SportregSceneProperties(bpy.types.PropertyGroup):
    reference_path: bpy.props.StringProperty(
        name="Reference", subtype="FILE_PATH",
        description="The expert's reference motion file: BVH, FBX, glTF/GLB or .blend with an animated armature")
    bvh_scale_m_per_unit: bpy.props.FloatProperty(
        name="BVH Scale", default=0.0, min=0.0, soft_max=1.0, precision=5,
        description="Metres per BVH length unit; 0 guesses the unit from the skeleton's height")
    reference_armature: bpy.props.PointerProperty(
        name="Reference Armature", type=bpy.types.Object,
        description="The armature imported from the reference file")
    reference_summary: bpy.props.StringProperty(
        name="Summary", description="What the last import found (frames, joints, frame rate, units)")
