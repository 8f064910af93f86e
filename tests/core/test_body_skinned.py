"""The one skinned mesh per character (core/body/skinned.py): MPFB2 at full resolution where the skeleton binds,
the mannequin joined into one mesh otherwise; checked against the rigid-part bodies the solver uses (no bpy)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sportreg.core.body.asset import default_body_asset_path
from sportreg.core.body.model import mannequin
from sportreg.core.body.mpfb2 import mpfb2_body
from sportreg.core.body.skeleton import PostureSequence, Skeleton, forward_kinematics
from sportreg.core.body.skinned import mpfb2_skinned_body, rigid_skinned_body, skinned_body
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton


@pytest.fixture(scope="module")
def skeleton():
    return cmu_like_skeleton()


@pytest.fixture(scope="module")
def skinned(skeleton):
    return mpfb2_skinned_body(skeleton)


def _posture(skeleton, rng, turn_deg=40.0):
    rots = Rotation.from_rotvec(np.radians(turn_deg) * rng.normal(size=(skeleton.n_joints, 3)) / 1.7)
    quats = rots.as_quat(scalar_first=True)[None]
    return PostureSequence(np.array([[0.1, -0.2, 1.0]]), quats, fps=30.0)


def test_mpfb2_full_mesh_on_cmu_joints_with_weights_summing_to_one(skeleton, skinned):
    assert skinned.name == "mpfb2" and skinned.vertices_m.shape == (13380, 3) and len(skinned.triangles) == 26756
    assert set(skinned.bone_weights) == set(skeleton.joint_names)  # every CMU joint carries some skin
    w = skinned.weight_matrix(skeleton.joint_names)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-9)
    for idx, val in skinned.bone_weights.values():
        assert idx.dtype == np.int32 and np.all(val > 0) and np.all(np.diff(idx) > 0)
    # The rest vertices are where the solver's (rigid-part) MPFB2 body has them, at the same rest pose.
    parts = mpfb2_body(skeleton, default_body_asset_path())
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    part_rest = parts.posed_vertices(rest, 0)
    lo = np.lexsort(skinned.vertices_m.T)
    hi = np.unique(np.round(part_rest, 9), axis=0)
    np.testing.assert_allclose(np.unique(np.round(skinned.vertices_m[lo], 9), axis=0), hi, atol=1e-9)


def test_mpfb2_hand_vertices_move_with_the_hand(skeleton, skinned):
    # Only the elbow turns: everything skinned to the hand and its fingers alone moves rigidly with LeftHand.
    posture = skeleton.rest_posture(1)
    quats = posture.local_rotations_wxyz.copy()
    quats[0, skeleton.index("LeftForeArm")] = Rotation.from_euler("xz", [50, 30], degrees=True).as_quat(
        scalar_first=True)
    fk = forward_kinematics(skeleton, PostureSequence(posture.root_translation_m, quats, fps=30.0))
    posed = skinned.posed_vertices(skeleton, fk)
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    hand = skeleton.index("LeftHand")
    w = skinned.weight_matrix(skeleton.joint_names)
    hand_bones = [skeleton.index(n) for n in ("LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb")]
    rigid = np.nonzero(w[:, hand_bones].sum(axis=1) > 1 - 1e-9)[0]
    assert len(rigid) > 200
    local = (skinned.vertices_m[rigid] - rest.joint_xyz_m[0, hand]) @ rest.rotation_matrices[0, hand]
    np.testing.assert_allclose(posed[rigid], local @ fk.rotation_matrices[0, hand].T + fk.joint_xyz_m[0, hand],
                               atol=1e-9)
    assert np.linalg.norm(posed[rigid] - skinned.vertices_m[rigid], axis=1).min() > 0.05  # and they did move
    untouched = np.nonzero(w[:, [skeleton.index(n) for n in ("RightHand", "Head")]].sum(axis=1) > 0)[0]
    np.testing.assert_allclose(posed[untouched], skinned.vertices_m[untouched], atol=1e-9)


def test_mannequin_joined_deforms_like_its_rigid_parts(skeleton):
    body = mannequin(skeleton)
    joined = rigid_skinned_body(body, skeleton)
    assert joined.name == body.name and len(joined.vertices_m) == len(body.vertices_local_m)
    np.testing.assert_array_equal(joined.triangles, body.triangles)
    assert set(joined.bone_weights) == {skeleton.joint_names[j] for j in body.part_joint_indices}
    fk = forward_kinematics(skeleton, _posture(skeleton, np.random.default_rng(5)))
    np.testing.assert_allclose(joined.posed_vertices(skeleton, fk), body.posed_vertices(fk, 0), atol=1e-9)


def test_a_skeleton_the_mpfb2_body_cannot_bind_gets_the_mannequin(skeleton):
    names = tuple("LeftThumb" if n == "LThumb" else n for n in skeleton.joint_names)
    renamed = Skeleton(names, skeleton.parent_indices, skeleton.rest_offsets_m, skeleton.rest_rotations_wxyz,
                       skeleton.rest_tail_offsets_m)
    body = skinned_body(renamed)
    assert body.name == "mannequin" and set(body.bone_weights) <= set(names)
    np.testing.assert_allclose(body.weight_matrix(names).sum(axis=1), 1.0)
    assert skinned_body(skeleton).name == "mpfb2"
