"""The MPFB2 body bound to the real CMU golf skeleton (read by Blender's BVH importer), posed by the swing."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import GOLF_BVH, MPFB2_DIR  # noqa: E402
from sportreg.core.body.decimation import decimate_body  # noqa: E402
from sportreg.core.camera.pinhole import look_at_camera  # noqa: E402
from sportreg.core.body.mpfb2 import fit_to_skeleton, mpfb2_body  # noqa: E402
from sportreg.core.imaging.raster import rasterize_mask  # noqa: E402
from sportreg.core.body.skeleton import forward_kinematics  # noqa: E402
from sportreg.sportreg_addon.adapter import load_reference  # noqa: E402

FRAMES = (0, 39, 64, 84)  # address, takeaway, top of the backswing, impact (0-based)


@pytest.fixture(scope="module")
def golf():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = load_reference(GOLF_BVH)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return ref


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def views(center_m):
    return [look_at_camera(center_m + np.array(d), center_m, fov_x_deg=30, width_px=160, height_px=120)
            for d in ((0.0, -5.0, 0.0), (5.0, 0.0, 0.0))]


def test_golf_skeleton_binds_with_its_own_joint_names(golf):
    body = mpfb2_body(golf.skeleton, MPFB2_DIR)
    assert set(body.part_names) == set(golf.skeleton.joint_names)  # LeftHandIndex1 for the rig's LeftHandFinger1
    rest = forward_kinematics(golf.skeleton, golf.skeleton.rest_posture(1))
    v = body.posed_vertices(rest, 0)
    joints = np.concatenate([rest.joint_xyz_m[0], rest.tail_xyz_m[0]])
    assert abs(np.ptp(v[:, 2]) - np.ptp(joints[:, 2])) < 0.06  # soles lie below CMU's lowest (toe) joints
    assert abs(v[:, 2].max() - rest.tail_xyz_m[0, golf.skeleton.index("Head"), 2]) < 0.02
    for part, max_m in (("LeftForeArm", 0.08), ("RightArm", 0.12), ("LeftLeg", 0.10), ("RightUpLeg", 0.13)):
        j = golf.skeleton.index(part)
        a, b = rest.joint_xyz_m[0, j], rest.tail_xyz_m[0, j]
        p = v[body.vertex_part == body.part_index(part)]
        s = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        assert np.linalg.norm(p - (a + s[:, None] * (b - a)), axis=1).max() < max_m, part


def test_rigid_parts_follow_the_skinned_mesh_through_the_swing(golf):
    """Silhouettes of the rigid-part body against the same mesh skinned smoothly with MPFB's weights."""
    skeleton = golf.skeleton
    body = mpfb2_body(skeleton, MPFB2_DIR)
    mesh, mapping, verts_rest = fit_to_skeleton(skeleton, MPFB2_DIR)
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    fk = forward_kinematics(skeleton, golf.postures.select(list(FRAMES)))
    joints = np.array([mapping[b] for b in mesh.bone_names])
    local = np.einsum("jba,vjb->vja", rest.rotation_matrices[0, joints],
                      verts_rest[:, None] - rest.joint_xyz_m[0, joints])  # (V, B, 3) in each bone's rest frame
    scores = []
    for k in range(len(FRAMES)):
        world = np.einsum("jab,vjb->vja", fk.rotation_matrices[k, joints], local) + fk.joint_xyz_m[k, joints]
        skinned = np.einsum("vj,vja->va", mesh.weights, world)
        rigid = body.posed_vertices(fk, k)
        for cam in views(fk.joint_xyz_m[k, 0]):
            scores.append(iou(rasterize_mask(rigid, body.triangles, cam), rasterize_mask(skinned, mesh.triangles, cam)))
    assert np.min(scores) > 0.88, scores
    assert np.median(scores) > 0.92, scores


def test_solver_body_keeps_the_golf_silhouettes(golf):
    full = mpfb2_body(golf.skeleton, MPFB2_DIR)
    solver = decimate_body(full, target_triangles=3500)
    assert 3000 <= solver.n_triangles <= 4000
    fk = forward_kinematics(golf.skeleton, golf.postures.select(list(FRAMES)))
    scores = [iou(rasterize_mask(full.posed_vertices(fk, k), full.triangles, cam),
                  rasterize_mask(solver.posed_vertices(fk, k), solver.triangles, cam))
              for k in range(len(FRAMES)) for cam in views(fk.joint_xyz_m[k, 0])]
    assert np.median(scores) > 0.93, scores
