"""The MPFB2 body: mesh reading, winding, part assignment, fit to a CMU rest pose, decimation, errors.

Uses the real MPFB2 data (../shared/data/mpfb2) and the procedural CMU-named skeleton (no bpy).
"""

import numpy as np
import pytest

from conftest import MPFB2_DIR
from sportreg.core.body.decimation import cluster_body, decimate_body
from sportreg.core.camera.pinhole import look_at_camera
from sportreg.core.errors import InputFileError, ParameterError, SkeletonMismatchError
from sportreg.core.body.mpfb2 import (GROUPS_FILE, MESH_FILE, RIG_FILE, WEIGHTS_FILE, Mpfb2Params,
                                      load_mpfb2_mesh, mpfb2_body, parse_obj)
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton
from sportreg.core.body.skeleton import forward_kinematics, skeleton_from_rest_points

BODY_VERTICES = 13380  # basemesh_vertex_groups.json: HelperGeometry and JointCubes start here


@pytest.fixture(scope="module")
def mesh():
    return load_mpfb2_mesh(MPFB2_DIR)


@pytest.fixture(scope="module")
def skeleton():
    return cmu_like_skeleton()


@pytest.fixture(scope="module")
def body(skeleton):
    return mpfb2_body(skeleton, MPFB2_DIR)


@pytest.fixture(scope="module")
def solver(body):
    return decimate_body(body, target_triangles=3500)


def rest_world(body, skeleton):
    return body.posed_vertices(forward_kinematics(skeleton, skeleton.rest_posture(1)), 0)


def segment_distance_m(points, a, b):
    d = b - a
    s = np.clip((points - a) @ d / max(d @ d, 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * d), axis=1)


def winding_number(points, tri_xyz):
    """Generalised winding number of a triangle soup at each point (van Oosterom-Strackee solid angles)."""
    a, b, c = (tri_xyz[None, :, k] - points[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
    num = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("ijk,ijk->ij", a, b) * lc + np.einsum("ijk,ijk->ij", a, c) * lb
           + np.einsum("ijk,ijk->ij", b, c) * la)
    return 2 * np.arctan2(num, den).sum(axis=1) / (4 * np.pi)


def test_obj_quads_split_into_two_triangles_with_their_winding():
    text = ("# a unit square, counter-clockwise seen from +Z\n"
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/3 4/4\n")
    verts, tris = parse_obj(text)
    np.testing.assert_array_equal(tris, [[0, 1, 2], [0, 2, 3]])
    p = verts[tris]
    normals = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    np.testing.assert_allclose(normals, [[0, 0, 1], [0, 0, 1]])
    with pytest.raises(InputFileError, match="does not exist"):
        parse_obj("v 0 0 0\nf 1 2 3\n")


def test_helper_geometry_is_dropped(mesh):
    assert mesh.source_vertex_index.max() < BODY_VERTICES
    assert len(mesh.vertices_m) == BODY_VERTICES  # every body vertex is used by some face
    # Every quad of base.obj made of body vertices only, split in two.
    quads = [line.split()[1:] for line in (MPFB2_DIR / MESH_FILE).read_text().splitlines() if line.startswith("f ")]
    body_quads = sum(all(int(tok.split("/")[0]) <= BODY_VERTICES for tok in q) for q in quads)
    assert len(mesh.triangles) == 2 * body_quads < 2 * len(quads)


def test_mesh_frame_is_z_up_metres_facing_minus_y(mesh):
    height = np.ptp(mesh.vertices_m[:, 2])
    assert 1.6 < height < 1.75, height
    toe, ankle = mesh.point("tail LeftToeBase"), mesh.point("head LeftFoot")
    assert toe[1] < ankle[1] - 0.1  # toes point to -Y
    assert mesh.point("head LeftArm")[0] > 0.1 > -0.1 > mesh.point("head RightArm")[0]  # left at +X
    assert mesh.point("tail Head")[2] > mesh.point("head Hips")[2] > mesh.point("head LeftFoot")[2]


def test_winding_is_outward(mesh):
    p = mesh.vertices_m[mesh.triangles]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    signed_volume_m3 = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6
    assert 0.04 < signed_volume_m3 < 0.09, signed_volume_m3  # a 1.67 m body holds 40-90 litres
    # Normals point away from the triangle's own bone (area-weighted: the face and fingers are fine-meshed).
    centre = p.mean(axis=1)
    h, t = mesh.heads_m[mesh.triangle_bone], mesh.tails_m[mesh.triangle_bone]
    s = np.clip(np.einsum("ij,ij->i", centre - h, t - h) / np.einsum("ij,ij->i", t - h, t - h), 0, 1)
    outward = np.einsum("ij,ij->i", centre - (h + s[:, None] * (t - h)), normal) > 0
    area = np.linalg.norm(normal, axis=1)
    assert (area * outward).sum() / area.sum() > 0.95
    # Independent check: 2 mm in front of a triangle is outside the body, 2 mm behind is inside.
    pick = np.random.default_rng(0).choice(len(p), 120, replace=False)
    unit = normal[pick] / area[pick, None]
    front = winding_number(centre[pick] + 0.002 * unit, p)
    back = winding_number(centre[pick] - 0.002 * unit, p)
    assert np.mean((front < 0.5) & (back > 0.5)) > 0.95
    assert np.mean((winding_number(centre[pick] - 0.002 * unit, p[:, ::-1]) < -0.5)) > 0.95  # reversed: inside out


def test_every_triangle_belongs_to_an_existing_bone(mesh, body, skeleton):
    assert mesh.triangle_bone.min() >= 0 and mesh.triangle_bone.max() < len(mesh.bone_names)
    assert len(np.unique(mesh.triangle_bone)) == 31
    assert set(body.part_names) <= set(skeleton.joint_names)
    assert [skeleton.joint_names[j] for j in body.part_joint_indices] == list(body.part_names)
    assert "LeftHandIndex1" in body.part_names  # the rig's LeftHandFinger1, under the skeleton's name
    # Each mesh triangle is used at least once; overlapping rims add at most a few per cent.
    assert len(mesh.triangles) < body.n_triangles < 1.15 * len(mesh.triangles)


def test_rest_body_is_as_tall_as_the_skeleton(body, skeleton):
    v = rest_world(body, skeleton)
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    joints = np.concatenate([rest.joint_xyz_m[0], rest.tail_xyz_m[0]])
    assert abs(np.ptp(v[:, 2]) - np.ptp(joints[:, 2])) < 0.05
    assert abs(v[:, 2].max() - rest.tail_xyz_m[0, skeleton.index("Head"), 2]) < 0.02  # skull top on the Head tail
    assert joints.min(axis=0)[2] - 0.05 < v[:, 2].min() < joints.min(axis=0)[2]  # soles just below the toes


@pytest.mark.parametrize("part, max_m", [("LeftForeArm", 0.08), ("RightForeArm", 0.08), ("LeftArm", 0.14),
                                         ("RightArm", 0.14), ("LeftUpLeg", 0.14), ("RightLeg", 0.10),
                                         ("LeftFoot", 0.10)])
def test_limb_parts_lie_on_their_own_bones_at_rest(body, skeleton, part, max_m):
    v = rest_world(body, skeleton)
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))

    def dist(name):
        j = skeleton.index(name)
        return segment_distance_m(v[body.vertex_part == body.part_index(part)], rest.joint_xyz_m[0, j],
                                  rest.tail_xyz_m[0, j])

    assert dist(part).max() < max_m
    twin = part.replace("Left", "Right") if part.startswith("Left") else part.replace("Right", "Left")
    assert np.median(dist(twin)) > max_m  # the same test on the other side's bone fails


def test_toes_point_forward_and_hands_palm_down_at_rest(body, skeleton):
    v = rest_world(body, skeleton)
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1)).joint_xyz_m[0]
    toes = v[body.vertex_part == body.part_index("LeftToeBase")]
    assert toes[:, 1].mean() < rest[skeleton.index("LeftFoot"), 1] - 0.08
    thumb = v[body.vertex_part == body.part_index("LThumb")].mean(axis=0)
    fingers = v[body.vertex_part == body.part_index("LeftHandIndex1")].mean(axis=0)
    assert thumb[1] < fingers[1] - 0.01  # thumb forward of the fingers: palm down in a T-pose
    assert fingers[0] > rest[skeleton.index("LeftHand"), 0] + 0.08  # fingers continue the arm


def test_build_is_deterministic(body, skeleton):
    again = mpfb2_body(skeleton, MPFB2_DIR)
    assert again.part_names == body.part_names
    for field in ("vertices_local_m", "vertex_part", "triangles", "triangle_part"):
        np.testing.assert_array_equal(getattr(again, field), getattr(body, field))


def test_solver_body_is_small_and_keeps_the_silhouette(body, solver, skeleton):
    assert solver.name == "mpfb2_solver" and body.name == "mpfb2"
    assert 2000 <= solver.n_triangles <= 5000
    assert solver.part_names == body.part_names
    assert set(np.unique(solver.triangle_part)) == set(range(body.n_parts))  # no part lost
    fk = forward_kinematics(skeleton, skeleton.rest_posture(1))
    center = fk.joint_xyz_m[0, 0]
    for eye in ((0.0, -5.0, 0.0), (5.0, 0.0, 0.0)):
        cam = look_at_camera(center + np.array(eye), center, fov_x_deg=30, width_px=160, height_px=120)
        a = rasterize_mask(body.posed_vertices(fk, 0), body.triangles, cam)
        b = rasterize_mask(solver.posed_vertices(fk, 0), solver.triangles, cam)
        assert (a & b).sum() / (a | b).sum() > 0.9
    again = decimate_body(body, target_triangles=3500)
    np.testing.assert_array_equal(again.vertices_local_m, solver.vertices_local_m)
    np.testing.assert_array_equal(again.triangles, solver.triangles)


def test_clustering_coarsens_with_the_cell_and_drops_degenerate_triangles(body):
    fine, coarse = cluster_body(body, 0.01), cluster_body(body, 0.04)
    assert body.n_triangles > fine.n_triangles > coarse.n_triangles > 0
    p = coarse.vertices_local_m[coarse.triangles]
    assert np.all(np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) > 0)
    keys = np.sort(coarse.triangles, axis=1)
    assert len(np.unique(keys, axis=0)) == len(keys)
    with pytest.raises(ParameterError, match="cell_m"):
        cluster_body(body, 0.0)
    with pytest.raises(ParameterError, match="exactly one"):
        decimate_body(body)


@pytest.mark.parametrize("missing", [MESH_FILE, GROUPS_FILE, RIG_FILE, WEIGHTS_FILE])
def test_missing_data_file_is_named(tmp_path, skeleton, missing):
    for name in (MESH_FILE, GROUPS_FILE, RIG_FILE, WEIGHTS_FILE):
        if name != missing:
            (tmp_path / name).symlink_to(MPFB2_DIR / name)
    with pytest.raises(InputFileError, match=missing.replace(".", r"\.")) as info:
        mpfb2_body(skeleton, tmp_path)
    assert info.value.path == str(tmp_path / missing)


def test_skeleton_without_cmu_joints_is_refused(skeleton):
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    names = [n.replace("LThumb", "LeftThumb").replace("Neck1", "UpperNeck") for n in skeleton.joint_names]
    other = skeleton_from_rest_points(names, skeleton.parent_indices, rest.joint_xyz_m[0], rest.tail_xyz_m[0])
    with pytest.raises(SkeletonMismatchError, match="LThumb, Neck1|Neck1, LThumb"):
        mpfb2_body(other, MPFB2_DIR)


def test_params_are_validated(skeleton):
    with pytest.raises(ParameterError, match="overlap_share"):
        Mpfb2Params(overlap_share=0.0)
    with pytest.raises(ParameterError, match="trim_bones"):
        mpfb2_body(skeleton, MPFB2_DIR, params=Mpfb2Params(trim_bones=("LeftWing",)))
    no_rims = mpfb2_body(skeleton, MPFB2_DIR, params=Mpfb2Params(overlap_share=1.0, trim_bones=()))
    assert no_rims.n_triangles == len(load_mpfb2_mesh(MPFB2_DIR).triangles)
