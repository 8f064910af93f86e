"""Body model -> Blender: one mesh object per part, parented to its bone, moving with the armature."""

import bpy
import numpy as np
from mathutils import Matrix

from ...core.errors import ParameterError


def body_objects(body, skeleton, armature_ob, collection=None, name_prefix="body"):
    """Mesh objects for every part of ``body``, parented to the bones of ``armature_ob``.

    The armature must be at its rest pose when this is called (pose bones are not
    consulted: rest matrices place the parts), e.g. straight after
    ``armature_from_skeleton``. Returns the list of objects in part order.
    """
    collection = collection or bpy.context.scene.collection
    bones = armature_ob.data.bones
    missing = [skeleton.joint_names[j] for j in body.part_joint_indices if skeleton.joint_names[j] not in bones]
    if missing:
        raise ParameterError(f"armature '{armature_ob.name}' lacks the bones {missing} that body '{body.name}' uses.")
    arm_mw = np.array(armature_ob.matrix_world)
    objects = []
    for part, name in enumerate(body.part_names):
        verts, tris = body.part_vertices(part)
        mesh = bpy.data.meshes.new(f"{name_prefix}_{name}")
        mesh.vertices.add(len(verts))
        mesh.vertices.foreach_set("co", verts.astype(np.float32).ravel())
        mesh.loops.add(3 * len(tris))
        mesh.loops.foreach_set("vertex_index", tris.astype(np.int32).ravel())
        mesh.polygons.add(len(tris))
        mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(tris), 3, dtype=np.int32))
        mesh.update()
        ob = bpy.data.objects.new(mesh.name, mesh)
        collection.objects.link(ob)
        bone_name = skeleton.joint_names[body.part_joint_indices[part]]
        ob.parent = armature_ob
        ob.parent_type = "BONE"
        ob.parent_bone = bone_name
        # Bone parenting is relative to the bone's tail: place the part at the bone's head frame instead.
        ob.matrix_world = Matrix((arm_mw @ np.array(bones[bone_name].matrix_local)).tolist())
        objects.append(ob)
    return objects
