import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import GOLF_BVH  # noqa: E402
from sportreg.core.body.model import mannequin  # noqa: E402
from sportreg.core.body.skeleton import forward_kinematics  # noqa: E402
from sportreg.sportreg_addon.adapter import (armature_from_skeleton, body_objects, load_reference,  # noqa: E402
                                             write_postures)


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
