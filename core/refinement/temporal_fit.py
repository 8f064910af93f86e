"""After stage 4: the performer's deviation from the expert fitted to the outlines of all video frames at once
(our addition to the paper; off unless ``RegistrationParams.temporal_fit`` is set).

Stage 3 fits each frame alone, so what one view does not show (a limb's depth, a knee along the leg's outline)
stays at the expert's, and each frame keeps its own particle noise. A coaching fault is a change of joint angles
held over tens of frames while the body turns in front of the camera: the same deviation, seen from changing
directions. This fit moves every frame's posture together by Levenberg-Marquardt on

    sum_t [ w / 2 (outline residuals of frame t)^2 / sigma^2 - sum_k log prior(dev_tk) ]
        + 1/2 sum_t sum_k |D dev_tk / smooth|^2 + 1/2 sum_t |D off_t / smooth_m|^2

* the outline term of ``core.postures.contour_fit`` (the model's occluding contour against the mask's outline,
  both ways), per frame;
* dev_tk: node k's turn relative to its parent away from the expert's (the reference at the refined C, under
  T) as a rotation vector, with BP's prior on it (``BPParams.prior_deg``, ``prior_shape``);
* D: the first or second difference over consecutive video frames (``order``); off_t the root's offset from
  the expert's root. The second difference lets a deviation ramp up and down freely and costs its zig-zags;
* the Jacobians are those of the per-frame fit (a node's turn carries its subtree, so its relative rotation
  depends on its own turn alone); the normal matrix is block-banded over the frames and solved sparse.

Each accepted iterate lowers the proxy cost above; as in the per-frame fit, the cost is a proxy, so by default the
accepted iterate (the input included) with the lowest mean d_S over the frames is returned (``accept_on``), and each
frame whose d_S it raises keeps its input (``frame_guard``): no frame's match is made worse. Every frame's joints the
fit pushed out of their limits are clipped back.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from ..body.rotations import matrix_to_quat, quat_to_rotvec
from ..body.skeleton import PostureSequence, forward_kinematics
from ..errors import ParameterError
from ..imaging.silhouette import silhouette_distance
from ..postures.body_tree import BodyTree, NodeCoverage, prior_log_density
from ..postures.contour_fit import ContourFitParams, _Fitter


@dataclass(frozen=True)
class TemporalFitParams:
    n_iterations: int = 8
    order: int = 2  # 1: the deviation's change per frame costs; 2: its change of rate (ramps are free)
    smooth_deg: float = 2.0  # std of the deviation's D per frame (per frame^order) at ``rate_hz``
    # At another frame rate f the std becomes smooth_deg (rate_hz / f)^(order - 1/2): a deviation's smoothing cost per
    # second stays the same (D ~ derivative / f^order, f terms a second)
    rate_hz: float = 30.0
    smooth_m: float = 0.01  # the same for the root's offset
    # Std of each segment's turn in depth and about itself away from the input (``contour_fit``'s hold); 0: none.
    # Held over time the depth is seen from the turning body, and a hold only kept the expert's (docs/experiments.md)
    depth_stay_deg: float = 0.0
    # The prior's width on the deviation (None: BP's ``prior_deg``); twice BP's, as the frames hold each other
    prior_deg: float | None = 20.0
    contour: ContourFitParams = ContourFitParams()  # the outline term's weight, scale and reach (not its hold)
    damping: float = 1e-3
    # "distance": of the accepted iterates (the input included) the one with the lowest mean d_S over the frames is
    # returned, as the per-frame fit keeps its best by d_S; "proxy": the last, by the cost above alone
    accept_on: str = "distance"
    # With "distance": each frame whose d_S the kept iterate raises keeps its input (by the clip's mean alone, a still
    # address fitted at d_S 0.05 went to 0.085 and 1.3 -> 6 deg off the truth, for gains elsewhere; each frame's own
    # best iterate instead picked d_S noise on segmented masks: docs/experiments.md)
    frame_guard: bool = True

    def __post_init__(self):
        if self.n_iterations < 1:
            raise ParameterError(f"`n_iterations` must be >= 1, got {self.n_iterations}.")
        if self.order not in (1, 2):
            raise ParameterError(f"`order` must be 1 or 2, got {self.order}.")
        if self.depth_stay_deg < 0:
            raise ParameterError(f"`depth_stay_deg` must be >= 0 (0: no hold), got {self.depth_stay_deg}.")
        if self.accept_on not in ("distance", "proxy"):
            raise ParameterError(f"`accept_on` must be 'distance' or 'proxy', got {self.accept_on!r}.")
        if self.prior_deg is not None and not self.prior_deg > 0:
            raise ParameterError(f"`prior_deg` must be positive or None, got {self.prior_deg}.")
        if not (self.smooth_deg > 0 and self.smooth_m > 0 and self.rate_hz > 0):
            raise ParameterError("`smooth_deg`, `smooth_m` and `rate_hz` must be positive.")


@dataclass(kw_only=True)
class TemporalFitResult:
    performer: PostureSequence
    start_distance: np.ndarray  # (F,) d_S of each frame's input
    final_distance: np.ndarray  # (F,) d_S of each frame's result
    start_cost: float
    final_cost: float
    iterations: int
    kept_iteration: int  # 0: the input came back
    message: str


def _node_frames(tree, posture):
    fk = forward_kinematics(tree.skeleton, posture)
    return np.array(fk.rotation_matrices[0, list(tree.nodes)]), np.array(fk.joint_xyz_m[0, list(tree.nodes)])


def _relative(tree, r):
    parent = np.array([r[p] if p >= 0 else np.eye(3) for p in tree.parents])
    return np.transpose(parent, (0, 2, 1)) @ r, parent


class _Frame:
    """One video frame: its tree (meshes posed at the input), outline fitter, and the expert's relative
    rotations and root there."""

    def __init__(self, skeleton, body, posture, expert, mask, camera, params, joints):
        self.tree = BodyTree(skeleton, body, posture, joints)
        self.fitter = _Fitter(self.tree, np.asarray(mask, dtype=bool), camera, params.contour)
        self.mask = np.asarray(mask, dtype=bool)
        self.camera = camera
        ref_r, ref_x = _node_frames(self.tree, expert)
        self.ref_rel, _ = _relative(self.tree, ref_r)
        self.ref_root = ref_x[0]
        self.r, self.x = _node_frames(self.tree, posture)
        if params.depth_stay_deg > 0:
            self.fitter.hold_depth(self.r, self.x, params.depth_stay_deg)

    def deviation(self, r):
        """(K, 3) rotation vectors of each node's relative rotation away from the expert's, and (K, 3, 3) their
        Jacobians with respect to the node's own turn (world axes)."""
        rel, parent = _relative(self.tree, r)
        lin = np.transpose(self.ref_rel, (0, 2, 1)) @ np.transpose(parent, (0, 2, 1))  # ref_rel^T parent^T
        return quat_to_rotvec(matrix_to_quat(np.transpose(self.ref_rel, (0, 2, 1)) @ rel)), lin

    def distance(self, r, x, bp_params):
        last = self.fitter.last_mask  # the outline's render of the same state, when it was the last one
        mask = (last[2] if last is not None and last[0] is r and last[1] is x else
                NodeCoverage(self.tree, self.camera).mask(range(len(self.tree.nodes)), r, x))
        return silhouette_distance(mask, self.mask, bp_params.distance)


def _terms(frames, states, bp_params, params):
    """Per frame: (residuals, Jacobian) of the outline and the prior; and the deviations with their Jacobians."""
    prior_rad = np.radians(bp_params.prior_deg if params.prior_deg is None else params.prior_deg)
    out = []
    for f, (r, x) in zip(frames, states):
        ro, jo = f.fitter.outline_residuals(r, x, True)
        dev, lin = f.deviation(r)
        k = len(dev)
        u = np.linalg.norm(dev, axis=1) / prior_rad
        factor = np.where(u > 1e-12, np.sqrt(-2 * prior_log_density(u, 1.0, bp_params.prior_shape))
                          / np.maximum(u, 1e-12), 1.0)
        rp = (dev / prior_rad * factor[:, None]).ravel()
        jp = np.zeros((3 * k, 3 + 3 * k))
        for i in range(k):
            jp[3 * i:3 * i + 3, 3 + 3 * i:6 + 3 * i] = factor[i] * lin[i] / prior_rad
        rd, jd = f.fitter.depth_residuals(r)
        out.append((np.concatenate([ro, rp, rd]), np.vstack([jo, jp, jd]), dev, lin, x[0] - f.ref_root))
    return out


def _difference_weights(order):
    return np.array([1.0, -1.0]) if order == 1 else np.array([1.0, -2.0, 1.0])


def _windows(frame_index, order):
    """The first frames of the difference windows: only runs of consecutive video frames are coupled (a frame
    left out, e.g. with no person, is a gap the deviation may change across)."""
    m = len(_difference_weights(order))
    idx = np.asarray(frame_index)
    return [t0 for t0 in range(len(idx) - m + 1) if idx[t0 + m - 1] - idx[t0] == m - 1]


def _assemble(terms, params, scale=1.0, windows=None):
    """Cost, gradient and (sparse) normal matrix of the whole clip (the temporal stds times ``scale``), the
    differences over ``windows`` (None: every run of consecutive terms)."""
    n = len(terms)
    n_par = terms[0][1].shape[1]
    k = (n_par - 3) // 3
    cost = 0.0
    grad = np.zeros(n * n_par)
    blocks = {}

    def add(i, j, m):
        blocks[(i, j)] = blocks[(i, j)] + m if (i, j) in blocks else m

    for t, (res, jac, _, _, _) in enumerate(terms):
        cost += 0.5 * res @ res
        grad[t * n_par:(t + 1) * n_par] += jac.T @ res
        add(t, t, jac.T @ jac)
    wts = _difference_weights(params.order)
    s_rad, s_m = np.radians(params.smooth_deg) * scale, params.smooth_m * scale
    for t0 in (range(n - len(wts) + 1) if windows is None else windows):
        idx = range(t0, t0 + len(wts))
        # The deviations' difference, per node, and the root offset's.
        d_dev = sum(w * terms[t][2] for w, t in zip(wts, idx)) / s_rad  # (K, 3)
        d_off = sum(w * terms[t][4] for w, t in zip(wts, idx)) / s_m  # (3,)
        cost += 0.5 * (np.sum(d_dev ** 2) + d_off @ d_off)
        jt = {}
        for w, t in zip(wts, idx):
            j = np.zeros((3 * k + 3, n_par))
            j[:3, :3] = w * np.eye(3) / s_m
            for i in range(k):
                j[3 + 3 * i:6 + 3 * i, 3 + 3 * i:6 + 3 * i] = w * terms[t][3][i] / s_rad
            jt[t] = j
        r = np.concatenate([d_off, d_dev.ravel()])
        for t in idx:
            grad[t * n_par:(t + 1) * n_par] += jt[t].T @ r
            for u in idx:
                add(t, u, jt[t].T @ jt[u])
    rows, cols, vals = [], [], []
    base = np.arange(n_par)
    for (i, j), m in blocks.items():
        rr, cc = np.meshgrid(base + i * n_par, base + j * n_par, indexing="ij")
        rows.append(rr.ravel())
        cols.append(cc.ravel())
        vals.append(m.ravel())
    h = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n * n_par, n * n_par))
    return cost, grad, h


def temporal_fit(skeleton, body, performer, expert, masks, camera, bp_params, limits, params=TemporalFitParams(),
                 video_fps=None, frame_index=None):
    """``performer`` (F frames, in the camera's world) fitted to ``masks`` (F, H, W) with its deviation from
    ``expert`` (F frames: the reference at C under T) smooth over the frames: a TemporalFitResult. ``video_fps``:
    the frames' rate (None: ``params.rate_hz``). ``frame_index`` (F,): each frame's video frame number, increasing;
    frames are coupled only to their consecutive neighbours (None: the F frames are consecutive)."""
    n = performer.n_frames
    if expert.n_frames != n or len(masks) != n:
        raise ParameterError(f"`performer` has {n} frames, `expert` {expert.n_frames}, `masks` {len(masks)}.")
    frame_index = np.arange(n) if frame_index is None else np.asarray(frame_index)
    if frame_index.shape != (n,) or np.any(np.diff(frame_index) <= 0):
        raise ParameterError(f"`frame_index` must be {n} increasing video frame numbers, got {frame_index!r}.")
    windows = _windows(frame_index, params.order)
    frames = [_Frame(skeleton, body, performer.select([t]), expert.select([t]), masks[t], camera, params,
                     bp_params.joints) for t in range(n)]
    states = [(f.r, f.x) for f in frames]
    d_start = np.array([f.distance(r, x, bp_params) for f, (r, x) in zip(frames, states)])
    if not windows:
        return TemporalFitResult(performer=performer, start_distance=d_start, final_distance=d_start,
                                 start_cost=np.nan, final_cost=np.nan, iterations=0, kept_iteration=0,
                                 message=f"{n} frames, no {len(_difference_weights(params.order))} consecutive: too "
                                         "few to fit over time; kept the input")
    rate = params.rate_hz if video_fps is None else float(video_fps)
    if not (np.isfinite(rate) and rate > 0):
        raise ParameterError(f"`video_fps` must be positive, got {video_fps}.")
    scale = (params.rate_hz / rate) ** (params.order - 0.5)
    cost, grad, h = _assemble(_terms(frames, states, bp_params, params), params, scale, windows)
    start_cost = cost
    best = (d_start.mean(), states, cost, 0, d_start)
    lam = params.damping
    it = -1
    for it in range(params.n_iterations):
        diag = h.diagonal().copy()
        diag[diag <= 0] = 1.0
        delta = -spsolve((h + sp.diags(lam * diag)).tocsc(), grad)
        if not np.all(np.isfinite(delta)):
            break
        n_par = len(delta) // n
        trial = [f.fitter.apply(r, x, delta[t * n_par:(t + 1) * n_par])
                 for t, (f, (r, x)) in enumerate(zip(frames, states))]
        cost_new, grad_new, h_new = _assemble(_terms(frames, trial, bp_params, params), params, scale, windows)
        if cost_new < cost:
            states, cost, grad, h = trial, cost_new, grad_new, h_new
            lam = max(lam / 3, 1e-6)
            if params.accept_on == "proxy":
                best = (np.nan, states, cost, it + 1, None)
            else:
                d_frames = np.array([f.distance(r, x, bp_params) for f, (r, x) in zip(frames, states)])
                if d_frames.mean() < best[0]:
                    best = (d_frames.mean(), states, cost, it + 1, d_frames)
            if np.abs(delta).max() < 1e-5:
                break
        else:
            lam *= 4
            if lam > 1e4:
                break
    _, states, cost, kept, d_kept = best
    # frames whose match the kept iterate makes worse keep their input
    from_input = (d_kept > d_start) if (kept and params.frame_guard and d_kept is not None) else np.full(n, not kept)
    postures = []
    for t, (f, (r, x)) in enumerate(zip(frames, states)):
        if from_input[t]:
            postures.append(performer.select([t]))
            continue
        fitted = f.tree.posture(r, x)
        local = np.array(fitted.local_rotations_wxyz)
        # only the joints the fit pushed out: the input's own violations stay, as in the per-frame fit
        out = limits.violation_deg(local)[0] > limits.violation_deg(performer.local_rotations_wxyz[t:t + 1])[0] + 1e-3
        local[0, out] = limits.project(local)[0, out]
        postures.append(PostureSequence(fitted.root_translation_m, local, performer.fps, 0))
    if kept == 0:
        return TemporalFitResult(performer=performer, start_distance=d_start, final_distance=d_start,
                                 start_cost=start_cost, final_cost=start_cost, iterations=it + 1, kept_iteration=0,
                                 message=f"no iterate lowered the mean d_S ({d_start.mean():.3f}); kept the input")
    result = PostureSequence(np.concatenate([p.root_translation_m for p in postures]),
                             np.concatenate([p.local_rotations_wxyz for p in postures]), performer.fps,
                             performer.start_frame)
    d_final = np.array([f.distance(*_node_frames(f.tree, p), bp_params) for f, p in zip(frames, postures)])
    return TemporalFitResult(performer=result, start_distance=d_start, final_distance=d_final, start_cost=start_cost,
                             final_cost=cost, iterations=it + 1, kept_iteration=kept,
                             message=f"cost {start_cost:.1f} -> {cost:.1f}, mean d_S {d_start.mean():.3f} -> "
                                     f"{d_final.mean():.3f}" + (f", {int(from_input.sum())} of {n} frames kept as they "
                                                                "were" if from_input.any() else ""))
