import numpy as np
import pytest
from scipy.spatial.distance import cdist

from sportreg.core.body.model import mannequin
from sportreg.core.camera.pinhole import look_at_camera
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.body.rotations import rotvec_to_quat, quat_to_matrix
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.imaging.silhouette import (PartSampleScorer, SilhouetteDistanceParams, region_edges,
                                      silhouette_distance, similarity)
from sportreg.core.body.skeleton import forward_kinematics

P = SilhouetteDistanceParams()
EXACT = SilhouetteDistanceParams(exact_distances=True)


def square(shape, top, left, size):
    m = np.zeros(shape, bool)
    m[top:top + size, left:left + size] = True
    return m


def brute_force_distance(s, obs, params=P):
    """The module docstring's definition, with all-pairs distances instead of distance transforms."""
    scale = np.sqrt(obs.sum()) if obs.any() else np.hypot(*obs.shape)
    tau = params.truncation_rel * scale
    e, eo = np.argwhere(region_edges(s)), np.argwhere(region_edges(obs))
    union = (s | obs).sum()
    iou = (s & obs).sum() / union if union else 1.0
    if len(e) == 0 and len(eo) == 0:
        edge = 0.0
    else:
        if len(e) and len(eo):
            d = np.minimum(cdist(e, eo), tau)
            fwd, bwd = d.min(axis=1).mean(), d.min(axis=0).mean()
        else:
            fwd = bwd = tau
        edge = (fwd + bwd) / (2 * scale)
    return params.overlap_weight * (1 - iou) + params.edge_weight * edge


def test_region_edges_of_a_square_and_at_the_border():
    m = square((10, 10), 2, 3, 4)
    e = region_edges(m)
    assert e.sum() == 12 and not e[3:5, 4:6].any()
    full = np.ones((4, 5), bool)
    assert region_edges(full).sum() == 14  # the image border bounds the region


def test_identical_masks_have_zero_distance():
    m = square((60, 80), 10, 20, 25)
    assert silhouette_distance(m, m) == 0.0
    assert similarity(m, m) == 1.0


def test_shift_by_k_pixels():
    obs = square((80, 100), 20, 20, 30)
    previous = 0.0
    for k in (1, 2, 4, 8):
        s = square((80, 100), 20, 20 + k, 30)
        d = silhouette_distance(s, obs)
        assert silhouette_distance(s, obs, EXACT) == pytest.approx(brute_force_distance(s, obs), abs=1e-9)
        assert d == pytest.approx(brute_force_distance(s, obs), rel=0.02)
        # The overlap term alone is 1 - (a - k) / (a + k) for a side of a = 30 px.
        no_edges = silhouette_distance(s, obs, SilhouetteDistanceParams(edge_weight=0.0))
        assert no_edges == pytest.approx(1 - (30 - k) / (30 + k))
        assert d > previous
        previous = d


def test_disjoint_masks_saturate():
    obs = square((100, 200), 10, 10, 20)
    s = square((100, 200), 60, 150, 20)
    assert silhouette_distance(s, obs) == pytest.approx(1.0 + P.truncation_rel)


def test_empty_masks_are_defined():
    empty = np.zeros((30, 40), bool)
    m = square((30, 40), 5, 5, 10)
    assert silhouette_distance(empty, empty) == 0.0
    assert silhouette_distance(empty, m) == pytest.approx(1.0 + P.truncation_rel)
    assert silhouette_distance(m, empty) == pytest.approx(1.0 + P.truncation_rel)
    assert np.isfinite(similarity(empty, m))


def test_comparable_across_image_sizes():
    obs = square((60, 80), 10, 20, 30)
    s = square((60, 80), 13, 24, 28)
    d1 = silhouette_distance(s, obs)
    d2 = silhouette_distance(np.kron(s, np.ones((2, 2), bool)), np.kron(obs, np.ones((2, 2), bool)))
    assert d2 == pytest.approx(d1, rel=0.1)


def test_random_blobs_match_the_brute_force_definition():
    rng = np.random.default_rng(3)
    for _ in range(10):
        a = rng.random((30, 40)) < 0.5
        b = rng.random((30, 40)) < 0.4
        assert silhouette_distance(a, b, EXACT) == pytest.approx(brute_force_distance(a, b, EXACT), abs=1e-9)
        assert silhouette_distance(a, b) == pytest.approx(brute_force_distance(a, b), rel=0.02)


def scene(width, height, eye):
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    fk = forward_kinematics(sk, procedural_swing(sk, 40))
    cam = look_at_camera(eye, [0, 0, 0.9], fov_x_deg=45, width_px=width, height_px=height)
    return body, fk, cam


@pytest.mark.parametrize("part_name,eye,size", [("LeftForeArm", [1.0, -4.5, 1.3], (160, 120)),
                                                ("RightUpLeg", [-2.0, -3.0, 1.0], (320, 240)),
                                                ("Head", [0.0, -2.6, 1.0], (160, 120))])  # head crosses the top border
def test_part_sample_scores_equal_full_image_distances(part_name, eye, size):
    body, fk, cam = scene(*size, eye)
    observed = rasterize_mask(body.posed_vertices(fk, 25), body.triangles, cam)
    part = body.part_index(part_name)
    joint = body.part_joint_indices[part]
    others = body.triangle_part != part
    base_v = body.posed_vertices(fk, 5)
    base = rasterize_mask(base_v, body.triangles[others], cam)
    local, tris = body.part_vertices(part)
    rng = np.random.default_rng(11)
    n = 12
    rot = fk.rotation_matrices[5, joint] @ quat_to_matrix(rotvec_to_quat(rng.normal(scale=0.6, size=(n, 3))))
    trans = fk.joint_xyz_m[5, joint] + rng.normal(scale=0.05, size=(n, 3))
    got = PartSampleScorer(observed, base, cam).distances(local, tris, rot, trans)
    got_exact = PartSampleScorer(observed, base, cam, EXACT).distances(local, tris, rot, trans)
    for k in range(n):
        v = base_v.copy()
        v[body.vertex_part == part] = local @ rot[k].T + trans[k]
        full = rasterize_mask(v, body.triangles, cam)
        assert got[k] == pytest.approx(silhouette_distance(full, observed), abs=1e-9), k
        assert got_exact[k] == pytest.approx(silhouette_distance(full, observed, EXACT), abs=1e-9), k
    assert np.ptp(got) > 0.01  # the samples really differ


def test_part_sample_scores_with_an_empty_observation_and_off_image_part():
    body, fk, cam = scene(160, 120, [0.0, -4.0, 1.0])
    part = body.part_index("LeftHandIndex1")
    local, tris = body.part_vertices(part)
    empty = np.zeros((120, 160), bool)
    base = rasterize_mask(body.posed_vertices(fk, 0), body.triangles[body.triangle_part != part], cam)
    scorer = PartSampleScorer(empty, base, cam)
    far = np.tile([[100.0, 0.0, 0.0]], (3, 1))  # projects outside the image
    d = scorer.distances(local, tris, np.tile(np.eye(3), (3, 1, 1)), far)
    assert d == pytest.approx([silhouette_distance(base, empty)] * 3)


def test_region_edges_equal_a_per_pixel_neighbour_check():
    rng = np.random.default_rng(5)
    for shape in [(1, 1), (1, 6), (6, 1), (2, 3), (9, 13)]:
        for p in (0.3, 0.7, 1.0):
            m = rng.random(shape) < p
            h, w = shape
            want = np.zeros_like(m)
            for r in range(h):
                for c in range(w):
                    nb = [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)]
                    want[r, c] = m[r, c] and not all(0 <= i < h and 0 <= j < w and m[i, j] for i, j in nb)
            np.testing.assert_array_equal(region_edges(m), want)
            np.testing.assert_array_equal(region_edges(m[::-1, ::-1]), want[::-1, ::-1])  # a strided view
    assert region_edges(np.zeros((0, 4), dtype=bool)).shape == (0, 4)
