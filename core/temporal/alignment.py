"""Stage 2 as a whole: costs d(t', t) over sampled rigid transforms, then the DP of ``temporal``.

d(t', t) = min over T of d_S(P(T(B_t)), S'_t') (paper eq. 5), with T sampled as

* a yaw (rotation about the world vertical through the reference's mean root) from
  ``yaw_offsets_deg`` around ``initial_yaw_deg``: by default one yaw for the whole clip, the one
  whose DP path costs least (``AlignmentParams.one_yaw``), else the best per pair as in eq. 5;
* a translation: an initial estimate puts the reference's feet on the observed feet
  (the lowest observed silhouette pixels back-projected onto the floor plane), then
  per pair (t', t) an image-plane shift that brings the rendered silhouette's
  centroid onto the observed one (rounded to whole pixels); the translations along the path
  are smoothed over the video frames.

Each reference posture is rendered once per yaw; the render is compared with every
video frame that can reach it in the DP band (``temporal.reachable_band``: frames
outside it are pruned, they can lie on no admissible path) in one vectorised pass
of gathers. The comparison is d_S of the render shifted by the centroid offset
(pixels shifted out of the image are dropped; edges are the render's own edges,
shifted) against the observed silhouette, with the observed frame's scale and tau.

Paper symbols: L + 1 -> ``n_ref_frames``, L' + 1 -> ``n_video_frames``, C -> ``correspondence``,
T_t' -> ``yaw_deg`` + ``translation_m`` per video frame. Pixel arrays are (row, col).
"""

import logging
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..errors import ParameterError
from ..status import PathStatus
from ..imaging.raster import rasterize_mask
from ..imaging.silhouette import SilhouetteDistanceParams, body_scale_px, edge_distance_px, region_edges
from ..body.skeleton import PostureSequence, forward_kinematics, resample_postures, transform_postures, yaw_matrix
from .dp import DEFAULT_WINDOW_FACTOR, correspondence_dp, reachable_band, window_size

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AlignmentParams:
    """Stage 2's settings. The defaults follow a real performer; ``AlignmentParams.paper()`` is eq. 5-6 exactly.

    ``allow_holds``: C may stay on a reference frame for several video frames (a longer address, a held
    finish); ``open_begin`` / ``open_end``: the clip may start or end inside the reference motion.
    ``one_yaw``: one yaw of T for the whole clip (the camera and the performer's stance are fixed; the best
    of ``yaw_offsets_deg`` by the DP's total cost, then +-``yaw_refine_deg`` around it, evaluated within
    max(2 w, 8) frames of the best grid path); off, each pair
    (t', t) takes its own best yaw, as eq. 5's min over T. ``translation_smoothing_frames``: Gaussian std
    (video frames) of T's per-frame translation (the centroid match's whole-pixel shifts are noisy).
    """

    k: float = DEFAULT_WINDOW_FACTOR  # DP window factor: w = ceil(k L / L')
    initial_yaw_deg: float = 0.0  # performer's facing relative to the reference, degrees about +Z
    yaw_offsets_deg: tuple = (-30.0, -15.0, 0.0, 15.0, 30.0)
    yaw_refine_deg: float = 7.5  # with one_yaw: also try the best grid yaw +- this (0: no refinement)
    # With one_yaw, then the performer's size relative to the expert's (a junior against a tall pro): each factor s
    # moves the expert's body along the camera ray through where the feet stand, to where it looks s times as tall
    # (the image of a body s times the size, exactly); the least-cost one kept. () : the expert's size only.
    size_factors: tuple = (0.85, 0.9, 0.95, 1.05, 1.1, 1.15)
    # ... kept only when its E_C is lower than at the expert's size by more than this share: picks by noise and by a
    # segmentation's halo gained 0.3-4 %, a performer 10 % smaller 13-20 % (docs/experiments.md).
    size_min_gain: float = 0.03
    one_yaw: bool = True
    translation_smoothing_frames: float = 2.0
    # T's image shift to 1 / subpixel_steps px (each reference frame rendered at that many times the resolution,
    # sampled at every phase). It removes the whole-pixel noise of a small figure's costs, but on real pairs of
    # different performers C gained 0.05 frames at 3.5x stage 2's time: off (docs/experiments.md).
    subpixel_steps: int = 1
    shift_search_px: int = 1  # also try centroid shifts this many whole pixels off in each direction
    step_penalty: float = 0.02  # see temporal.correspondence_dp; 0 is the paper's eq. 6 exactly
    curvature_penalty: float = 0.3  # see temporal.correspondence_dp; 0 is the paper's eq. 6 exactly
    # An open end's cost per mean step of reference motion it leaves out (temporal.correspondence_dp); off: it
    # cut real performers' held finishes short (docs/experiments.md).
    end_penalty: float = 0.0
    allow_holds: bool = True  # False: holds only when the video has more frames than the reference (eq. 6)
    # Stage 2 matches against the reference resampled (slerp) so that C's mean step is at least this many samples,
    # then rounds C back to reference frames. A performer slower than the expert (a 60 fps clip, a slow
    # follow-through) then advances by whole samples: with whole reference frames C would have to alternate steps
    # 0, 1, 0, ..., which the curvature penalty pays at every frame, so the DP held and jumped instead. 0: the
    # reference's own frames (eq. 6).
    min_mean_step: int = 2
    open_begin: bool = True
    open_end: bool = True
    distance: SilhouetteDistanceParams = field(default_factory=SilhouetteDistanceParams)

    def __post_init__(self):
        if not self.k > 0:
            raise ParameterError(f"`k` must be positive, got {self.k}.")
        if len(self.yaw_offsets_deg) == 0:
            raise ParameterError("`yaw_offsets_deg` is empty: at least one yaw hypothesis is needed.")
        object.__setattr__(self, "yaw_offsets_deg", tuple(float(y) for y in self.yaw_offsets_deg))
        object.__setattr__(self, "size_factors", tuple(float(f) for f in self.size_factors))
        if not all(0.5 <= f <= 2.0 for f in self.size_factors):
            raise ParameterError(f"`size_factors` must lie in [0.5, 2], got {self.size_factors}.")
        for name in ("yaw_refine_deg", "translation_smoothing_frames", "step_penalty", "curvature_penalty",
                     "end_penalty", "size_min_gain"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ParameterError(f"`{name}` must be finite and >= 0, got {value}.")
        if not (isinstance(self.min_mean_step, (int, np.integer)) and 0 <= self.min_mean_step <= 8):
            raise ParameterError(f"`min_mean_step` must be an integer in 0..8, got {self.min_mean_step!r}.")
        if not (isinstance(self.subpixel_steps, (int, np.integer)) and 1 <= self.subpixel_steps <= 8):
            raise ParameterError(f"`subpixel_steps` must be an integer in 1..8, got {self.subpixel_steps!r}.")
        if self.shift_search_px < 0:
            raise ParameterError(f"`shift_search_px` must be >= 0, got {self.shift_search_px}.")

    @classmethod
    def paper(cls, **changes):
        """Eq. 5-6 as written: no step or curvature penalty, no holds (unless L' > L), closed ends, T per pair."""
        exact = dict(step_penalty=0.0, curvature_penalty=0.0, end_penalty=0.0, allow_holds=False, open_begin=False,
                     open_end=False,
                     one_yaw=False, yaw_refine_deg=0.0, translation_smoothing_frames=0.0, min_mean_step=0,
                     size_factors=())
        return cls(**{**exact, **changes})

    @property
    def allow_repeats(self):
        """``correspondence_dp``'s argument: True, or None (holds only when L' > L)."""
        return True if self.allow_holds else None


@dataclass(kw_only=True)
class AlignmentResult:
    status: PathStatus
    message: str
    correspondence: np.ndarray  # (n_video,) reference frame per video frame
    yaw_deg: np.ndarray  # (n_video,) yaw of T_t' about the world vertical through `pivot_m`
    translation_m: np.ndarray  # (n_video, 3) translation of T_t'
    pivot_m: np.ndarray  # (3,)
    frame_cost: np.ndarray  # (n_video,)
    mean_cost: float  # E_C, eq. 5
    cost: np.ndarray  # (n_video, n_ref) d(t', t), inf where pruned (with one_yaw: at the chosen yaw)
    timings_s: dict = field(default_factory=dict)
    # The path rules stage 4 must share (see temporal.correspondence_dp).
    k: float
    allow_repeats: bool | None = None
    open_begin: bool = False
    open_end: bool = False
    yaw_mean_cost: dict = field(default_factory=dict)  # with one_yaw: E_C of the DP at each yaw tried
    # The performer's apparent size relative to the expert's (``AlignmentParams.size_factors``); the translation
    # holds it as a shift along the camera ray (the expert's body where it looks this size).
    size_factor: float = 1.0
    size_mean_cost: dict = field(default_factory=dict)  # E_C at each size tried
    motion_contrast: float = float("nan")  # see ``motion_contrast``; ~0: the reference explains none of the motion

    def __post_init__(self):
        self.status = PathStatus(self.status)  # also checks it

    def transformed_postures(self, skeleton, ref_postures):
        """T_t'(B_C(t')) for every video frame, as one PostureSequence."""
        return transformed_postures(skeleton, ref_postures, self.correspondence, self.yaw_deg, self.translation_m,
                                    self.pivot_m)


def transformed_postures(skeleton, ref_postures, correspondence, yaw_deg, translation_m, pivot_m):
    """T_t'(B_C(t')) for every video frame t' (T: ``yaw_deg`` about the vertical through ``pivot_m``, then
    ``translation_m``), as one PostureSequence."""
    frames = ref_postures.select(correspondence)
    out_root = np.empty_like(frames.root_translation_m)
    out_rot = np.empty_like(frames.local_rotations_wxyz)
    for yaw in np.unique(yaw_deg):
        sel = np.nonzero(yaw_deg == yaw)[0]
        moved = transform_postures(skeleton, frames.select(sel), yaw_matrix(np.radians(yaw)), np.zeros(3), pivot_m)
        out_root[sel] = moved.root_translation_m + translation_m[sel]
        out_rot[sel] = moved.local_rotations_wxyz
    return PostureSequence(out_root, out_rot, ref_postures.fps, 0)


class _Observed:
    """Per video frame: scale, tau, and padded flat arrays for gathers (silhouette, truncated edge distances,
    edge pixel indices, centroid).

    Arrays are padded by ``pad`` pixels on every side so shifted renders can be gathered without
    bounds checks; shifts are clipped to +-``pad`` (farther off, d_S saturates anyway).
    """

    def __init__(self, masks, params):
        n, h, w = masks.shape
        self.shape = (h, w)
        self.pad = pad = max(h, w) // 4
        self.hp, self.wp = h + 2 * pad, w + 2 * pad
        self.area = masks.reshape(n, -1).sum(axis=1)
        self.scale = np.array([body_scale_px(m) for m in masks])
        self.tau = params.truncation_rel * self.scale
        masks_pad = np.zeros((n, self.hp, self.wp + 1), dtype=np.int16)
        masks_pad[:, pad:pad + h, pad + 1:pad + 1 + w] = masks
        # Row prefix sums: a run of render pixels [c0, c1) on a row overlaps cum[c1] - cum[c0] observed pixels.
        self.cum_flat = np.cumsum(masks_pad, axis=2, dtype=np.int16).ravel()
        self.cum_frame = self.hp * (self.wp + 1)
        dt_pad = np.empty((n, self.hp, self.wp), dtype=np.float32)
        edge_lists = []
        for i, m in enumerate(masks):
            e = region_edges(m)
            dt_pad[i] = self.tau[i]
            dt_pad[i, pad:pad + h, pad:pad + w] = np.minimum(edge_distance_px(e, params.distance_mask), self.tau[i])
            edge_lists.append(self.linear(np.argwhere(e)))
        self.dt_flat = dt_pad.ravel()
        inside = np.zeros((self.hp, self.wp), dtype=np.uint8)
        inside[pad:pad + h, pad:pad + w] = 1
        self.inside_flat = inside.ravel()
        n_e = max(1, max(len(e) for e in edge_lists))
        self.edge_lin = np.zeros((n, n_e), dtype=np.int64)
        self.edge_valid = np.zeros((n, n_e), dtype=bool)
        for i, e in enumerate(edge_lists):
            self.edge_lin[i, :len(e)] = e
            self.edge_valid[i, :len(e)] = True
        self.n_edges = self.edge_valid.sum(axis=1)
        rows, cols = np.mgrid[0:h, 0:w]
        safe = np.maximum(self.area, 1)
        self.centroid_rc = np.stack([(masks * rows).reshape(n, -1).sum(1) / safe,
                                     (masks * cols).reshape(n, -1).sum(1) / safe], axis=1)

    def runs(self, mask):
        """Row runs of a mask as flat indices (start, end) into one padded prefix-sum frame."""
        d = np.diff(np.pad(mask, ((0, 0), (1, 1))).astype(np.int8), axis=1)
        starts, ends = np.argwhere(d == 1), np.argwhere(d == -1)
        row = (starts[:, 0] + self.pad) * (self.wp + 1) + self.pad
        return (row + starts[:, 1]).astype(np.int32), (row + ends[:, 1]).astype(np.int32)

    def linear(self, rc):
        """(row, col) image pixels -> flat indices into one padded frame."""
        return (rc[:, 0] + self.pad) * self.wp + rc[:, 1] + self.pad

    def padded_render_distances(self, edges, distance_mask):
        dt = np.full((self.hp, self.wp), np.inf, dtype=np.float32)
        h, w = self.shape
        dt[self.pad:self.pad + h, self.pad:self.pad + w] = edge_distance_px(edges, distance_mask)
        return dt.ravel()


def _pair_costs(render, obs, frames, params, search_px=0, shift_rc=None):
    """d_S of one render (shifted onto each observed centroid, or by ``shift_rc`` ((n, 2) (row, col) px) when
    given, then by up to ``search_px`` more in each direction, keeping the best) against the observed frames
    ``frames``.

    Returns (costs (n,), shifts (n, 2) in (row, col) px).
    """
    rc = np.argwhere(render)
    if len(rc) == 0:
        # An empty render: d_S(empty, S') is defined by the module's rules (see silhouette_distance).
        empty_obs = obs.area[frames] == 0
        cost = np.where(empty_obs, 0.0, params.overlap_weight + params.edge_weight * params.truncation_rel)
        return cost, np.zeros((len(frames), 2), dtype=int)
    edges = region_edges(render)
    m_lin = obs.linear(rc)
    e_lin = obs.linear(np.argwhere(edges))
    dt_render = obs.padded_render_distances(edges, params.distance_mask)
    centred = np.round(obs.centroid_rc[frames] - rc.mean(axis=0) if shift_rc is None else shift_rc).astype(np.int64)
    centred[obs.area[frames] == 0] = 0
    steps = np.arange(-search_px, search_px + 1)
    offsets = np.stack(np.meshgrid(steps, steps, indexing="ij"), axis=-1).reshape(-1, 2)
    offsets = offsets[np.argsort(np.abs(offsets).sum(axis=1), kind="stable")]  # ties keep the centred shift
    shifts = np.clip(centred[None] + offsets[:, None], -obs.pad, obs.pad)  # (S, n, 2)
    shift_lin = (shifts[..., 0] * obs.wp + shifts[..., 1]).astype(np.int32)  # (S, n)
    frame_base = (frames.astype(np.int32) * (obs.hp * obs.wp))[None, :, None]
    obs_base = shift_lin[..., None] + frame_base  # (S, n, 1)
    run_start, run_end = obs.runs(render)
    cum_base = (shifts[..., 0] * (obs.wp + 1) + shifts[..., 1]).astype(np.int32)[..., None] + \
        (frames.astype(np.int32) * obs.cum_frame)[None, :, None]
    inter = (obs.cum_flat.take(cum_base + run_end).sum(axis=-1, dtype=np.int64)
             - obs.cum_flat.take(cum_base + run_start).sum(axis=-1, dtype=np.int64))
    fwd_vals = obs.dt_flat.take(obs_base + e_lin.astype(np.int32))
    h, w = obs.shape
    lo, hi = rc.min(axis=0), rc.max(axis=0)
    clipped = ((lo[0] + shifts[..., 0] < 0) | (hi[0] + shifts[..., 0] >= h)
               | (lo[1] + shifts[..., 1] < 0) | (hi[1] + shifts[..., 1] >= w))
    if clipped.any():  # some shifted renders leave the image: count only their pixels inside it
        n_render = obs.inside_flat.take(shift_lin[..., None] + m_lin).sum(axis=-1, dtype=np.int64)
        e_in = obs.inside_flat.take(shift_lin[..., None] + e_lin)
        fwd_n = e_in.sum(axis=-1, dtype=np.int64)
        fwd_sum = (fwd_vals * e_in).sum(axis=-1, dtype=np.float64)
    else:
        n_render = np.full(shift_lin.shape, len(m_lin))
        fwd_n = np.full(shift_lin.shape, len(e_lin))
        fwd_sum = fwd_vals.sum(axis=-1, dtype=np.float64)
    union = n_render + obs.area[frames] - inter
    # Observed edges moved back into the render's frame (outside it: tau).
    tau = obs.tau[frames]
    back = dt_render.take(obs.edge_lin[frames][None] - shift_lin[..., None])
    bwd_sum = (np.minimum(back, tau[None, :, None]) * obs.edge_valid[frames][None]).sum(axis=-1, dtype=np.float64)
    bwd_n = obs.n_edges[frames][None]
    iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    fwd = np.where(fwd_n > 0, fwd_sum / np.maximum(fwd_n, 1), tau)
    bwd = np.where(bwd_n > 0, bwd_sum / np.maximum(bwd_n, 1), tau)
    edge = np.where((fwd_n == 0) & (bwd_n == 0), 0.0, (fwd + bwd) / (2.0 * obs.scale[frames]))
    cost = params.overlap_weight * (1.0 - iou) + params.edge_weight * edge  # (S, n)
    best = np.argmin(cost, axis=0)
    n_idx = np.arange(len(frames))
    return cost[best, n_idx], shifts[best, n_idx]


def _phase_renders(vertices_m, triangles, camera, steps):
    """[(render (H, W) bool, its shift (row, col) px)]: the silhouette sampled at ``steps`` x ``steps`` sub-pixel
    phases, all from one render at ``steps`` times the resolution (its pixel centres are the phases' sample points)."""
    if steps == 1:
        return [(rasterize_mask(vertices_m, triangles, camera), np.zeros(2))]
    fine = replace(camera, fx_px=camera.fx_px * steps, fy_px=camera.fy_px * steps, cx_px=camera.cx_px * steps,
                   cy_px=camera.cy_px * steps, width_px=camera.width_px * steps, height_px=camera.height_px * steps)
    big = rasterize_mask(vertices_m, triangles, fine)
    # Phase p samples pixel i at i + (p + 0.5) / steps: the image moved by 0.5 - (p + 0.5) / steps.
    offset = 0.5 - (np.arange(steps) + 0.5) / steps
    return [(big[pr::steps, pc::steps], np.array([offset[pr], offset[pc]]))
            for pr in range(steps) for pc in range(steps)]


def _phase_costs(phases, obs, frames, params):
    """Least d_S over the phase renders, each centred on every frame's centroid, then the whole-pixel search
    (``shift_search_px``) around each frame's best phase. Returns (costs (n,), shifts (n, 2) (row, col) px)."""
    best, phase = np.full(len(frames), np.inf), np.zeros(len(frames), dtype=int)
    shifts = np.zeros((len(frames), 2))
    search = params.shift_search_px if len(phases) == 1 else 0
    for i, (render, offset_rc) in enumerate(phases):
        c, sh = _pair_costs(render, obs, frames, params.distance, search)
        better = c < best
        best[better], phase[better], shifts[better] = c[better], i, sh[better] + offset_rc
    if len(phases) > 1 and params.shift_search_px > 0:
        for i in np.unique(phase):
            sel = np.nonzero(phase == i)[0]
            render, offset_rc = phases[i]
            c, sh = _pair_costs(render, obs, frames[sel], params.distance, params.shift_search_px)
            best[sel], shifts[sel] = c, sh + offset_rc
    return best, shifts


def _feet_ground_point(masks, camera, floor_z_m):
    """Median floor point under the silhouettes' lowest pixels, or None if all are empty.

    Applied alike to the video and to renders of the reference, so its biases (the lowest
    pixel is the bottom of the nearest foot, not a joint) cancel in their difference.
    """
    points = []
    for m in masks:
        rows = np.nonzero(m.any(axis=1))[0]
        if len(rows) == 0:
            continue
        bottom = rows[-1]
        cols = np.nonzero(m[bottom])[0]
        origin, d = camera.rays(np.array([[cols.mean() + 0.5, bottom + 1.0]]))
        if abs(d[0, 2]) < 1e-9:
            continue
        lam = (floor_z_m - origin[2]) / d[0, 2]
        if lam > 0:
            points.append(origin + lam * d[0])
    return np.median(points, axis=0) if points else None


def align_time(skeleton, body, ref_postures, observed_masks, camera, params=AlignmentParams(), progress=None):
    """Stage 2: approximate C and T_t' (see the module docstring and ``AlignmentParams``)."""
    t0 = time.perf_counter()
    masks = np.asarray(observed_masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[1:] != (camera.height_px, camera.width_px):
        raise ParameterError(f"`observed_masks` must be (n_video, {camera.height_px}, {camera.width_px}), "
                             f"got {masks.shape}.")
    n_video, n_ref_in = len(masks), ref_postures.n_frames
    if n_video == 0:
        raise ParameterError("`observed_masks` holds no video frame.")
    work = ref_postures
    n_work = max(n_ref_in, params.min_mean_step * (n_video - 1) + 1)
    if n_work > n_ref_in:
        work = resample_postures(ref_postures, n_work)
    n_ref = work.n_frames
    obs = _Observed(masks, params.distance)
    fk = forward_kinematics(skeleton, work)
    floor_z = float(np.min(fk.joint_xyz_m[..., 2]))
    pivot = np.array([*fk.joint_xyz_m[:, 0, :2].mean(axis=0), floor_z])
    feet_obs = _feet_ground_point(masks, camera, floor_z)
    probe_frames = np.unique(np.linspace(0, n_ref - 1, min(n_ref, 12)).round().astype(int))
    w = window_size(n_ref, n_video, params.k)
    repeats = (n_video > n_ref) if params.allow_repeats is None else params.allow_repeats
    lo, hi = reachable_band(n_video, n_ref, w, repeats, params.open_begin, params.open_end)
    timings = {"setup": time.perf_counter() - t0, "renders": 0.0, "costs": 0.0, "dp": 0.0}

    def yaw_pass(yaw, lo=lo, hi=hi, size=1.0):
        """d(t', t) at one yaw (the body at ``size``) for t in [lo[t'], hi[t']], the centroid shift of each pair and
        the pass's translation (feet on feet, then along the camera ray for the size)."""
        # lo and hi never decrease with t', so the video frames that can reach t form one range.
        first_frame = np.searchsorted(hi, np.arange(n_ref), side="left")
        last_frame = np.searchsorted(lo, np.arange(n_ref), side="right")
        cost = np.full((n_video, n_ref), np.inf)
        shifts = np.zeros((n_video, n_ref, 2))
        turned = transform_postures(skeleton, work, yaw_matrix(np.radians(yaw)), np.zeros(3), pivot)
        verts = body.posed_vertices(forward_kinematics(skeleton, turned))
        feet_ref = _feet_ground_point([rasterize_mask(verts[t], body.triangles, camera) for t in probe_frames],
                                      camera, floor_z)
        base = (np.zeros(3) if feet_obs is None or feet_ref is None
                else np.array([*(feet_obs - feet_ref)[:2], 0.0]))
        if size != 1.0:  # a body s times the size standing there looks like this one 1/s times as far from the camera
            stand = pivot + base
            base = base + (stand - camera.center_world_m) * (1.0 / size - 1.0)
        verts = verts + base
        for t in range(n_ref):
            frames = np.arange(first_frame[t], last_frame[t])
            if len(frames) == 0:
                continue
            a = time.perf_counter()
            phases = _phase_renders(verts[t], body.triangles, camera, params.subpixel_steps)
            b = time.perf_counter()
            cost[frames, t], shifts[frames, t] = _phase_costs(phases, obs, frames, params)
            timings["renders"] += b - a
            timings["costs"] += time.perf_counter() - b
        return cost, shifts, base

    def path(cost):
        a = time.perf_counter()
        res = correspondence_dp(cost, params.k, params.open_begin, params.open_end, params.allow_repeats,
                                params.step_penalty, params.curvature_penalty, params.end_penalty)
        timings["dp"] += time.perf_counter() - a
        return res

    grid = [params.initial_yaw_deg + o for o in params.yaw_offsets_deg]
    refine = (-params.yaw_refine_deg, params.yaw_refine_deg) if params.one_yaw and params.yaw_refine_deg > 0 else ()
    n_passes = len(grid) + len(refine) + (len(params.size_factors) if params.one_yaw else 0)
    passes = {}
    for yaw in grid:
        passes[yaw] = yaw_pass(yaw)
        if progress:
            progress("stage 2 costs", len(passes), n_passes)
    tv = np.arange(n_video)
    yaw_mean_cost = {}
    if params.one_yaw:
        paths = {yaw: path(passes[yaw][0]) for yaw in grid}

        def best_yaw():  # the lowest total cost; ties: the yaw nearest the initial one
            return min(paths, key=lambda y: (paths[y].total_cost, abs(y - params.initial_yaw_deg)))
        centre = best_yaw()
        # A refining yaw moves the path little: its costs are needed near the best grid path only (stage 4's band).
        c0 = paths[centre].correspondence
        half = max(2 * w, 8)
        if paths[centre].status != PathStatus.NO_PATH:
            near = (np.maximum(lo, c0 - half), np.minimum(hi, c0 + half))
        else:
            near = (lo, hi)
        for off in refine:
            yaw = centre + off
            if yaw not in passes:
                passes[yaw] = yaw_pass(yaw, *near)
                paths[yaw] = path(passes[yaw][0])
            if progress:
                progress("stage 2 costs", min(len(passes), n_passes), n_passes)
        chosen = best_yaw()
        full_cost = passes[chosen if chosen in grid else centre][0]  # refining yaws hold a band only
        yaw_mean_cost = {float(y): float(r.mean_cost) for y, r in sorted(paths.items())}
        sized = {1.0: (passes[chosen], paths[chosen])}
        if params.size_factors and paths[chosen].status != PathStatus.NO_PATH:
            c1 = paths[chosen].correspondence
            near = (np.maximum(lo, c1 - half), np.minimum(hi, c1 + half))
            for f in params.size_factors:
                if f not in sized:
                    one = yaw_pass(chosen, *near, size=f)
                    sized[f] = (one, path(one[0]))
                if progress:
                    progress("stage 2 costs", len(passes) + len(sized) - 1, n_passes)
        size = min(sized, key=lambda f: (sized[f][1].total_cost, abs(np.log(f))))
        if sized[size][1].mean_cost > (1.0 - params.size_min_gain) * sized[1.0][1].mean_cost:
            size = 1.0
        size_mean_cost = {float(f): float(r.mean_cost) for f, (_, r) in sorted(sized.items())}
        (cost, shifts, base), dp = sized[size]
        yaw_out = np.full(n_video, chosen)
        base_out = np.tile(base, (n_video, 1))
        ok = dp.status != PathStatus.NO_PATH
        shift_px = shifts[tv, dp.correspondence] if ok else np.zeros((n_video, 2))
    else:
        size, size_mean_cost = 1.0, {}
        stack = np.stack([passes[y][0] for y in grid])  # (Y, n_video, n_ref)
        pick = np.argmin(stack, axis=0)  # per pair, the first of equal yaws
        cost = full_cost = np.take_along_axis(stack, pick[None], axis=0)[0]
        dp = path(cost)
        ok = dp.status != PathStatus.NO_PATH
        pair_yaw = pick[tv, dp.correspondence] if ok else np.zeros(n_video, dtype=int)
        yaw_out = np.array(grid)[pair_yaw]
        base_out = np.array([passes[grid[i]][2] for i in pair_yaw])
        shift_px = (np.array([passes[grid[i]][1][f, dp.correspondence[f]] for f, i in enumerate(pair_yaw)]) if ok
                    else np.zeros((n_video, 2)))
    corr = dp.correspondence
    contrast = motion_contrast(full_cost, corr) if ok else float("nan")
    if ok:
        translation = base_out + _shift_to_world(shift_px, fk, corr, yaw_out, base_out, pivot, camera)
        if params.translation_smoothing_frames > 0 and n_video > 1:
            translation = gaussian_filter1d(translation, params.translation_smoothing_frames, axis=0, mode="nearest")
    else:
        yaw_out, translation = np.zeros(n_video), np.zeros((n_video, 3))
    if work is not ref_postures:  # back to the reference's own frames
        scale = (n_ref_in - 1) / (n_ref - 1)
        if ok:
            corr = np.floor(corr * scale + 0.5).astype(int)
        cost = _to_reference_frames(cost, scale, n_ref_in)
    timings["total"] = time.perf_counter() - t0
    return AlignmentResult(status=dp.status, message=dp.message, correspondence=corr, yaw_deg=yaw_out,
                           translation_m=translation, pivot_m=pivot, frame_cost=dp.frame_cost, mean_cost=dp.mean_cost,
                           cost=cost, timings_s=timings, k=params.k, allow_repeats=params.allow_repeats,
                           open_begin=params.open_begin, open_end=params.open_end, yaw_mean_cost=yaw_mean_cost,
                           size_factor=float(size), size_mean_cost=size_mean_cost,
                           motion_contrast=contrast)


def motion_contrast(cost, correspondence, quantile=90.0):
    """How much of the video's motion the matched reference explains: the mean over video frames t' of
    (the ``quantile`` of d(t', C(t'')) over the other frames t'') - d(t', C(t')).

    Each frame's matched reference frame should fit it better than the reference frames matched to other, different
    frames of the clip. A reference that stands still (or whose one matched phase looks alike) gives ~0 whatever the
    silhouettes' quality; the upper quantile keeps a clip that is mostly still (a long address) above 0."""
    c = np.asarray(correspondence)
    if len(c) < 2:
        return float("nan")
    p = np.asarray(cost)[:, c]
    diag = np.diag(p).copy()
    np.fill_diagonal(p, np.nan)
    p[~np.isfinite(p)] = np.nan
    with warnings.catch_warnings():  # a frame whose other pairs were all pruned has no quantile
        warnings.simplefilter("ignore", RuntimeWarning)
        gain = np.nanpercentile(p, quantile, axis=1) - diag
    gain = gain[np.isfinite(gain)]
    return float(gain.mean()) if len(gain) else float("nan")


def silhouette_motion(masks, max_frames=30, quantile=90.0):
    """How much a clip's silhouettes (N, H, W) bool change: the ``quantile`` of 1 - IoU over the pairs of up to
    ``max_frames`` evenly spaced frames (0: the same silhouette throughout). A clip that hardly moves cannot show
    whether it matches a reference's motion (``motion_contrast`` is ~0 for it whatever the reference)."""
    masks = np.asarray(masks, dtype=bool)
    if len(masks) < 2:
        return float("nan")
    idx = np.unique(np.linspace(0, len(masks) - 1, min(len(masks), max_frames)).round().astype(int))
    flat = masks[idx].reshape(len(idx), -1)
    inter = (flat[:, None] & flat[None]).sum(-1)
    union = (flat[:, None] | flat[None]).sum(-1)
    change = 1.0 - inter / np.maximum(union, 1)
    return float(np.percentile(change[np.triu_indices(len(idx), 1)], quantile))


def _to_reference_frames(cost, scale, n_ref):
    """(n_video, n_work) costs over a resampled reference -> (n_video, n_ref): per reference frame, the least cost
    of the resampled frames that round to it."""
    target = np.floor(np.arange(cost.shape[1]) * scale + 0.5).astype(int)
    out = np.full((cost.shape[0], n_ref), np.inf)
    np.minimum.at(out.T, target, cost.T)
    return out


def _shift_to_world(shift_rc_px, fk, corr, yaw_deg, base_shift, pivot, camera):
    """World translations (parallel to the image plane, at the root's depth) that move a render by the shifts."""
    out = np.zeros((len(corr), 3))
    for i, (t, yaw) in enumerate(zip(corr, yaw_deg)):
        root = (fk.joint_xyz_m[t, 0] - pivot) @ yaw_matrix(np.radians(yaw)).T + pivot + base_shift[i]
        depth = camera.world_to_camera(root)[2]
        if depth <= 0:
            continue
        d_cam = np.array([shift_rc_px[i, 1] * depth / camera.fx_px, shift_rc_px[i, 0] * depth / camera.fy_px, 0.0])
        out[i] = camera.rotation.T @ d_cam
    return out
