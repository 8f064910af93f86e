"""The one place where bpy objects and core arrays meet.

Everything that converts between Blender data (armatures, actions, cameras) and
``core`` objects (Skeleton, PostureSequence, PinholeCamera) lives in this package.
"""

from .armature import (armature_from_skeleton, joint_heads_world, key_custom_property, postures_from_armature,
                       skeleton_from_armature, write_postures)
from .body import body_objects, skinned_body_object
from .camera import (FIRST_FRAME, camera_from_blend, camera_from_blender, camera_to_blender, set_scene_fps,
                     set_video_background)
from .reference_io import export_armatures, export_reference, import_reference, load_reference

__all__ = [
    "armature_from_skeleton", "body_objects", "skinned_body_object",
    "joint_heads_world", "key_custom_property", "postures_from_armature", "skeleton_from_armature",
    "write_postures", "camera_from_blend", "camera_from_blender", "camera_to_blender", "FIRST_FRAME", "set_scene_fps",
    "set_video_background", "export_armatures", "export_reference", "import_reference", "load_reference",
]
