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


def _corners(values, tris_t):
    """(3, T): each triangle corner's value of the per-vertex ``values`` (V,)."""
    return values.take(tris_t)


def _covered(xs, ys, ds, width, height, need_depth):
    """Covered pixel centres of front-facing triangles.

    ``xs``, ``ys``, ``ds`` (3, T): the columns, rows and depths of each triangle's corners (``_corners``; each
    corner's row contiguous). Returns (triangle index, flat pixel index[, inverse depth]) for every covered
    (triangle, pixel) pair. Work is proportional to the rows and pixels covered: each (triangle, pixel row)
    pair gets the span of centres between the triangle's edges on that row.
    """
    xs_all, ys_all, ds_all = xs, ys, ds
    x0, x1, x2 = xs
    y0, y1, y2 = ys
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    # Row axis points down, so a counter-clockwise triangle in the camera's view has negative area here.
    # Back faces (half the mesh) go first, so that the range tests below run on the front ones only.
    sel = np.nonzero((area < 0) & (ds[0] > NEAR_M) & (ds[1] > NEAR_M) & (ds[2] > NEAR_M) & np.isfinite(area))[0]
    xs, ys = xs.take(sel, axis=1), ys.take(sel, axis=1)
    x0, x1, x2 = xs
    y0, y1, y2 = ys
    # Rows and columns the triangle spans, from its extreme corners; triangles without a row or off the
    # columns dropped in one pass. The corners sorted by row (stable: ties keep their order): top (a) the
    # first lowest, bottom (c) the last highest, middle (b) the other; min/max are exact, so ya and yc are
    # the top and bottom corners' own values.
    lo01 = np.minimum(y0, y1)
    hi01 = np.maximum(y0, y1)
    ya, yc = np.minimum(lo01, y2), np.maximum(hi01, y2)
    j0 = np.maximum(np.ceil(ya - 0.5), 0)
    j1 = np.minimum(np.floor(yc - 0.5), height - 1)
    keep = np.nonzero((j1 >= j0) & (np.maximum(np.maximum(x0, x1), x2) > 0.5)
                      & (np.minimum(np.minimum(x0, x1), x2) < width - 0.5))[0]
    empty = (np.empty(0, np.int64), np.empty(0, np.int64)) + ((np.empty(0),) if need_depth else ())
    if len(keep) == 0:
        return empty
    sel, xs, ys = sel.take(keep), xs.take(keep, axis=1), ys.take(keep, axis=1)
    ya, yc, j0, j1 = ya.take(keep), yc.take(keep), j0.take(keep), j1.take(keep)
    y0, y1, y2 = ys
    n = len(sel)
    top = np.where(y2 < np.minimum(y0, y1), 2, (y1 < y0).astype(np.int64))
    bottom = np.where(y2 >= np.maximum(y0, y1), 2, (y1 >= y0).astype(np.int64))
    mid = 3 - top - bottom  # top != bottom: with all three rows equal, top 0 and bottom 2
    at = np.arange(n)
    xa, xb, xc = xs.take(top * n + at), xs.take(mid * n + at), xs.take(bottom * n + at)
    yb = ys.take(mid * n + at)
    n_rows = (j1 - j0 + 1).astype(np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_ac = (xc - xa) / (yc - ya)  # a row exists, so yc > ya
        s_ab = np.where(yb > ya, (xb - xa) / (yb - ya), 0.0)
        s_bc = np.where(yc > yb, (xc - xb) / (yc - yb), 0.0)
    k = np.repeat(at, n_rows)
    tri = sel.take(k)
    first = np.cumsum(n_rows) - n_rows
    row = (j0.astype(np.int64) - first).take(k) + np.arange(len(k))
    y = row + 0.5
    xa_k, ya_k, yb_k, xb_k = xa.take(k), ya.take(k), yb.take(k), xb.take(k)
    dy_a = y - ya_k
    x_long = xa_k + dy_a * s_ac.take(k)
    # Upper half: edge a-b; lower half: edge b-c (or, when b-c is flat on this row, its end b).
    x_short = np.where(y < yb_k, xa_k + dy_a * s_ab.take(k),
                       np.where(yc.take(k) > yb_k, xb_k + (y - yb_k) * s_bc.take(k), xb_k))
    i0 = np.maximum(np.ceil(np.minimum(x_long, x_short) - 0.5), 0)
    i1 = np.minimum(np.floor(np.maximum(x_long, x_short) - 0.5), width - 1)
    n_px = np.where(i1 >= i0, i1 - i0 + 1, 0).astype(np.int64)
    total = int(n_px.sum())
    if total == 0:
        return empty
    span = np.repeat(np.arange(len(tri)), n_px)
    # Each span's pixels: its first pixel's flat index, less the span's start in the output, plus the position.
    pix = (row * width + i0.astype(np.int64) - (np.cumsum(n_px) - n_px)).take(span) + np.arange(total)
    tri_px = tri.take(span)
    if not need_depth:
        return tri_px, pix
    # Perspective-correct depth: barycentric weights (edge function of the opposite edge / area)
    # interpolate inverse depth linearly in the image.
    qx, qy = xs_all.take(tri_px, axis=1), ys_all.take(tri_px, axis=1)
    cx, cy = pix % width + 0.5, pix // width + 0.5
    w = np.empty((total, 3))
    for k in range(3):
        s, e = (k + 1) % 3, (k + 2) % 3
        w[:, k] = ((qx[e] - qx[s]) * (cy - qy[s]) - (qy[e] - qy[s]) * (cx - qx[s])) / area[tri_px]
    inv_depth = (w / ds_all.take(tri_px, axis=1).T).sum(axis=1)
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
    tris_t = t.T
    return _covered(_corners(u, tris_t), _corners(r, tris_t), _corners(depth, tris_t), camera.width_px,
                    camera.height_px, need_depth=False)[1]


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
    tris_t = t.T
    tri, pix, inv_depth = _covered(_corners(u, tris_t), _corners(r, tris_t), _corners(depth, tris_t), w, h,
                                   need_depth=True)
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
    # Each corner's values sample by sample, gathered within each sample's row of vertices: the triangle
    # index is sample * T + part triangle (10x faster than one gather through a (3, N * T) index array).
    tris_t = np.ascontiguousarray(np.asarray(part_triangles).T)
    n_t = tris_t.shape[1]
    corners = np.empty((3, 3, n * n_t))
    for a, values in enumerate((u - c0, r - r0, depth)):
        for c in range(3):
            values.take(tris_t[c], axis=1, out=corners[a, c].reshape(n, n_t))
    # Rasterise directly into the window.
    tri, pix = _covered(corners[0], corners[1], corners[2], ww, wh, need_depth=False)
    sample = tri // len(part_triangles)
    out = np.empty((n, wh, ww), dtype=bool)
    out[:] = base_mask[r0:r1, c0:c1]
    out.reshape(-1)[sample * (wh * ww) + pix] = True
    if not return_pixels:
        return out
    image_pix = (pix // ww + r0) * w + pix % ww + c0
    return out, (sample, tri % len(part_triangles), image_pix)
