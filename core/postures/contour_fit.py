"""Stage 3, after BP: articulated contour fitting at sub-pixel precision (our addition to the paper).

BP and the pixel descent (``core.postures.polish``) score binary masks and move one node (with its subtree
rigidly) at a time: a move that needs several joints at once (the hips shifting over planted feet)
is out of their reach, and pixel-sized steps limit their precision. This fit moves all nodes together
by Levenberg-Marquardt on

    C = w / 2 (mean_a r_a^2 + mean_b r_b^2) / sigma^2 - sum_k log prior(turn_k)
        + 1/2 sum_k |depth_k / depth_stay|^2

* the model's occluding contour: midpoints of mesh edges between a front- and a back-facing triangle
  (as the rasteriser culls them), kept where they lie within ``outline_px`` of the rendered body's
  outline (contours inside the region are hidden, or not in the observation);
* the observed outline: midpoints between 4-neighbour pixel pairs with one pixel in S' and one out
  (``mask_outline``: within half a pixel of the true outline, without bias), normals from the blurred mask;
* r_a: each model contour point to its nearest observed outline point, along that point's normal;
  r_b: each observed outline point to its nearest model contour point, along the same normal (observed
  parts the model does not reach pull it). Pairs farther than ``max_pair_px`` are dropped;
* turn_k: node k's rotation relative to its parent away from the initial posture (BP's prior, ``prior_deg`` and
  ``prior_shape``; the Cauchy shape's residual is the turn scaled to the prior's value, its Jacobian scaled
  alike and held over the step, as in iteratively reweighted least squares);
* depth_k: each segment's turn in depth and about itself away from the fit's input (``depth_stay_deg``).

The Jacobian is analytic (``_Fitter.point_jacobian``). Correspondences are found again at every
iteration. C is a proxy: each accepted iterate is scored by BP's measure (``accept_on``: the d_S of the
posture, or BP's energy d_S / ``similarity_scale`` + prior) after clipping the joints the fit pushed
out of their limits back onto them, and the best-scoring one is returned; the input when none beats it.
Accepting by d_S rather than by the energy, and the fit before the descent: docs/experiments.md.
"""

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial import cKDTree

from .body_tree import NodeCoverage, image_swing, image_swing_axes, prior_energy, prior_log_density, segment_axes
from ..errors import ParameterError
from ..status import FitStatus
from ..imaging.raster import project_points
from ..body.rotations import matrix_to_quat, quat_to_matrix, quat_to_rotvec, rotvec_to_quat
from ..imaging.silhouette import silhouette_distance
from ..body.skeleton import PostureSequence, forward_kinematics


@dataclass(frozen=True)
class ContourFitParams:
    n_iterations: int = 10  # more gained nothing measurable (docs/experiments.md)
    data_weight: float = 50.0  # w: how many independent pixels the outline's mean residual is worth
    sigma_px: float = 1.0  # residual scale of one outline point
    outline_px: float = 1.0  # a contour point farther than this from the rendered outline is hidden
    max_pair_px: float = 8.0  # correspondences farther apart are dropped
    normal_blur_px: float = 1.0  # Gaussian std for the observed outline's normals
    # Std of each segment's turn in depth (about the axis across it and the viewing ray) and about itself, away
    # from the fit's input: the outline hardly sees either (a 36 px bone shortens by 1 px at 14 deg in depth),
    # so without it the fit trades depth for sub-pixel outline gains. Depth is the flips' job.
    depth_stay_deg: float = 3.0
    accept_on: str = "distance"  # keep the fit when it lowers BP's "energy", or only its "distance" d_S
    damping: float = 1e-3  # initial Levenberg-Marquardt damping (relative to the normal matrix diagonal)

    def __post_init__(self):
        if self.n_iterations < 1:
            raise ParameterError(f"`n_iterations` must be >= 1, got {self.n_iterations}.")
        if not (self.data_weight > 0 and self.sigma_px > 0 and self.outline_px > 0 and self.max_pair_px > 0):
            raise ParameterError("`data_weight`, `sigma_px`, `outline_px` and `max_pair_px` must be positive.")
        if self.accept_on not in ("distance", "energy"):
            raise ParameterError(f"`accept_on` must be 'distance' or 'energy', got {self.accept_on!r}.")
        if self.depth_stay_deg < 0:
            raise ParameterError(f"`depth_stay_deg` must be >= 0 (0: no depth term), got {self.depth_stay_deg}.")


def mask_outline(mask):
    """Midpoints between 4-neighbour pixel pairs across the mask's boundary (outside the image counts as
    outside): (N, 2) (col, row) px, with pixel centres at +0.5 as the rasteriser samples them, and (N, 2) unit
    outward normals of the pair."""
    m = np.pad(np.asarray(mask, dtype=bool), 1)
    rh, ch = np.nonzero(m[:, 1:] != m[:, :-1])  # padded (R, C) vs (R, C + 1): original columns C - 1, C
    rv, cv = np.nonzero(m[1:, :] != m[:-1, :])  # padded (R, C) vs (R + 1, C): original rows R - 1, R
    pts = np.concatenate([np.stack([ch, rh - 0.5], axis=1), np.stack([cv - 0.5, rv], axis=1)]).astype(float)
    sh = np.where(m[rh, ch], 1.0, -1.0)  # inside on the lower side: outward points up the axis
    sv = np.where(m[rv, cv], 1.0, -1.0)
    normals = np.concatenate([np.stack([sh, np.zeros_like(sh)], axis=1), np.stack([np.zeros_like(sv), sv], axis=1)])
    return pts, normals


def _smoothed_normals(mask, points, blur_px):
    """Outward unit normals of ``mask`` at ``points`` (N, 2) (col, row), from the gradient of the blurred mask."""
    f = cv2.GaussianBlur(np.asarray(mask, dtype=np.float32), (0, 0), blur_px)
    gy, gx = np.gradient(f)
    # Point (col, row) in pixel-centre units: array index = coordinate - 0.5.
    x, y = points[:, 0] - 0.5, points[:, 1] - 0.5
    h, w = f.shape
    x0 = np.clip(np.floor(x).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, h - 2)
    fx, fy = np.clip(x - x0, 0, 1), np.clip(y - y0, 0, 1)

    def bil(a):
        return ((1 - fx) * (1 - fy) * a[y0, x0] + fx * (1 - fy) * a[y0, x0 + 1] + (1 - fx) * fy * a[y0 + 1, x0]
                + fx * fy * a[y0 + 1, x0 + 1])
    g = -np.stack([bil(gx), bil(gy)], axis=1)  # the mask falls outward
    n = np.linalg.norm(g, axis=1, keepdims=True)
    return g / np.maximum(n, 1e-12)


class _Contours:
    """Per node: its mesh's interior edges and their two triangles (an edge between triangles of one mesh)."""

    def __init__(self, tree):
        self.edges, self.faces = [], []
        for verts, tris in tree.meshes:
            if not len(tris):
                self.edges.append(np.zeros((0, 2), int))
                self.faces.append(np.zeros((0, 2), int))
                continue
            e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
            f = np.tile(np.arange(len(tris)), 3)
            key = np.sort(e, axis=1)
            order = np.lexsort((key[:, 1], key[:, 0]))
            key, f = key[order], f[order]
            same = np.all(key[1:] == key[:-1], axis=1)
            i = np.nonzero(same)[0]
            self.edges.append(key[i])
            self.faces.append(np.stack([f[i], f[i + 1]], axis=1))


def _project_with_jacobian(points, camera):
    """(N, 3) world points -> (N, 2) (col, row) px and (N, 2, 3) d(px)/d(world)."""
    xc = points @ camera.rotation.T + camera.translation_m
    z = xc[:, 2]
    uv = np.stack([camera.fx_px * xc[:, 0] / z + camera.cx_px, camera.fy_px * xc[:, 1] / z + camera.cy_px], axis=1)
    d = np.zeros((len(points), 2, 3))
    d[:, 0, 0] = camera.fx_px / z
    d[:, 0, 2] = -camera.fx_px * xc[:, 0] / z ** 2
    d[:, 1, 1] = camera.fy_px / z
    d[:, 1, 2] = -camera.fy_px * xc[:, 1] / z ** 2
    return uv, d @ camera.rotation


def _skew(v):
    s = np.zeros(v.shape[:-1] + (3, 3))
    s[..., 0, 1], s[..., 0, 2] = -v[..., 2], v[..., 1]
    s[..., 1, 0], s[..., 1, 2] = v[..., 2], -v[..., 0]
    s[..., 2, 0], s[..., 2, 1] = -v[..., 1], v[..., 0]
    return s


class _Fitter:
    def __init__(self, tree, observed, camera, params):
        self.tree, self.camera, self.params = tree, camera, params
        self.contours = _Contours(tree)
        self.obs_pts, _ = mask_outline(observed)
        self.obs_normals = _smoothed_normals(observed, self.obs_pts, params.normal_blur_px)
        self.obs_kd = cKDTree(self.obs_pts) if len(self.obs_pts) else None
        self.stay_axes = None
        self.member = np.zeros((len(tree.nodes), len(tree.nodes)), dtype=bool)  # [k, j]: j in k's subtree
        for k in range(len(tree.nodes)):
            self.member[k, [k] + tree.descendants[k]] = True
        self.rel0 = np.array([(tree.r0[p].T if p >= 0 else np.eye(3)) @ tree.r0[k] for k, p in enumerate(tree.parents)])
        self.last_mask = None  # (est_r, est_x, mask) of the last contour_points call

    def hold_depth(self, est_r, est_x, stay_deg):
        """Hold each segment's depth tilt and twist near their values at (est_r, est_x)."""
        self.input_r = np.array(est_r)
        self.stay_rad = np.radians(stay_deg)
        self.stay_axes = []
        for k in range(len(self.tree.nodes)):
            axes = segment_axes(self.tree, k, est_r, est_x, self.camera.center_world_m)
            self.stay_axes.append(None if axes is None else axes[1:])

    def contour_points(self, est_r, est_x):
        """Visible outline points of the model: (N, 3) world, (N,) node, (N, 2) px."""
        tree, cam = self.tree, self.camera
        pts, nodes = [], []
        for k, (edges, faces) in enumerate(zip(self.contours.edges, self.contours.faces)):
            if not len(edges):
                continue
            v = tree.world_vertices(k, est_r[k], est_x[k])
            uv = project_points(v, cam)[0]
            t = tree.meshes[k][1]
            a, b, c = uv[t[:, 0]], uv[t[:, 1]], uv[t[:, 2]]
            area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
            front = area < 0  # as the rasteriser culls
            sil = front[faces[:, 0]] != front[faces[:, 1]]
            e = edges[sil]
            pts.append(0.5 * (v[e[:, 0]] + v[e[:, 1]]))
            nodes.append(np.full(len(e), k))
        if not pts:
            return np.zeros((0, 3)), np.zeros(0, int), np.zeros((0, 2))
        pts, nodes = np.concatenate(pts), np.concatenate(nodes)
        uv = project_points(pts, cam)[0]
        mask = NodeCoverage(tree, cam).mask(range(len(tree.nodes)), est_r, est_x)
        self.last_mask = (est_r, est_x, mask)
        outline, _ = mask_outline(mask)
        if not len(outline):
            return pts[:0], nodes[:0], uv[:0]
        near, _ = cKDTree(outline).query(uv, distance_upper_bound=self.params.outline_px + 1e-9)
        keep = np.isfinite(near)
        return pts[keep], nodes[keep], uv[keep]

    def point_jacobian(self, points, nodes, est_x):
        """(N, 3, 3 + 3K) d(world point)/d(increment) at zero increment, for points (N, 3) carried by ``nodes``: the
        root's translation moves every point; turning node k by w moves the points of k's subtree by
        w x (point - x_k)."""
        n_nodes = len(self.tree.nodes)
        jac = np.zeros((len(points), 3, 3 + 3 * n_nodes))
        jac[:, :, :3] = np.eye(3)
        for k in range(n_nodes):
            sel = self.member[k][nodes]
            if sel.any():
                jac[sel, :, 3 + 3 * k:6 + 3 * k] = -_skew(points[sel] - est_x[k])
        return jac

    def outline_residuals(self, est_r, est_x, with_jacobian):
        """The outline term alone: residuals (M,) and their Jacobian (M, 3 + 3K) (None without ``with_jacobian``)."""
        p = self.params
        pts, nodes, uv = self.contour_points(est_r, est_x)
        n_par = 3 + 3 * len(self.tree.nodes)
        if not (len(pts) and self.obs_kd is not None):
            return np.zeros(0), (np.zeros((0, n_par)) if with_jacobian else None)
        w = np.sqrt(p.data_weight) / p.sigma_px
        # a: model contour -> nearest observed outline point.
        da, ia = self.obs_kd.query(uv, distance_upper_bound=p.max_pair_px)
        ka = np.nonzero(np.isfinite(da))[0]
        # b: observed outline -> nearest model contour point.
        db, ib = cKDTree(uv).query(self.obs_pts, distance_upper_bound=p.max_pair_px)
        kb = np.nonzero(np.isfinite(db))[0]
        model_idx = np.concatenate([ka, ib[kb]])
        obs_idx = np.concatenate([ia[ka], kb])
        weight = np.concatenate([np.full(len(ka), w / np.sqrt(max(len(ka), 1))),
                                 np.full(len(kb), w / np.sqrt(max(len(kb), 1)))])
        normal = self.obs_normals[obs_idx]
        r = weight * np.einsum("ij,ij->i", normal, uv[model_idx] - self.obs_pts[obs_idx])
        if not with_jacobian:
            return r, None
        x3 = pts[model_idx]
        _, dproj = _project_with_jacobian(x3, self.camera)
        g = weight[:, None] * np.einsum("ij,ijk->ik", normal, dproj)  # d r / d world point
        return r, np.einsum("ij,ijk->ik", g, self.point_jacobian(x3, nodes[model_idx], est_x))

    def depth_residuals(self, est_r):
        """The depth hold (``hold_depth``): residuals (2H,) and their Jacobian (2H, 3 + 3K) over the H held nodes."""
        n_par = 3 + 3 * len(self.tree.nodes)
        held = [k for k, axes in enumerate(self.stay_axes or ()) if axes is not None]
        if not held:
            return np.zeros(0), np.zeros((0, n_par))
        turns = quat_to_rotvec(matrix_to_quat(est_r[held] @ np.transpose(self.input_r[held], (0, 2, 1))))
        sr, sj = [], []
        for k, turn in zip(held, turns):
            axes = self.stay_axes[k]
            sr.append(axes @ turn / self.stay_rad)
            j = np.zeros((2, n_par))
            # its world turn: the sum of its ancestors' (first order)
            for a in np.nonzero(self.member[:, k])[0]:
                j[:, 3 + 3 * a:6 + 3 * a] = axes / self.stay_rad
            sj.append(j)
        return np.concatenate(sr), np.vstack(sj)

    def residuals(self, est_r, est_x, prior_rad, prior_shape, with_jacobian, image=None):
        n_nodes = len(self.tree.nodes)
        n_par = 3 + 3 * n_nodes
        r_out, j_out = self.outline_residuals(est_r, est_x, with_jacobian)
        rows, jac = [r_out], [j_out]
        # Prior on each node's turn relative to its parent, away from the initial posture.
        tree = self.tree
        parent_r = np.array([est_r[p] if p >= 0 else np.eye(3) for p in tree.parents])
        lin = np.einsum("kji,kjl->kil", self.rel0, np.transpose(parent_r, (0, 2, 1)))  # rel0^T parent^T
        pr = quat_to_rotvec(matrix_to_quat(lin @ est_r)) / prior_rad  # (K, 3)
        # With ``image``, the turn in world axes weighted (``body_tree.image_swing_axes``): as the joint-frame turn
        # tau is rel0^T rel, the world turn is parent rel0 tau = lin^T tau, and its Jacobian the weighting rows.
        swing = [image_swing_axes(tree, k, est_r, image) for k in range(n_nodes)]
        dpr = [lin[k] if a is None else a for k, a in enumerate(swing)]
        pr = np.array([v if a is None else a @ lin[k].T @ v for k, (v, a) in enumerate(zip(pr, swing))])
        # Each node's residual is scaled to the squared norm -2 log prior (1 for the Gaussian prior); its Jacobian
        # takes the same factor, held fixed over the step (as in IRLS).
        u = np.linalg.norm(pr, axis=1)
        factor = np.where(u > 1e-12, np.sqrt(-2 * prior_log_density(u, 1.0, prior_shape)) / np.maximum(u, 1e-12), 1.0)
        pr = (pr * factor[:, None]).ravel()
        pj = np.zeros((3 * n_nodes, n_par))
        for k in range(n_nodes):
            pj[3 * k:3 * k + 3, 3 + 3 * k:6 + 3 * k] = factor[k] * dpr[k] / prior_rad
        rows.append(pr)
        jac.append(pj)
        if self.stay_axes is not None:
            rd, jd = self.depth_residuals(est_r)
            rows.append(rd)
            jac.append(jd)
        r = np.concatenate(rows)
        return r, (np.vstack(jac) if with_jacobian else None)

    def apply(self, est_r, est_x, delta):
        """The posture after the increment: root translation delta[:3], node turns delta[3:] (world frame,
        each about its own joint, carrying its subtree)."""
        tree = self.tree
        n = len(tree.nodes)
        turns = quat_to_matrix(rotvec_to_quat(delta[3:].reshape(n, 3)))
        acc = np.zeros((n, 3, 3))
        new_r, new_x = np.zeros_like(est_r), np.zeros_like(est_x)
        for k in range(n):
            p = tree.parents[k]
            if p < 0:
                acc[k] = turns[k]
                new_x[k] = est_x[k] + delta[:3]
            else:
                acc[k] = acc[p] @ turns[k]
                new_x[k] = new_x[p] + acc[p] @ (est_x[k] - est_x[p])
            new_r[k] = acc[k] @ est_r[k]
        return new_r, new_x


@dataclass(kw_only=True)
class ContourFitResult:
    posture: object  # PostureSequence, one frame: the fit, or the input when status is not "ok"
    status: FitStatus
    message: str
    start_distance: float  # d_S of the input
    final_distance: float  # d_S of ``posture``
    start_energy: float  # BP's energy, d_S / similarity_scale + prior
    final_energy: float
    iterations: int

    def __post_init__(self):
        self.status = FitStatus(self.status)  # also checks it


def contour_fit(tree, posture, observed, camera, bp_params, limits, params=ContourFitParams()):
    """Fit ``posture`` (one frame) to the outline of ``observed``: a ContourFitResult. The input comes back
    unchanged when no iterate lowers BP's measure (``accept_on``). Joints the fit pushes outside their limits are
    clipped back onto them.
    """
    observed = np.asarray(observed, dtype=bool)
    fk = forward_kinematics(tree.skeleton, posture)
    est_r = np.array(fk.rotation_matrices[0, list(tree.nodes)])
    est_x = np.array(fk.joint_xyz_m[0, list(tree.nodes)])
    prior_rad = np.radians(bp_params.prior_deg)
    fitter = _Fitter(tree, observed, camera, params)
    if params.depth_stay_deg > 0:
        fitter.hold_depth(est_r, est_x, params.depth_stay_deg)

    def bp_energy(r, x):
        last = fitter.last_mask
        mask = (last[2] if last is not None and last[0] is r and last[1] is x else
                NodeCoverage(tree, camera).mask(range(len(tree.nodes)), r, x))
        d = silhouette_distance(mask, observed, bp_params.distance)
        prior = prior_energy(tree, r, prior_rad, bp_params.prior_shape, image_swing(bp_params, x, camera))
        return d / bp_params.similarity_scale + prior, d

    v_in = limits.violation_deg(posture.local_rotations_wxyz)[0]

    def admissible(r, x):
        """The fitted nodes as a posture within the limits the input kept: (posture, score, energy, d_S)."""
        fitted = tree.posture(r, x)
        local = fitted.local_rotations_wxyz
        newly = limits.violation_deg(local)[0] > v_in + 1e-3
        if newly.any():  # clip only the joints the fit pushed out; the input's own violations stay
            local = np.array(local)
            local[0, newly] = limits.project(local)[0, newly]
            fitted = PostureSequence(fitted.root_translation_m, local, fitted.fps, fitted.start_frame)
            fk = forward_kinematics(tree.skeleton, fitted)
            r, x = fk.rotation_matrices[0, list(tree.nodes)], fk.joint_xyz_m[0, list(tree.nodes)]
        e, d = bp_energy(r, x)
        return fitted, (e if params.accept_on == "energy" else d), e, d

    e_in, d_in = bp_energy(est_r, est_x)
    best = (posture, e_in if params.accept_on == "energy" else d_in, e_in, d_in)
    r_cur, x_cur = est_r, est_x
    res, jac = fitter.residuals(r_cur, x_cur, prior_rad, bp_params.prior_shape, True,
                                image_swing(bp_params, x_cur, camera))
    cost = 0.5 * res @ res
    # Ours, not least_squares: its 'lm' 0.2 deg worse, 1.35-1.65x slower; 'trf' 10-20x slower (docs/experiments.md).
    lam = params.damping
    it = -1
    for it in range(params.n_iterations):
        h = jac.T @ jac
        g = jac.T @ res
        diag = np.diag(h).copy()
        diag[diag <= 0] = 1.0
        # The damped normal matrix is symmetric positive definite: Cholesky. numpy's solve (LU) spun its BLAS
        # threads for 20-60 ms per 66 x 66 system with stage 3's workers on both cores; this takes 0.05 ms.
        try:
            delta = -cho_solve(cho_factor(h + lam * np.diag(diag), check_finite=False), g, check_finite=False)
        except np.linalg.LinAlgError:
            break
        r_new, x_new = fitter.apply(r_cur, x_cur, delta)
        res_new, jac_new = fitter.residuals(r_new, x_new, prior_rad, bp_params.prior_shape, True,
                                           image_swing(bp_params, x_new, camera))
        cost_new = 0.5 * res_new @ res_new
        if cost_new < cost:
            r_cur, x_cur, res, jac, cost = r_new, x_new, res_new, jac_new, cost_new
            lam = max(lam / 3, 1e-6)
            # The fit's cost is a proxy: keep the iterate that scores best by BP's own measure.
            trial = admissible(r_cur, x_cur)
            if trial[1] < best[1]:
                best = trial
            if np.abs(delta).max() < 1e-5:
                break
        else:
            lam *= 4
            if lam > 1e4:
                break
    fitted, _, e_out, d_out = best
    if fitted is posture:
        return ContourFitResult(posture=posture, status=FitStatus.NOT_BETTER,
                                message=f"no iterate lowered BP's {params.accept_on} (energy {e_in:.2f}, d_S "
                                        f"{d_in:.3f}); kept the input",
                                start_distance=d_in, final_distance=d_in, start_energy=e_in, final_energy=e_in,
                                iterations=it + 1)
    return ContourFitResult(posture=fitted, status=FitStatus.OK,
                            message=f"energy {e_in:.2f} -> {e_out:.2f}, d_S {d_in:.3f} -> {d_out:.3f}",
                            start_distance=d_in, final_distance=d_out, start_energy=e_in, final_energy=e_out,
                            iterations=it + 1)
