import numpy as np
import pytest

from sportreg.core.body.model import mannequin
from sportreg.core.camera.pinhole import PinholeCamera, look_at_camera
from sportreg.core.imaging.raster import rasterize_labels, rasterize_mask, rasterize_part_samples
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.body.skeleton import forward_kinematics

# Identity camera: world (x, y, z) at depth z maps to (col, row) = (10 x / z + 5, 10 y / z + 5) on 10x10 px.
CAM = PinholeCamera(10.0, 10.0, 5.0, 5.0, np.eye(3), [0, 0, 0], 10, 10)


def world_from_pixels(colrow, depth=1.0):
    colrow = np.asarray(colrow, dtype=float)
    return np.column_stack([(colrow[:, 0] - 5) / 10 * depth, (colrow[:, 1] - 5) / 10 * depth,
                            np.full(len(colrow), depth)])


def test_pixel_centre_coverage_by_hand():
    # A right triangle with corners at pixel coordinates (1,1), (1,7), (7,1): counter-clockwise seen by the
    # camera, which looks along +Z with rows going down.
    v = world_from_pixels([(1, 1), (1, 7), (7, 1)])
    mask = rasterize_mask(v, [[0, 1, 2]], CAM)
    expected = np.zeros((10, 10), bool)
    for row in range(10):
        for col in range(10):
            x, y = col + 0.5, row + 0.5
            expected[row, col] = x >= 1 and y >= 1 and (x - 1) + (y - 1) <= 6
    np.testing.assert_array_equal(mask, expected)
    assert mask.sum() == 21  # 6 + 5 + 4 + 3 + 2 + 1 centres


def _brute_force_coverage(corners_colrow, width, height):
    """Pixel centres inside each front-facing (negative image area) triangle, by its three edge functions."""
    cols, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    mask = np.zeros((height, width), bool)
    for (x0, y0), (x1, y1), (x2, y2) in corners_colrow:
        area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if not area < 0:
            continue
        e = [(xb - xa) * (rows - ya) - (yb - ya) * (cols - xa) for (xa, ya), (xb, yb) in
             (((x0, y0), (x1, y1)), ((x1, y1), (x2, y2)), ((x2, y2), (x0, y0)))]
        mask |= (e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0)
    return mask


def test_random_triangles_match_a_brute_force_oracle():
    # Random triangles partly off the image, some with two corners on one row (flat tops and bottoms, where the
    # corner sort's tie order matters), some slivers: coverage equals the per-pixel edge-function test.
    rng = np.random.default_rng(11)
    cam = PinholeCamera(10.0, 10.0, 0.0, 0.0, np.eye(3), [0, 0, 0], 23, 17)
    for trial in range(60):
        n = 12
        colrow = rng.uniform(-4, 27, size=(n, 3, 2))
        if trial % 3 == 0:  # two corners on one row
            colrow[:, 1, 1] = colrow[:, rng.integers(0, 3), 1] if trial % 2 else colrow[:, 0, 1]
        if trial % 5 == 0:  # slivers
            colrow[:, 2] = colrow[:, 0] + rng.uniform(-0.3, 0.3, size=(n, 2)) * (colrow[:, 1] - colrow[:, 0])
        depth = rng.uniform(1, 3, size=(n, 3))
        verts = np.column_stack([(colrow[..., 0] / 10 * depth).ravel(), (colrow[..., 1] / 10 * depth).ravel(),
                                 depth.ravel()])
        tris = np.arange(3 * n).reshape(n, 3)
        projected = 10 * verts[:, :2] / verts[:, 2:]  # the rasteriser's own rounding of the corners
        expected = _brute_force_coverage(projected.reshape(n, 3, 2), 23, 17)
        np.testing.assert_array_equal(rasterize_mask(verts, tris, cam), expected)
        labels, _ = rasterize_labels(verts, tris, np.arange(n), cam)
        np.testing.assert_array_equal(labels >= 0, expected)


def test_back_faces_are_culled():
    v = world_from_pixels([(1, 1), (1, 7), (7, 1)])
    assert rasterize_mask(v, [[0, 2, 1]], CAM).sum() == 0


def test_behind_camera_is_dropped():
    v = world_from_pixels([(1, 1), (1, 7), (7, 1)])
    v[:, 2] *= -1
    assert rasterize_mask(v, [[0, 1, 2]], CAM).sum() == 0


def test_nearest_face_wins_the_label_and_depth_is_perspective_correct():
    near = world_from_pixels([(0, 0), (0, 10), (10, 0)], depth=1.0)
    far = world_from_pixels([(0, 0), (0, 10), (10, 0)], depth=2.0)
    v = np.vstack([far, near])
    for tris, labels in (([[0, 1, 2], [3, 4, 5]], [7, 3]), ([[3, 4, 5], [0, 1, 2]], [3, 7])):
        lab, depth = rasterize_labels(v, tris, labels, CAM)
        assert set(np.unique(lab)) == {-1, 3}
        np.testing.assert_allclose(depth[lab == 3], 1.0)
    # A slanted triangle: depth at a pixel centre is the depth of the 3D point seen there.
    slant = np.array([[-0.5, -0.5, 1.0], [-1.0, 1.0, 2.0], [1.0, -1.0, 2.0]])
    lab, depth = rasterize_labels(slant, [[0, 1, 2]], [0], CAM)
    rows, cols = np.nonzero(lab == 0)
    n = np.cross(slant[1] - slant[0], slant[2] - slant[0])
    ray = np.column_stack([(cols + 0.5 - 5) / 10, (rows + 0.5 - 5) / 10, np.ones(len(rows))])
    t = (slant[0] @ n) / (ray @ n)
    np.testing.assert_allclose(depth[rows, cols], t, rtol=1e-9)


def test_part_samples_equal_full_renders():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    fk = forward_kinematics(sk, procedural_swing(sk, 30))
    cam = look_at_camera([1.0, -4.5, 1.3], [0, 0, 0.9], fov_x_deg=45, width_px=160, height_px=120)
    part = body.part_index("LeftForeArm")
    joint = body.part_joint_indices[part]
    frames = np.arange(0, 30, 3)
    others = body.triangle_part != part
    local, tris = body.part_vertices(part)
    base = rasterize_mask(body.posed_vertices(fk, 0), body.triangles[others], cam)
    # The part at the poses of several frames, composed with the frame-0 body minus that part.
    got = rasterize_part_samples(base, local, tris, fk.rotation_matrices[frames, joint],
                                 fk.joint_xyz_m[frames, joint], cam)
    for k, f in enumerate(frames):
        v = body.posed_vertices(fk, 0).copy()
        v[body.vertex_part == part] = body.posed_vertices(fk, f)[body.vertex_part == part]
        np.testing.assert_array_equal(got[k], rasterize_mask(v, body.triangles, cam))
    window = (20, 90, 30, 140)
    win = rasterize_part_samples(base, local, tris, fk.rotation_matrices[frames, joint],
                                 fk.joint_xyz_m[frames, joint], cam, window=window)
    np.testing.assert_array_equal(win, got[:, 20:90, 30:140])
    assert got.any(axis=(1, 2)).all()


def test_mannequin_silhouette_is_plausible():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    fk = forward_kinematics(sk, sk.rest_posture(1))
    cam = look_at_camera([0, -5.0, 0.9], [0, 0, 0.9], fov_x_deg=40, width_px=320, height_px=240)
    mask = rasterize_mask(body.posed_vertices(fk, 0), body.triangles, cam)
    rows, cols = np.nonzero(mask)
    # 1.75 m tall at 5 m with fx = 160 / tan(20 deg): about 1.75 * 440 / 5 = 154 px high.
    f_px = 160 / np.tan(np.radians(20))
    assert rows.ptp() == pytest.approx(1.75 * f_px / 5.0, rel=0.08)
    # T-pose arm span ~1.8 m, symmetric about the centre column.
    assert cols.ptp() == pytest.approx(1.8 * f_px / 5.0, rel=0.1)
    assert abs(cols.mean() - 160) < 2
