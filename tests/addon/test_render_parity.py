"""Blender renders (Workbench and gpu offscreen) against the numpy rasteriser, pixel for pixel."""

import logging

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import GOLF_BVH, MPFB2_DIR  # noqa: E402
from sportreg.core.body.model import BodyModel, mannequin  # noqa: E402
from sportreg.core.camera.pinhole import PinholeCamera, look_at_camera  # noqa: E402
from sportreg.core.body.joint_limits import cmu_default_limits  # noqa: E402
from sportreg.core.imaging.raster import NumpyRenderer, project_points, rasterize_labels  # noqa: E402
from sportreg.core.body.skeleton import PostureSequence, forward_kinematics  # noqa: E402
from sportreg.sportreg_addon import render  # noqa: E402
from sportreg.sportreg_addon.adapter import load_reference  # noqa: E402

N_POSTURES = 20
SIZES = [(160, 120), (320, 240)]
RENDERERS = {"workbench": render.WorkbenchRenderer, "offscreen": render.OffscreenRenderer}
MIN_IOU = 0.995
MIN_LABEL_AGREEMENT = 0.99
PERTURB_SD_DEG = 20.0
MAX_TIE_PX = 0.01
MAX_DEPTH_TIE_M = 1e-5
BODIES = ["mannequin", "mpfb2_full", "mpfb2_solver"]
MPFB2_SOLVER_TRIANGLES = 4000  # unless core.body.mpfb2 names its own solver size


@pytest.fixture(scope="module")
def golf_postures():
    """CMU golf skeleton, FK of 20 perturbed golf postures, and a random view per posture."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = load_reference(GOLF_BVH)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sk, post = ref.skeleton, ref.postures
    limits = cmu_default_limits(sk)
    rng = np.random.default_rng(20080623)
    frames = rng.choice(post.n_frames, N_POSTURES, replace=False)
    comp = limits.components_deg(post.local_rotations_wxyz[frames])
    comp = np.clip(comp + rng.normal(0.0, PERTURB_SD_DEG, comp.shape), limits.lower_deg, limits.upper_deg)
    q = limits.from_components_deg(comp)
    q[:, 0] = post.local_rotations_wxyz[frames, 0]  # keep the root upright: the limits leave it free
    perturbed = PostureSequence(post.root_translation_m[frames], q, post.fps)
    assert np.all(limits.within(perturbed.local_rotations_wxyz, tolerance_deg=1e-3))
    # (yaw, pitch, horizontal field of view, fraction of the frame the body fills)
    views = [(rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(-10, 25)), rng.uniform(35, 60),
              rng.uniform(0.6, 0.9)) for _ in range(N_POSTURES)]
    return sk, forward_kinematics(sk, perturbed), views


def make_body(name, skeleton):
    if name == "mannequin":
        return mannequin(skeleton)
    mpfb2 = pytest.importorskip("sportreg.core.body.mpfb2")
    if not MPFB2_DIR.is_dir():
        pytest.skip(f"{MPFB2_DIR} not found")
    n_tris = None if name == "mpfb2_full" else getattr(mpfb2, "SOLVER_TRIANGLES", MPFB2_SOLVER_TRIANGLES)
    return mpfb2.mpfb2_body(skeleton, MPFB2_DIR, decimate_to_triangles=n_tris)


@pytest.fixture(scope="module")
def bodies(golf_postures):
    """Bodies by name, built on first use."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = make_body(name, golf_postures[0])
        return cache[name]
    return get


def view_camera(verts, view, size):
    """A camera looking at the body from (yaw, pitch), at the distance where it fills ``fill`` of the frame."""
    yaw_rad, pitch_rad, fov_deg, fill = view
    centre = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    direction = np.array([np.sin(yaw_rad) * np.cos(pitch_rad), -np.cos(yaw_rad) * np.cos(pitch_rad),
                          np.sin(pitch_rad)])
    probe_m = 4.0
    cam = look_at_camera(centre + probe_m * direction, centre, fov_x_deg=fov_deg, width_px=size[0], height_px=size[1])
    uv, _ = cam.project(verts)
    extent = max(np.ptp(uv[:, 0]) / size[0], np.ptp(uv[:, 1]) / size[1])  # ~ 1 / distance
    dist_m = probe_m * extent / fill
    return look_at_camera(centre + dist_m * direction, centre, fov_x_deg=fov_deg, width_px=size[0],
                          height_px=size[1])


def nearest_edge_distance_px(verts, triangles, cam, rows, cols):
    """Distance of each pixel centre to the nearest edge of a front-facing triangle, px."""
    uv, _ = project_points(verts, cam)
    p = uv[triangles]  # (T, 3, 2)
    a, b = p, np.roll(p, -1, axis=1)
    area = np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
    a, b = a[area < 0].reshape(-1, 2), b[area < 0].reshape(-1, 2)
    out = []
    for c in np.column_stack([cols + 0.5, rows + 0.5]):
        t = np.clip(np.einsum("ij,ij->i", c - a, b - a) / np.maximum(np.einsum("ij,ij->i", b - a, b - a), 1e-30),
                    0, 1)
        out.append(np.linalg.norm(a + t[:, None] * (b - a) - c, axis=1).min())
    return np.array(out)


def tie_check(body, verts, cam, expected, got):
    """For each pixel whose labels differ: is it a depth tie (both parts cover it at the same depth)?
    Returns (edge distances px of the other differing pixels, number of depth ties)."""
    rows, cols = np.nonzero(expected != got)
    depth_tie = np.zeros(len(rows), dtype=bool)
    part_depth = {}
    for k in np.nonzero((expected[rows, cols] >= 0) & (got[rows, cols] >= 0))[0]:
        d = []
        for p in (expected[rows[k], cols[k]], got[rows[k], cols[k]]):
            if p not in part_depth:
                sel = body.triangle_part == p
                part_depth[p] = rasterize_labels(verts, body.triangles[sel], np.zeros(sel.sum(), int), cam)[1]
            d.append(part_depth[p][rows[k], cols[k]])
        depth_tie[k] = abs(d[0] - d[1]) < MAX_DEPTH_TIE_M
    edge_px = nearest_edge_distance_px(verts, body.triangles, cam, rows[~depth_tie], cols[~depth_tie])
    return edge_px, int(depth_tie.sum())


def parity(expected, got):
    """(binary IoU, label agreement over the union of covered pixels)."""
    m_e, m_g = expected >= 0, got >= 0
    union = m_e | m_g
    return (m_e & m_g).sum() / union.sum(), (expected[union] == got[union]).mean()


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("kind", list(RENDERERS))
@pytest.mark.parametrize("body_name", BODIES)
def test_parity_with_numpy(clean_scene, golf_postures, bodies, body_name, kind, size):
    _, pose, views = golf_postures
    body = bodies(body_name)
    verts = body.posed_vertices(pose)
    numpy_r = NumpyRenderer(body)
    ious, agreements, worst_tie_px, n_depth_ties = [], [], 0.0, 0
    with RENDERERS[kind](body) as blender_r:
        for v, view in zip(verts, views):
            cam = view_camera(v, view, size)
            expected = numpy_r.render_labels(v, cam)
            got = blender_r.render_labels(v, cam)
            assert got.shape == expected.shape and got.dtype == np.int32
            np.testing.assert_array_equal(blender_r.render_mask(v, cam), got >= 0)
            iou, agreement = parity(expected, got)
            # Every difference is a tie, where float64 and the GPU's fixed point disagree: the pixel centre
            # lies on a triangle edge to within the sub-pixel precision (8 bits on llvmpipe), or two parts
            # cover it at the same depth (decimated bodies have coincident surfaces at part seams).
            edge_px, n_ties = tie_check(body, v, cam, expected, got)
            worst_tie_px = max(worst_tie_px, edge_px.max(initial=0.0))
            n_depth_ties += n_ties
            ious.append(iou)
            agreements.append(agreement)
            # The body fills a good part of the frame (a test on a speck would prove little).
            rows, cols = np.nonzero(expected >= 0)
            assert max(np.ptp(rows) / size[1], np.ptp(cols) / size[0]) > 0.5
    print(f"{body_name} ({body.n_triangles} triangles) {kind} {size}: min IoU {min(ious):.5f}, "
          f"min label agreement {min(agreements):.5f}, {n_depth_ties} depth ties, other differing pixels at most "
          f"{worst_tie_px:.4f} px from an edge")
    assert min(ious) >= MIN_IOU
    assert worst_tie_px < MAX_TIE_PX
    assert min(agreements) >= MIN_LABEL_AGREEMENT


def grid_body(n_cols, n_rows, cell_m, depth_m):
    """One square part (two CCW triangles seen from -Z) per grid cell, in the plane z = depth_m."""
    verts, tris = [], []
    for k in range(n_cols * n_rows):
        x0, y0 = (k % n_cols) * cell_m, (k // n_cols) * cell_m
        verts += [[x0, y0, depth_m], [x0, y0 + cell_m, depth_m], [x0 + cell_m, y0 + cell_m, depth_m],
                  [x0 + cell_m, y0, depth_m]]
        tris += [[4 * k, 4 * k + 1, 4 * k + 2], [4 * k, 4 * k + 2, 4 * k + 3]]
    n = n_cols * n_rows
    return BodyModel(tuple(f"cell{k}" for k in range(n)), np.zeros(n, int), np.array(verts, float),
                     np.repeat(np.arange(n), 4), np.array(tris), np.repeat(np.arange(n), 2), name="grid")


@pytest.mark.parametrize("kind", list(RENDERERS))
def test_label_codes_across_bytes_decode_exactly(clean_scene, kind):
    # 300 parts: codes run past 255, into the green byte.
    body = grid_body(20, 15, 0.1, 2.0)
    # Camera at the origin looking along +Z: the grid fills the image, 8 px cells, edges off pixel centres.
    cam = PinholeCamera(160.0, 160.0, 0.3, 0.2, np.eye(3), [0.0, 0.0, 0.0], 160, 120)
    expected = NumpyRenderer(body).render_labels(body.vertices_local_m, cam)
    with RENDERERS[kind](body) as r:
        got = r.render_labels(body.vertices_local_m, cam)
    assert expected.max() == 299
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("kind", list(RENDERERS))
def test_back_faces_are_culled_and_the_nearest_front_face_wins(clean_scene, kind):
    cam = PinholeCamera(20.0, 20.0, 10.0, 10.0, np.eye(3), [0.0, 0.0, 0.0], 20, 20)
    # CCW seen by the camera, corners off the pixel grid so that no pixel centre is a tie.
    big = np.array([[-0.43, -0.41, 1.0], [-0.44, 0.47, 1.0], [0.46, -0.42, 1.0]])
    # Part 0: a far CCW triangle; part 1: a nearer CW (back-facing) one; part 2: a nearer CCW one drawn first.
    verts = np.vstack([big * 3.0, big * 2.0, big * 1.5])
    tris = np.array([[0, 1, 2], [3, 5, 4], [6, 7, 8]])
    body = BodyModel(("far", "back", "near"), np.zeros(3, int), verts, np.repeat([0, 1, 2], 3), tris[[2, 0, 1]],
                     np.array([2, 0, 1]), name="culling")
    expected = NumpyRenderer(body).render_labels(verts, cam)
    assert set(np.unique(expected)) == {-1, 2}
    with RENDERERS[kind](body) as r:
        np.testing.assert_array_equal(r.render_labels(verts, cam), expected)
    flipped = BodyModel(body.part_names, body.part_joint_indices, verts, body.vertex_part, body.triangles[:, ::-1],
                        body.triangle_part, name="flipped")
    with RENDERERS[kind](flipped) as r:
        assert set(np.unique(r.render_labels(verts, cam))) == {-1, 1}


def datablock_counts():
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "cameras", "collections", "scenes")}


def test_close_removes_what_the_renderers_created(clean_scene, bodies):
    body = bodies("mannequin")
    before = datablock_counts()
    for cls in RENDERERS.values():
        cls(body).close()
    assert datablock_counts() == before


def test_make_renderer_prefers_offscreen_and_falls_back_to_workbench(clean_scene, bodies, monkeypatch, caplog):
    body = bodies("mannequin")
    with render.make_renderer(body) as r:
        assert isinstance(r, render.OffscreenRenderer)
    with render.make_renderer(body, prefer="workbench") as r:
        assert isinstance(r, render.WorkbenchRenderer)

    def unavailable():
        raise render.RendererUnavailable("no GPU context in this test")

    monkeypatch.setattr(render, "ensure_gpu_context", unavailable)
    with caplog.at_level(logging.WARNING, logger=render.__name__):
        with render.make_renderer(body) as r:
            assert isinstance(r, render.WorkbenchRenderer)
    assert "no GPU context in this test" in caplog.text
    with pytest.raises(render.ParameterError, match="`prefer`"):
        render.make_renderer(body, prefer="eevee")
