"""Body model -> Blender: one mesh object per part, parented to its bone (the solver's rigid parts), or one skinned
mesh (``core.body.skinned``) with a vertex group per bone and an Armature modifier (what an animator opens)."""

import bpy
import numpy as np
from mathutils import Matrix

from ...core.errors import ParameterError


def _mesh(name, verts, tris):
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(verts))
    mesh.vertices.foreach_set("co", np.asarray(verts, dtype=np.float32).ravel())
    mesh.loops.add(3 * len(tris))
    mesh.loops.foreach_set("vertex_index", np.asarray(tris, dtype=np.int32).ravel())
    mesh.polygons.add(len(tris))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(tris), 3, dtype=np.int32))
    mesh.update()
    return mesh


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
        mesh = _mesh(f"{name_prefix}_{name}", *body.part_vertices(part))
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


def skinned_body_object(skinned, armature_ob, name, collection=None):
    """One mesh object for a ``core.body.skinned.SkinnedBody``, deformed by ``armature_ob``.

    The vertices are in the armature's rest frame (``armature_from_skeleton`` builds it at the world origin with the
    skeleton's rest pose), so the object sits at the armature with an identity parent inverse. Every bone with
    weights gets a vertex group of its name; bones without are marked non-deforming, so that exporters and the
    Armature modifier agree on which bones skin the mesh.
    """
    bones = armature_ob.data.bones
    missing = sorted(set(skinned.bone_weights) - set(bones.keys()))
    if missing:
        raise ParameterError(f"armature '{armature_ob.name}' lacks the bones {missing} that body '{skinned.name}' "
                             "is skinned to.")
    mesh = _mesh(name, skinned.vertices_m, skinned.triangles)
    mesh.shade_smooth()
    ob = bpy.data.objects.new(name, mesh)
    (collection or bpy.context.scene.collection).objects.link(ob)
    ob.parent = armature_ob
    ob.matrix_parent_inverse = Matrix.Identity(4)
    for bone in bones:
        bone.use_deform = bone.name in skinned.bone_weights
    for bone_name, (idx, val) in skinned.bone_weights.items():
        group = ob.vertex_groups.new(name=bone_name)
        # One call per distinct weight (most skin is fully on one bone): VertexGroup.add has no foreach_set.
        order = np.argsort(val, kind="stable")
        values, starts = np.unique(val[order], return_index=True)
        for value, chunk in zip(values, np.split(idx[order], starts[1:])):
            group.add(chunk.tolist(), float(value), "REPLACE")
    mod = ob.modifiers.new("Armature", "ARMATURE")
    mod.object = armature_ob
    mod.use_vertex_groups = True
    return ob
