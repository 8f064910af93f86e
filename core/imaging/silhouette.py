"""Silhouette distance d_S (paper section 6) and the stage-3 hot path that scores one part's samples.

Definition (S: rendered body region, S': observed body region, both (H, W) bool)::

    d_S(S, S') = w_o * (1 - IoU(S, S')) + w_e * (c(E -> E') + c(E' -> E)) / (2 s)

* E, E' are the region edges: pixels of the region with a 4-neighbour outside it
  (outside the image counts as outside the region).
* c(A -> B) = mean over pixels p of A of min(DT_B(p), tau) in pixels, with DT_B the
  distance to the nearest pixel of B: OpenCV's 5x5 chamfer transform by default
  (within ~2% of Euclidean, 3x faster), exact Euclidean with ``exact_distances``;
  when A is empty it is tau (nothing to match), and when both are empty 0.
* s = sqrt(|S'|) px, the observed body's size (the image diagonal when S' is empty),
  and tau = ``truncation_rel * s``: the edge term is in units of body size, so d_S
  compares across image sizes and camera distances. It lies in [0, w_o + w_e * truncation_rel].
* IoU of two empty regions is 1. phi = exp(-d_S) is the BP similarity.

Paper symbol map: d_S -> ``silhouette_distance``; S' -> ``observed``.
Pixel arrays are (row, col).
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ParameterError
from .raster import compose_part_samples, project_part_samples


@dataclass(frozen=True)
class SilhouetteDistanceParams:
    overlap_weight: float = 1.0  # w_o, dimensionless
    edge_weight: float = 1.0  # w_e, dimensionless
    truncation_rel: float = 0.15  # tau / s: chamfer distances saturate at 15% of the body's size
    exact_distances: bool = False  # exact Euclidean distance transform instead of the 5x5 chamfer one

    @property
    def distance_mask(self):
        return cv2.DIST_MASK_PRECISE if self.exact_distances else cv2.DIST_MASK_5

    def __post_init__(self):
        if self.overlap_weight < 0 or self.edge_weight < 0:
            raise ParameterError("`overlap_weight` and `edge_weight` must be >= 0.")
        if not self.truncation_rel > 0:
            raise ParameterError(f"`truncation_rel` must be positive, got {self.truncation_rel}.")


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def region_edges(mask):
    """Pixels of ``mask`` with a 4-neighbour outside it (or on the image border)."""
    m = np.ascontiguousarray(mask, dtype=bool)
    if not m.size:
        return m.copy()
    # cv2.erode: 2x faster than numpy slicing, 10-60x faster than scipy.ndimage.binary_erosion (160x120-1920x1080).
    inner = cv2.erode(m.view(np.uint8), _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0).view(bool)
    return m & ~inner


def _edges_stack(masks):
    """region_edges for a (N, H, W) stack, treating the stack's border as outside."""
    # Slicing: cv2.erode measured within noise on the hot path, scipy.ndimage.binary_erosion 10-20x slower.
    inner = np.zeros_like(masks)
    inner[:, 1:-1, 1:-1] = (masks[:, 1:-1, 1:-1] & masks[:, :-2, 1:-1] & masks[:, 2:, 1:-1]
                            & masks[:, 1:-1, :-2] & masks[:, 1:-1, 2:])
    return masks & ~inner


# The 5x5 chamfer metric is at least this fraction of the Euclidean one: windows and tile gaps use it.
_CHAMFER_MIN_RATIO = 0.95


def edge_distance_px(edges, mask=cv2.DIST_MASK_5):
    """Distance (px, float32) of every pixel to the nearest edge pixel; inf if none."""
    e = np.asarray(edges, dtype=bool)
    if not e.any():
        return np.full(e.shape, np.inf, dtype=np.float32)
    return cv2.distanceTransform((~e).astype(np.uint8), cv2.DIST_L2, mask)


def body_scale_px(observed):
    area = int(np.count_nonzero(observed))
    h, w = observed.shape
    return float(np.sqrt(area)) if area > 0 else float(np.hypot(h, w))


def _check_pair(a, b):
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.ndim != 2 or a.shape != b.shape:
        raise ParameterError(f"silhouettes must be 2-D and of the same shape, got {a.shape} and {b.shape}.")
    return a, b


def _combine(inter, union, fwd_sum, fwd_n, bwd_sum, bwd_n, tau, scale, params):
    iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    fwd = np.where(fwd_n > 0, fwd_sum / np.maximum(fwd_n, 1), tau)
    bwd = np.where(bwd_n > 0, bwd_sum / np.maximum(bwd_n, 1), tau)
    both_empty = (fwd_n == 0) & (bwd_n == 0)
    edge = np.where(both_empty, 0.0, (fwd + bwd) / (2.0 * scale))
    return params.overlap_weight * (1.0 - iou) + params.edge_weight * edge


def silhouette_distance(rendered, observed, params=SilhouetteDistanceParams()):
    """d_S(rendered, observed), dimensionless (see the module docstring)."""
    s, obs = _check_pair(rendered, observed)
    scale = body_scale_px(obs)
    tau = params.truncation_rel * scale
    e, e_obs = region_edges(s), region_edges(obs)
    dt_obs = np.minimum(edge_distance_px(e_obs, params.distance_mask), tau)
    dt_s = np.minimum(edge_distance_px(e, params.distance_mask), tau)
    inter = np.count_nonzero(s & obs)
    union = np.count_nonzero(s | obs)
    return float(_combine(inter, union, dt_obs[e].sum(dtype=np.float64), np.count_nonzero(e),
                          dt_s[e_obs].sum(dtype=np.float64), np.count_nonzero(e_obs), tau, scale, params))


def similarity(rendered, observed, params=SilhouetteDistanceParams()):
    """phi = exp(-d_S)."""
    return float(np.exp(-silhouette_distance(rendered, observed, params)))


class PartSampleScorer:
    """d_S of N composed silhouettes that differ from a fixed base only in one part (stage-3 hot path).

    Work is restricted to a window around the samples' projections: outside it the
    composed silhouettes, their edges and the truncated edge distances equal the
    base's, whose totals are computed once. The N windowed distance transforms run
    as one OpenCV call on a mosaic whose tiles are separated by more than tau.
    Values equal ``silhouette_distance`` on the full images (tested).
    """

    def __init__(self, observed, base_mask, camera, params=SilhouetteDistanceParams()):
        obs, base = _check_pair(observed, base_mask)
        if obs.shape != (camera.height_px, camera.width_px):
            raise ParameterError(f"`observed` is {obs.shape}, the camera image is "
                                 f"{(camera.height_px, camera.width_px)} (rows, cols).")
        self.obs, self.camera, self.params = obs, camera, params
        self.scale = body_scale_px(obs)
        self.tau = params.truncation_rel * self.scale
        self.margin_px = int(np.ceil(self.tau / _CHAMFER_MIN_RATIO)) + 1
        self.e_obs = region_edges(obs)
        self.dt_obs = np.minimum(edge_distance_px(self.e_obs, params.distance_mask), self.tau)
        self._set_base(base)

    def rebased(self, base_mask):
        """The same observation with another base (reuses the observed edges and distances)."""
        other = object.__new__(PartSampleScorer)
        other.__dict__.update(self.__dict__)
        other._set_base(np.asarray(base_mask, dtype=bool))
        return other

    def _set_base(self, base):
        if base.shape != self.obs.shape:
            raise ParameterError(f"`base_mask` is {base.shape}, the observation {self.obs.shape}.")
        self.base = base
        self.base_padded = np.zeros((base.shape[0] + 2, base.shape[1] + 2), dtype=bool)  # outside is outside
        self.base_padded[1:-1, 1:-1] = base
        self.e_base = region_edges(base)
        self.dt_base = np.minimum(edge_distance_px(self.e_base, self.params.distance_mask), self.tau)
        self.inter_base = np.count_nonzero(base & self.obs)
        self.union_base = np.count_nonzero(base | self.obs)
        self.fwd_sum_base = self.dt_obs[self.e_base].sum(dtype=np.float64)
        self.fwd_n_base = np.count_nonzero(self.e_base)
        self.bwd_sum_base = self.dt_base[self.e_obs].sum(dtype=np.float64)
        self.bwd_n = np.count_nonzero(self.e_obs)

    def _box(self, r0, r1, c0, c1, grow):
        h, w = self.obs.shape
        return max(r0 - grow, 0), min(r1 + grow, h), max(c0 - grow, 0), min(c1 + grow, w)

    def distances(self, part_vertices_local_m, part_triangles, rotations, translations_m, return_pixels=False):
        """(N,) d_S for the part placed at each of N poses ((N, 3, 3) rotations, (N, 3) m translations). With
        ``return_pixels`` also the part's own coverage, as ``raster.compose_part_samples`` gives it."""
        d, pixels = self._distances(part_vertices_local_m, part_triangles, rotations, translations_m)
        return (d, pixels) if return_pixels else d

    def _distances(self, part_vertices_local_m, part_triangles, rotations, translations_m):
        projected = project_part_samples(part_vertices_local_m, rotations, translations_m, self.camera)
        n = len(projected[0])
        front = projected[2] > 0
        u, r = projected[0][front], projected[1][front]
        h, w = self.obs.shape
        none = (np.empty(0, np.int64),) * 3
        if len(u) == 0:
            return np.full(n, self._base_distance()), none
        c_lo, r_lo = int(np.floor(u.min())), int(np.floor(r.min()))
        c_hi, r_hi = int(np.ceil(u.max())) + 1, int(np.ceil(r.max())) + 1
        r_lo, r_hi, c_lo, c_hi = max(r_lo, 0), min(r_hi, h), max(c_lo, 0), min(c_hi, w)
        if r_lo >= r_hi or c_lo >= c_hi:
            return np.full(n, self._base_distance()), none
        m = self.margin_px
        r1 = self._box(r_lo, r_hi, c_lo, c_hi, 1)  # where edges can change
        r2 = self._box(*r1, m)  # where truncated distances to the edges can change
        win = self._box(*r2, m)  # distance-transform context for r2
        composed, pixels = compose_part_samples(self.base, projected, part_triangles, self.camera, window=win,
                                                return_pixels=True)
        wr0, wr1, wc0, wc1 = win
        obs_w = self.obs[wr0:wr1, wc0:wc1]
        base_w = self.base[wr0:wr1, wc0:wc1]
        inter = self.inter_base - np.count_nonzero(base_w & obs_w) + np.count_nonzero(composed & obs_w, axis=(1, 2))
        union = self.union_base - np.count_nonzero(base_w | obs_w) + np.count_nonzero(composed | obs_w, axis=(1, 2))
        # Edges need each pixel's 4-neighbours: pad the window with the base around it.
        padded = np.empty((n, wr1 - wr0 + 2, wc1 - wc0 + 2), dtype=bool)
        padded[:] = self.base_padded[wr0:wr1 + 2, wc0:wc1 + 2]
        padded[:, 1:-1, 1:-1] = composed
        edges = _edges_stack(padded)[:, 1:-1, 1:-1]
        eb_w = self.e_base[wr0:wr1, wc0:wc1]
        dt_obs_w = self.dt_obs[wr0:wr1, wc0:wc1]
        fwd_sum = self.fwd_sum_base - dt_obs_w[eb_w].sum(dtype=np.float64) + (edges * dt_obs_w).sum(
            axis=(1, 2), dtype=np.float64)
        fwd_n = self.fwd_n_base - np.count_nonzero(eb_w) + np.count_nonzero(edges, axis=(1, 2))
        bwd_sum = self.bwd_sum_base + self._reverse_chamfer_change(edges, win, r2)
        return _combine(inter, union, fwd_sum, fwd_n, bwd_sum, np.full(n, self.bwd_n), self.tau, self.scale,
                        self.params), pixels

    def _reverse_chamfer_change(self, edges, win, r2):
        """Per sample: sum over observed edges in r2 of the truncated distance to the sample's edges, minus the
        base's. ``edges`` covers ``win``, which holds every edge pixel within tau of r2."""
        n, th, tw = edges.shape
        tiles = edges
        gap = self.margin_px + 1
        mosaic = np.ones((n, th + gap, tw), dtype=np.uint8)
        mosaic[:, :th] = ~tiles
        dt = cv2.distanceTransform(mosaic.reshape(-1, tw), cv2.DIST_L2, self.params.distance_mask)
        q0, q1, p0, p1 = r2[0] - win[0], r2[1] - win[0], r2[2] - win[2], r2[3] - win[2]
        e_obs_r2 = self.e_obs[r2[0]:r2[1], r2[2]:r2[3]]
        # Only at the observed edges in r2. Sums of float32 distances in float64 are exact, in any order.
        new = np.minimum(dt.reshape(n, th + gap, tw)[:, q0:q1, p0:p1][:, e_obs_r2], self.tau).sum(
            axis=1, dtype=np.float64)
        old = self.dt_base[r2[0]:r2[1], r2[2]:r2[3]][e_obs_r2].sum(dtype=np.float64)
        return new - old

    def _base_distance(self):
        return float(_combine(self.inter_base, self.union_base, self.fwd_sum_base, self.fwd_n_base,
                              self.bwd_sum_base, self.bwd_n, self.tau, self.scale, self.params))
