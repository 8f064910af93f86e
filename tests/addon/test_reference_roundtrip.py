import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import GOLF_BVH  # noqa: E402
from sportreg.core.body.skeleton import forward_kinematics  # noqa: E402
from sportreg.sportreg_addon.adapter import (armature_from_skeleton, export_reference, joint_heads_world,  # noqa
                                             load_reference, write_postures)

TOL_M = 1e-3


@pytest.fixture
def golf(clean_scene):
    return load_reference(GOLF_BVH)


def frames_of(ref):
    return np.arange(ref.postures.start_frame, ref.postures.start_frame + ref.postures.n_frames)


def test_golf_is_read_in_metres_at_30_fps(golf):
    assert golf.skeleton.n_joints == 31
    assert golf.postures.n_frames == 112
    assert golf.postures.fps == pytest.approx(30.0)
    assert golf.scale_m_per_unit == pytest.approx(0.0254 / 0.45)
    rest = forward_kinematics(golf.skeleton, golf.skeleton.rest_posture(1))
    height = np.ptp(np.concatenate([rest.joint_xyz_m[0], rest.tail_xyz_m[0]])[:, 2])
    assert 1.4 < height < 1.9, height  # heads and bone tails: the skull top is above the last tail
    fk = forward_kinematics(golf.skeleton, golf.postures)
    # The data README: left-hand height at address reads 0.875 m.
    assert fk.joint_xyz_m[0, golf.skeleton.index("LeftHand"), 2] == pytest.approx(0.875, abs=0.01)


def test_core_fk_reproduces_blender_heads(golf):
    fk = forward_kinematics(golf.skeleton, golf.postures)
    heads = joint_heads_world(golf.armature, frames_of(golf), golf.skeleton.joint_names)
    assert np.abs(fk.joint_xyz_m - heads).max() < TOL_M


def test_keyframes_on_new_armature_reproduce_source(golf):
    target = armature_from_skeleton(golf.skeleton, name="copy")
    write_postures(target, golf.skeleton, golf.postures)
    src = joint_heads_world(golf.armature, frames_of(golf), golf.skeleton.joint_names)
    dst = joint_heads_world(target, frames_of(golf), golf.skeleton.joint_names)
    err = np.linalg.norm(src - dst, axis=-1)
    assert err.shape == (112, 31)
    assert err.max() < TOL_M, err.max()
    assert target.animation_data.action.slots[0] == target.animation_data.action_slot


@pytest.mark.parametrize("suffix", [".fbx", ".glb"])
def test_export_and_reimport_keeps_joint_heads(golf, tmp_path, suffix):
    target = armature_from_skeleton(golf.skeleton, name="copy")
    write_postures(target, golf.skeleton, golf.postures)
    frames = frames_of(golf)
    expected = joint_heads_world(target, frames, golf.skeleton.joint_names)
    path = export_reference(target, tmp_path / f"golf{suffix}", frames[0], frames[-1])
    fps = bpy.context.scene.render.fps
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = fps  # glTF stores seconds
    again = load_reference(path)
    assert again.postures.n_frames == 112
    got = joint_heads_world(again.armature, frames, golf.skeleton.joint_names)
    err = np.linalg.norm(got - expected, axis=-1)
    assert err.max() < TOL_M, (suffix, err.max())
    fk = forward_kinematics(again.skeleton, again.postures)
    names = list(again.skeleton.joint_names)
    order = [names.index(n) for n in golf.skeleton.joint_names]
    assert np.abs(fk.joint_xyz_m[:, order] - expected).max() < TOL_M


def test_writing_onto_an_armature_with_another_rest_pose_is_refused(golf):
    from mathutils import Matrix

    from sportreg.core.errors import ParameterError
    target = armature_from_skeleton(golf.skeleton, name="moved")
    target.matrix_world = Matrix.Translation((1.0, 0.0, 0.0))
    bpy.context.view_layer.update()
    with pytest.raises(ParameterError, match="armature 'moved' does not have the rest pose"):
        write_postures(target, golf.skeleton, golf.postures)
