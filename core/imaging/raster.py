"""Numpy rasteriser: pixel-centre coverage of front-facing triangles, as Blender renders them.

Pixel coordinates are (col, row), origin at the image's top-left corner; pixel
(i, j) is covered by a triangle when its centre (i + 0.5, j + 0.5) lies inside
the triangle's projection. Front-facing = counter-clockwise as seen by the camera
(outward winding, see ``body_model``); back faces are culled. Triangles with a
vertex closer than ``NEAR_M`` to the camera plane are dropped, not clipped.

All triangles of a call are rasterised together, in flat arrays (no Python loop per
triangle or per sample): each triangle's pixel rows, then on each row the span of
pixel centres between its edges; depth (perspective-correct through inverse depth)
resolves labels.
"""

import numpy as np

from ..errors import ParameterError

NEAR_M = 1e-3


def _project_flat(vertices_world_m, camera):
    """(..., 3) -> (col, row, depth), each (...), as separate contiguous arrays; the arithmetic of
    ``project_points``."""
    xc = np.asarray(vertices_world_m, dtype=float) @ camera.rotation.T + camera.translation_m
    depth = xc[..., 2]
    safe = np.where(depth > NEAR_M, depth, 1.0)
    return camera.fx_px * xc[..., 0] / safe + camera.cx_px, camera.fy_px * xc[..., 1] / safe + camera.cy_px, depth


def project_points(vertices_world_m, camera):
    """(..., 3) -> ((..., 2) (col, row) px, (...) depth m). Distortion is ignored: renders are pinhole."""
    u, v, depth = _project_flat(vertices_world_m, camera)
    return np.stack([u, v], axis=-1), depth


def _covered(u, v, depth, tris_t, width, height, need_depth):
    """Covered pixel centres of front-facing triangles.

    ``u``, ``v``, ``depth`` (V,) vertex columns, rows and depths; ``tris_t`` (3, T) triangle vertex indices,
    transposed (each corner's row contiguous: the gathers below are the hot part). Returns (triangle
    index, flat pixel index[, inverse depth]) for every covered (triangle, pixel) pair. Work is
    proportional to the rows and pixels covered: each (triangle, pixel row) pair gets the span of
    centres between the triangle's edges on that row.
    """
    tris_t = np.asarray(tris_t)
    xs, ys, ds = u[tris_t], v[tris_t], depth[tris_t]  # (3, T)
    x0, x1, x2 = xs
    y0, y1, y2 = ys
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    # Row axis points down, so a counter-clockwise triangle in the camera's view has negative area here.
    ok = (area < 0) & (ds[0] > NEAR_M) & (ds[1] > NEAR_M) & (ds[2] > NEAR_M) & np.isfinite(area)
    # Rows and columns the triangle spans, from its extreme corners (min/max are exact, so these are the
    # values the sorted corners below give); triangles without a row or off the columns dropped in one pass.
    y_lo, y_hi = np.minimum(np.minimum(y0, y1), y2), np.maximum(np.maximum(y0, y1), y2)
    ok &= ((np.minimum(np.floor(y_hi - 0.5), height - 1) >= np.maximum(np.ceil(y_lo - 0.5), 0))
           & (np.maximum(np.maximum(x0, x1), x2) > 0.5) & (np.minimum(np.minimum(x0, x1), x2) < width - 0.5))
    sel = np.nonzero(ok)[0]
    # Sort each kept triangle's vertices by row: top (a), middle (b), bottom (c). Pairwise
    # minimum/maximum instead of reductions over a length-3 axis, which are slow in numpy.
    # A three-element sorting network with strict comparisons: the stable order, without argsort.
    (xa, xb, xc), (ya, yb, yc) = xs[:, sel], ys[:, sel]
    for first, second in ((0, 1), (1, 2), (0, 1)):
        xs, ys = [xa, xb, xc], [ya, yb, yc]
        swap = ys[first] > ys[second]
        ys[first], ys[second] = np.where(swap, ys[second], ys[first]), np.where(swap, ys[first], ys[second])
        xs[first], xs[second] = np.where(swap, xs[second], xs[first]), np.where(swap, xs[first], xs[second])
        xa, xb, xc = xs
        ya, yb, yc = ys
    j0 = np.maximum(np.ceil(ya - 0.5), 0)
    j1 = np.minimum(np.floor(yc - 0.5), height - 1)
    n_rows = (j1 - j0 + 1).astype(np.int64)
    empty = (np.empty(0, np.int64), np.empty(0, np.int64)) + ((np.empty(0),) if need_depth else ())
    if len(sel) == 0:
        return empty
    with np.errstate(divide="ignore", invalid="ignore"):
        s_ac = (xc - xa) / (yc - ya)  # a row exists, so yc > ya
        s_ab = np.where(yb > ya, (xb - xa) / (yb - ya), 0.0)
        s_bc = np.where(yc > yb, (xc - xb) / (yc - yb), 0.0)
    k = np.repeat(np.arange(len(sel)), n_rows)
    tri = sel[k]
    row = (j0[k] + np.arange(len(k)) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows)).astype(np.int64)
    y = row + 0.5
    x_long = xa[k] + (y - ya[k]) * s_ac[k]
    upper = y < yb[k]
    # Upper half: edge a-b; lower half: edge b-c (or, when b-c is flat on this row, its end b).
    x_short = np.where(upper, xa[k] + (y - ya[k]) * s_ab[k],
                       np.where(yc[k] > yb[k], xb[k] + (y - yb[k]) * s_bc[k], xb[k]))
    lo = np.minimum(x_long, x_short)
    hi = np.maximum(x_long, x_short)
    i0 = np.maximum(np.ceil(lo - 0.5), 0)
    i1 = np.minimum(np.floor(hi - 0.5), width - 1)
    n_px = np.where(i1 >= i0, i1 - i0 + 1, 0).astype(np.int64)
    total = int(n_px.sum())
    if total == 0:
        return empty
    span = np.repeat(np.arange(len(tri)), n_px)
    col = (i0[span] + np.arange(total) - np.repeat(np.cumsum(n_px) - n_px, n_px)).astype(np.int64)
    tri_px = tri[span]
    pix = row[span] * width + col
    if not need_depth:
        return tri_px, pix
    # Perspective-correct depth: barycentric weights (edge function of the opposite edge / area)
    # interpolate inverse depth linearly in the image.
    corners = tris_t[:, tri_px]
    qx, qy = u[corners], v[corners]
    cx, cy = col + 0.5, row[span] + 0.5
    w = np.empty((total, 3))
    for k in range(3):
        s, e = (k + 1) % 3, (k + 2) % 3
        w[:, k] = ((qx[e] - qx[s]) * (cy - qy[s]) - (qy[e] - qy[s]) * (cx - qx[s])) / area[tri_px]
    inv_depth = (w / depth[corners].T).sum(axis=1)
    return tri_px, pix, inv_depth


def _check(vertices_world_m, triangles, camera):
    v = np.asarray(vertices_world_m, dtype=float)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ParameterError(f"`vertices_world_m` must be (V, 3), got {v.shape}.")
    if t.ndim != 2 or t.shape[1] != 3:
        raise ParameterError(f"`triangles` must be (T, 3), got {t.shape}.")
    return v, t


def rasterize_mask(vertices_world_m, triangles, camera):
    """(H, W) bool silhouette: pixels whose centre a front-facing triangle covers."""
    return mask_from_pixels(covered_pixels(vertices_world_m, triangles, camera), camera)


def covered_pixels(vertices_world_m, triangles, camera):
    """Flat indices (row * width + col) of the pixel centres that front-facing triangles cover, with
    repeats: a mask is the union of these over any split of the triangles."""
    v, t = _check(vertices_world_m, triangles, camera)
    u, r, depth = _project_flat(v, camera)
    return _covered(u, r, depth, t.T, camera.width_px, camera.height_px, need_depth=False)[1]


def mask_from_pixels(pixels, camera):
    """(H, W) bool mask of flat pixel indices (``covered_pixels``)."""
    w, h = camera.width_px, camera.height_px
    mask = np.zeros(h * w, dtype=bool)
    mask[pixels] = True
    return mask.reshape(h, w)


def rasterize_labels(vertices_world_m, triangles, triangle_labels, camera):
    """((H, W) int32 label of the nearest front face, -1 for background; (H, W) depth m, inf for background)."""
    v, t = _check(vertices_world_m, triangles, camera)
    labels_in = np.asarray(triangle_labels)
    w, h = camera.width_px, camera.height_px
    u, r, depth = _project_flat(v, camera)
    tri, pix, inv_depth = _covered(u, r, depth, t.T, w, h, need_depth=True)
    labels = np.full(h * w, -1, dtype=np.int32)
    depth_map = np.full(h * w, np.inf)
    if len(pix):
        # Nearest first within each pixel, then the first entry of each pixel wins.
        order = np.lexsort((-inv_depth, pix))
        pix_s = pix[order]
        first = np.ones(len(pix_s), dtype=bool)
        first[1:] = pix_s[1:] != pix_s[:-1]
        win = order[first]
        labels[pix[win]] = labels_in[tri[win]]
        depth_map[pix[win]] = 1.0 / inv_depth[win]
    return labels.reshape(h, w), depth_map.reshape(h, w)


class NumpyRenderer:
    """Renders a BodyModel's silhouettes and part label maps with the numpy rasteriser.

    The same interface is offered by the Blender renderers in ``sportreg_addon.render``.
    """

    def __init__(self, body):
        self.body = body

    def render_mask(self, posed_vertices_m, camera):
        return rasterize_mask(posed_vertices_m, self.body.triangles, camera)

    def render_labels(self, posed_vertices_m, camera):
        """(H, W) int32 part index (into ``body.part_names``), -1 for background."""
        return rasterize_labels(posed_vertices_m, self.body.triangles, self.body.triangle_part, camera)[0]


def project_part_samples(part_vertices_local_m, rotations, translations_m, camera):
    """A part's local vertices at N poses ((N, 3, 3) rotations, (N, 3) m translations), projected:
    (col, row, depth), each (N, V)."""
    rot = np.asarray(rotations, dtype=float)
    trans = np.asarray(translations_m, dtype=float)
    n = len(rot)
    if rot.shape != (n, 3, 3) or trans.shape != (n, 3):
        raise ParameterError("`rotations` must be (N, 3, 3) and `translations_m` (N, 3).")
    verts = part_vertices_local_m @ rot.transpose(0, 2, 1) + trans[:, None]  # (N, Vp, 3)
    return _project_flat(verts, camera)


def rasterize_part_samples(base_mask, part_vertices_local_m, part_triangles, rotations, translations_m, camera,
                           window=None):
    """Silhouettes of one part at N poses, each composed with ``base_mask`` (all other parts).

    ``rotations`` (N, 3, 3) and ``translations_m`` (N, 3) place the part's local vertices in world.
    ``window`` = (row0, row1, col0, col1) restricts the output to that image window (the part
    must project inside it for the result to be complete). Returns (N, rows, cols) bool.
    """
    projected = project_part_samples(part_vertices_local_m, rotations, translations_m, camera)
    return compose_part_samples(base_mask, projected, part_triangles, camera, window)


def compose_part_samples(base_mask, projected, part_triangles, camera, window=None, return_pixels=False):
    """``rasterize_part_samples`` from the samples' projection (``project_part_samples``). With
    ``return_pixels`` also the part's own coverage: (sample, part triangle, flat image pixel index) per
    covered (triangle, pixel) pair."""
    u, r, depth = projected
    n, n_v = u.shape
    h, w = camera.height_px, camera.width_px
    r0, r1, c0, c1 = (0, h, 0, w) if window is None else window
    wh, ww = r1 - r0, c1 - c0
    tris_t = (np.asarray(part_triangles).T[:, None] + (np.arange(n) * n_v)[None, :, None]).reshape(3, -1)
    # Rasterise directly into the window.
    tri, pix = _covered((u - c0).reshape(-1), (r - r0).reshape(-1), depth.reshape(-1), tris_t, ww, wh,
                        need_depth=False)
    sample = tri // len(part_triangles)
    out = np.empty((n, wh, ww), dtype=bool)
    out[:] = base_mask[r0:r1, c0:c1]
    out.reshape(-1)[sample * (wh * ww) + pix] = True
    if not return_pixels:
        return out
    image_pix = (pix // ww + r0) * w + pix % ww + c0
    return out, (sample, tri % len(part_triangles), image_pix)
