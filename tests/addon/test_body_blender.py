import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import GOLF_BVH  # noqa: E402
from sportreg.core.body.model import mannequin  # noqa: E402
from sportreg.core.body.skeleton import forward_kinematics  # noqa: E402
from sportreg.core.body.skinned import rigid_skinned_body  # noqa: E402
from sportreg.sportreg_addon.adapter import (armature_from_skeleton, body_objects, load_reference,  # noqa: E402
                                             skinned_body_object, write_postures)


def test_body_parts_follow_the_armature_like_core(clean_scene):
    ref = load_reference(GOLF_BVH)
    body = mannequin(ref.skeleton)
    arm = armature_from_skeleton(ref.skeleton, name="performer")
    objects = body_objects(body, ref.skeleton, arm)
    write_postures(arm, ref.skeleton, ref.postures)
    fk = forward_kinematics(ref.skeleton, ref.postures)
    for frame in (0, 40, 65, 111):
        clean_scene.frame_set(ref.postures.start_frame + frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        expected = body.posed_vertices(fk, frame)
        for part, ob in enumerate(objects):
            ev = ob.evaluated_get(depsgraph)
            local = np.empty(len(ev.data.vertices) * 3)
            ev.data.vertices.foreach_get("co", local)
            mw = np.array(ev.matrix_world)
            world = local.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
            np.testing.assert_allclose(world, expected[body.vertex_part == part], atol=1e-4)
    assert len(objects) == body.n_parts
    assert sum(len(ob.data.polygons) for ob in objects) == body.n_triangles


def test_mannequin_as_one_skinned_mesh_deforms_like_its_parts(clean_scene):
    """The fallback body of result.blend: the mannequin joined into one mesh, one vertex group per bone."""
    ref = load_reference(GOLF_BVH)
    body = mannequin(ref.skeleton)
    arm = armature_from_skeleton(ref.skeleton, name="reference_armature")
    ob = skinned_body_object(rigid_skinned_body(body, ref.skeleton), arm, "reference_body")
    write_postures(arm, ref.skeleton, ref.postures)
    assert ob.parent == arm and [(m.type, m.object) for m in ob.modifiers] == [("ARMATURE", arm)]
    assert len(ob.data.vertices) == len(body.vertices_local_m) and len(ob.data.polygons) == body.n_triangles
    parts = {ref.skeleton.joint_names[j] for j in body.part_joint_indices}
    assert {g.name for g in ob.vertex_groups} == parts == {b.name for b in arm.data.bones if b.use_deform}
    fk = forward_kinematics(ref.skeleton, ref.postures)
    for frame in (0, 65):
        clean_scene.frame_set(ref.postures.start_frame + frame)
        ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
        co = np.empty(len(ev.data.vertices) * 3)
        ev.data.vertices.foreach_get("co", co)
        np.testing.assert_allclose(co.reshape(-1, 3), body.posed_vertices(fk, frame), atol=1e-4)
