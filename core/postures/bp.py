"""Stage 3: nonparametric belief propagation over body parts (paper section 6, eq. 7-8).

The graph is a tree of BP nodes (``body_tree.BodyTree``): a chosen subset of skeleton joints (``CMU_BP_JOINTS``);
every other joint moves rigidly with its nearest BP ancestor, keeping its local rotation of
the initial posture, and its body parts become part of that node's mesh. A node's pose b_i
is a world rotation R_i and the world position x_i of its joint, held as P weighted particles.

* phi(b_i, S') = exp(-d_S(S, S') / ``similarity_scale``): node i rendered at b_i together with
  every other node at its current estimate (its highest-weight particle), against the
  observed body region S' (``silhouette.PartSampleScorer``, vectorised over particles). Node i
  carries its subtree: its descendants keep their estimated poses relative to it (scored alone,
  a limb whose children stay put hardly changes d_S, so it never moves). The scale sharpens the
  paper's exp(-d_S): d_S differences between particles are ~0.01-0.1.
* psi(b_p, b_c) = J(b_p, b_c) exp(-|x_c - (x_p + R_p o_c)|^2 / sigma^2), o_c the child's joint
  offset in the parent node's frame, J = 1 when the child's local rotation is within the joint
  limits and ``limit_penalty`` (a) otherwise.
* Messages m_ji(b_i) = sum_l w_{j\\i}^l psi(b_j^l, b_i), with w_{j\\i} j's belief weights
  divided by the message it got from i (Monte Carlo evaluation of eq. 8, as in PAMPAS).
* Beliefs p(b_i | S') ~ phi(b_i) prod_j m_ji(b_i) (eq. 7) on resampled particles. Proposal:
  orientations resampled from the belief and turned by Gaussian noise; positions half at the
  parent estimate's prediction x_p + R_p o_c, half from the node's own belief, plus noise of
  ``position_noise_fraction`` sigma (0 by default: with noise, parts fitted the silhouette apart
  from each other and the connected candidates lost that fit). The root: its belief plus noise.
* A prior (``prior_deg``, ``prior_shape``) on each node's turn, relative to its parent, away from
  the initial posture: our addition; without it unobserved parts (feet seen end-on, twists,
  depth) drift with the proposal noise. Cauchy by default: near the start it is the Gaussian of the same
  width, far from it it costs little, so a part the silhouette clearly shows elsewhere (an arm held out
  50 deg from the reference's) can go there, where the Gaussian held it back.
* The current estimate stays among the particles of the next proposal (so d_S of the estimate
  cannot be lost by resampling noise).
* Annealing: rotation noise, position noise, sigma and a decrease geometrically from their
  start to their end value over the iterations; so does the similarity scale (our addition,
  ``similarity_scale`` -> ``similarity_scale_end``): loose while the particles search, sharp at the end.
* After the iterations, ``contour_fit`` (``core.postures.contour_fit``, our addition) fits all nodes at once to
  the observed outline at sub-pixel precision, kept where it lowers d_S.
* Optionally (``sweep``, off by default) whole limbs swept in the image plane on a grid, before BP or before the
  contour fit (``core.postures.sweep``, our addition).
* Then ``polish`` (``core.postures.polish``, our addition) descends from the estimate on the
  same unary energy, node by node, with shrinking steps: the estimate's fit is otherwise limited by
  the particle spacing (measured gain: docs/experiments.md). ``polish=None`` turns it off.
Initialisation from the reference posture at C(t') with T_t' (``initial``), so errors do not
accumulate over time. Deterministic for a seed. ``n_starts`` > 1 runs all of the above that many times with
different seeds and keeps the run whose final d_S is lowest (our addition: the time for accuracy; from +-20 deg
starts BP ends in a local minimum that another seed may avoid).
"""

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ParameterError
from ..status import BPStatus
from ..body.joint_limits import cmu_default_limits
from .body_tree import (CMU_BP_JOINTS, PRIOR_SHAPES, BodyTree, NodeCoverage, image_swing, prior_energy,
                        segment_axes, turn_log_prior)
from .contour_fit import ContourFitParams, contour_fit
from .polish import PolishParams, polish
from .sweep import LimbSweepParams, limb_sweep
from ..body.rotations import quat_to_matrix, rotvec_to_quat
from ..imaging.silhouette import PartSampleScorer, SilhouetteDistanceParams, silhouette_distance
from ..body.skeleton import PostureSequence, forward_kinematics

@dataclass(frozen=True)
class BPParams:
    # 20 x 20 over 40 x 10 (same renders): 16.4 vs 18.4 deg best candidate on 30 golf protocol images (no descent).
    # With the descent (2 sweeps), best candidate on 20 golf + 20 baseball images at 160x120, by iterations:
    # 20: 16.17 / 16.95 deg; 18: 15.81 / 16.74; 16: 17.06 / 17.39; 14: 15.82 / 16.94 (differences of ~0.5 deg are
    # seed noise here). With the contour fit (30 golf images): 18 iterations 14.6 deg, 2.14 s per frame; 16: 14.3,
    # 1.88 s; 14: 15.1, 1.71 s. On all 220 images 16 iterations took 1.93 / 2.01 s in one run and 2.15 / 2.02 in
    # another (the machine's speed varies by ~10%): 14 keeps stage 3 under 2 s per frame with a margin.
    n_particles: int = 20
    n_iterations: int = 14
    rotation_noise_deg: tuple = (20.0, 2.0)  # (first, last iteration), std of the proposal turn
    root_position_noise_m: tuple = (0.03, 0.005)
    sigma_m: tuple = (0.08, 0.01)  # joint-connection tolerance
    limit_penalty: tuple = (0.5, 0.05)  # a, the factor outside the joint limits
    # A sharper scale gained a few tenths of a degree for 8% more time (docs/experiments.md).
    similarity_scale: float = 0.02
    # BP's scale goes geometrically from ``similarity_scale`` to this (None: constant); off: annealed, the
    # performer cases' candidates lost the prior's pull (docs/experiments.md).
    similarity_scale_end: float | None = None
    prior_deg: float = 10.0
    # body_tree.PRIOR_SHAPES; Cauchy lets a part the silhouette clearly shows elsewhere go there
    # (measurements: docs/experiments.md).
    prior_shape: str = "cauchy"
    # The prior on a segment's swing in the image is this many times wider than on its turns in depth and
    # about itself, which one view hardly sees (1: the same prior on every turn).
    prior_image_factor: float = 1.0
    position_noise_fraction: float = 0.0  # child joint proposal noise (fraction of sigma); > 0 let parts fit apart
    # Segment nodes' turn noise, as factors of rotation_noise_deg about (the viewing ray through the joint, the
    # axis across the segment and the ray, the segment itself): in-image swing is what the silhouette
    # sees, twist it hardly sees (and a twist swings the children's directions).
    segment_noise_factors: tuple = (1.5, 1.0, 0.1)
    joints: tuple = CMU_BP_JOINTS
    distance: SilhouetteDistanceParams = field(default_factory=SilhouetteDistanceParams)
    # The descent after BP (None: off); steps and sweeps: docs/experiments.md.
    polish: PolishParams | None = field(default_factory=PolishParams)
    # The contour fit, before the descent (None: off); it gains more than the descent alone (docs/experiments.md).
    contour_fit: ContourFitParams | None = field(default_factory=ContourFitParams)
    # Independent runs (seeds ``seed``, ``seed`` + START_SEED_STEP, ...), the one whose final d_S is lowest kept:
    # n_starts times the time; 1 keeps stage 3 within 2 s per frame (docs/experiments.md).
    n_starts: int = 1
    # The limbs swept in the image plane (``core.postures.sweep``; None: off), before BP or before the contour fit.
    # Off: no setting raised the fault shares without worsening the clean clip's posture (docs/experiments.md).
    sweep: LimbSweepParams | None = None
    seed: int = 0

    def __post_init__(self):
        if self.n_particles < 2 or self.n_iterations < 1:
            raise ParameterError("`n_particles` must be >= 2 and `n_iterations` >= 1.")
        if not self.prior_image_factor >= 1.0:
            raise ParameterError(f"`prior_image_factor` must be >= 1, got {self.prior_image_factor}.")
        if self.n_starts < 1:
            raise ParameterError(f"`n_starts` must be >= 1, got {self.n_starts}.")
        if not self.similarity_scale > 0:
            raise ParameterError(f"`similarity_scale` must be positive, got {self.similarity_scale}.")
        if self.prior_shape not in PRIOR_SHAPES:
            raise ParameterError(f"`prior_shape` must be one of {PRIOR_SHAPES}, got {self.prior_shape!r}.")
        if self.similarity_scale_end is not None and not self.similarity_scale_end > 0:
            raise ParameterError(f"`similarity_scale_end` must be positive or None, got {self.similarity_scale_end}.")

    def schedule(self, name, it):
        return self.schedule_between(*getattr(self, name), it)

    def schedule_between(self, start, end, it):
        u = it / max(self.n_iterations - 1, 1)
        return float(start * (end / start) ** u) if start > 0 and end > 0 else float(start + (end - start) * u)


@dataclass(kw_only=True)
class BPResult:
    status: BPStatus
    message: str
    nodes: tuple  # skeleton joint index per BP node
    parents: np.ndarray  # BP-node index of each node's parent, -1 for the root
    rotations: list  # per node (P, 3, 3) particle world rotations
    positions: list  # per node (P, 3) particle joint positions, m
    weights: list  # per node (P,)
    estimate: PostureSequence  # one frame: every node at its highest-weight particle, best iteration by d_S
    spread_deg: np.ndarray  # per node: weighted angular spread of its particles (how ambiguous it is)
    history: list = field(default_factory=list)  # per iteration: d_S of the estimate
    estimate_rotations: np.ndarray = None  # (K, 3, 3) node world rotations of ``estimate``
    estimate_positions: np.ndarray = None  # (K, 3) node joint positions of ``estimate``, m
    start_distance: float = None  # d_S of the initial posture
    final_distance: float = None  # d_S of ``estimate`` (after the descent when ``polish`` is on)

    def __post_init__(self):
        self.status = BPStatus(self.status)  # also checks it


def _spread_deg(rotations, weights, mean):
    rel = np.einsum("ji,pjk->pik", mean, rotations)
    angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
    return float(np.degrees(np.sqrt((weights * angle ** 2).sum())))


def _random_turns(rng, n, sigma_rad, axes=None, factors=(1.0, 1.0, 1.0)):
    """n random turns: isotropic, or with std ``sigma_rad * factors`` about the three ``axes`` rows."""
    coeff = rng.normal(scale=sigma_rad, size=(n, 3))
    if axes is not None:
        coeff = (coeff * np.asarray(factors)) @ axes
    return quat_to_matrix(rotvec_to_quat(coeff))


def posture_energy(tree, posture, observed, camera, params=BPParams()):
    """Stage 3's energy of one posture (a one-frame ``PostureSequence``) against ``observed``: d_S / similarity_scale
    + the prior's -log (centred on ``tree``'s initial posture), what BP, the contour fit and the descent lower.
    Returns (energy, d_S, prior term)."""
    fk = forward_kinematics(tree.skeleton, posture)
    est_r = fk.rotation_matrices[0, list(tree.nodes)]
    est_x = fk.joint_xyz_m[0, list(tree.nodes)]
    d = silhouette_distance(NodeCoverage(tree, camera).mask(range(len(tree.nodes)), est_r, est_x),
                            np.asarray(observed, dtype=bool), params.distance)
    prior = prior_energy(tree, est_r, np.radians(params.prior_deg), params.prior_shape,
                         image_swing(params, est_x, camera))
    return d / params.similarity_scale + prior, d, prior


START_SEED_STEP = 7919  # seed offset between the starts of ``n_starts``


def run_bp(skeleton, body, initial, observed, camera, params=BPParams(), limits=None):
    """Belief propagation for one video frame; see the module docstring. With ``params.n_starts`` > 1, that many
    independent runs, the one with the lowest final d_S returned (its message says which)."""
    if params.n_starts > 1:
        runs = [run_bp(skeleton, body, initial, observed, camera,
                       replace(params, n_starts=1, seed=params.seed + START_SEED_STEP * k), limits)
                for k in range(params.n_starts)]
        finals = [r.final_distance for r, _ in runs]
        k = int(np.argmin([d if np.isfinite(d) else np.inf for d in finals]))
        bp, tree = runs[k]
        bp.message += (f"; start {k + 1} of {params.n_starts} (final d_S " +
                       ", ".join(f"{d:.3f}" for d in finals) + ")")
        return bp, tree
    tree = BodyTree(skeleton, body, initial, params.joints)
    limits = limits or cmu_default_limits(skeleton)
    rng = np.random.default_rng(params.seed)
    n_nodes, n_p = len(tree.nodes), params.n_particles
    observed = np.asarray(observed, dtype=bool)
    if observed.shape != (camera.height_px, camera.width_px):
        raise ParameterError(f"`observed` is {observed.shape}, the camera's image is "
                             f"{(camera.height_px, camera.width_px)} (rows, cols).")
    est_r, est_x = np.array(tree.r0), np.array(tree.x0)
    coverage = NodeCoverage(tree, camera)
    start_distance = silhouette_distance(coverage.mask(range(n_nodes), est_r, est_x), observed, params.distance)
    sweep_before = params.sweep is not None and params.sweep.when == "before_bp" and observed.any()
    if sweep_before:  # BP's particles start at the swept posture; the prior stays centred on the initial one
        swept = limb_sweep(tree, est_r, est_x, observed, camera, params, limits, params.sweep)
        est_r, est_x = swept.rotations, swept.positions
        coverage = NodeCoverage(tree, camera)
    if not observed.any():  # nothing to fit: the initial posture is the only estimate
        ones = [np.full(n_p, 1.0 / n_p) for _ in range(n_nodes)]
        return BPResult(status=BPStatus.EMPTY_OBSERVATION,
                        message="the observed body region is empty; kept the initial posture", nodes=tree.nodes,
                        parents=tree.parents, rotations=[np.repeat(r[None], n_p, axis=0) for r in tree.r0],
                        positions=[np.repeat(x[None], n_p, axis=0) for x in tree.x0], weights=ones, estimate=initial,
                        spread_deg=np.zeros(n_nodes), history=[start_distance], estimate_rotations=np.array(tree.r0),
                        estimate_positions=np.array(tree.x0), start_distance=start_distance,
                        final_distance=start_distance), tree
    rot = [np.repeat(est_r[k][None], n_p, axis=0) for k in range(n_nodes)]
    pos = [np.repeat(est_x[k][None], n_p, axis=0) for k in range(n_nodes)]
    w = [np.full(n_p, 1.0 / n_p) for _ in range(n_nodes)]
    msg = {}  # (src, dst) -> message values at dst's particles
    scorer = PartSampleScorer(observed, np.zeros_like(observed, dtype=bool), camera, params.distance)
    order = list(range(n_nodes))  # parents first
    history = []
    best_r, best_x = est_r.copy(), est_x.copy()
    for it in range(params.n_iterations):
        turn = np.radians(params.schedule("rotation_noise_deg", it))
        sigma = params.schedule("sigma_m", it)
        a = params.schedule("limit_penalty", it)
        scale = (params.similarity_scale if params.similarity_scale_end is None else
                 params.schedule_between(params.similarity_scale, params.similarity_scale_end, it))
        for k in order:
            # Proposal.
            pick = rng.choice(n_p, size=n_p, p=w[k])
            axes = segment_axes(tree, k, est_r, est_x, camera.center_world_m)
            new_r = _random_turns(rng, n_p, turn, axes, params.segment_noise_factors) @ rot[k][pick]
            p = tree.parents[k]
            if p < 0:
                new_x = pos[k][pick] + rng.normal(scale=params.schedule("root_position_noise_m", it), size=(n_p, 3))
            else:
                # Half where the parent's estimate puts the joint, half from the node's own belief, both
                # with noise of the connection tolerance: the first follows the parent, the second lets
                # the node pull the parent towards where its own silhouette fits.
                half = n_p // 2
                from_parent = est_x[p] + est_r[p] @ tree.offset[k]
                new_x = np.concatenate([np.repeat(from_parent[None], half, axis=0), pos[k][pick[half:]]])
                new_x = new_x + rng.normal(scale=params.position_noise_fraction * sigma, size=(n_p, 3))
            # Keep the current estimate among the particles, so that an iteration cannot lose it.
            new_r[0], new_x[0] = est_r[k], est_x[k]
            rot[k], pos[k] = new_r, new_x
            # phi: the node's particles carry its subtree rigidly (descendants at their estimates relative
            # to the node's), over the rest of the body at its estimates. A limb scored without its
            # children barely changes the silhouette error, so it would not move.
            subtree = [k] + tree.descendants[k]
            sub_v, sub_t = tree.combined_mesh(subtree, est_r, est_x, frame=(est_r[k], est_x[k]))
            if len(sub_t):
                base = coverage.mask([j for j in range(n_nodes) if j not in subtree], est_r, est_x)
                d, sub_pixels = scorer.rebased(base).distances(sub_v, sub_t, new_r, new_x, return_pixels=True)
                log_phi = -(d - d.min()) / scale
            else:
                log_phi = np.zeros(n_p)
                sub_pixels = (np.empty(0, np.int64),) * 3
            # Messages from the neighbours, evaluated at the new particles (psi as (P_k, P_j)).
            neighbours = ([p] if p >= 0 else []) + list(tree.children[k])
            factor = np.where(_within_limits(tree, limits, k, new_r, est_r), 1.0, a)
            psis = {}
            for j, f in zip(neighbours, factor):
                if j == p:
                    psis[j] = (_connection(tree, j, rot[j], pos[j], k, new_x, sigma) * f[None, :]).T
                else:
                    psis[j] = _connection(tree, k, new_r, new_x, j, pos[j], sigma) * f[:, None]
            # A weak prior towards the initial (reference) joint angles: parts the silhouette does not
            # constrain (small feet, twists, depth) otherwise drift with the proposal noise.
            log_prior = turn_log_prior(tree, k, est_r, new_r, np.radians(params.prior_deg), params.prior_shape,
                                       image_swing(params, est_x, camera))
            w[k] = sum_product_update(k, log_phi + log_prior, psis, w, msg)
            # The other nodes see this node at its best particle: a weighted mean of a cloud spread in
            # depth (the silhouette does not tell depth) would render foreshortened.
            best = int(np.argmax(w[k]))
            # Carry the subtree along with the node's move: otherwise the children's particles, still
            # around the old joint, pull the node back through the connection term and nothing moves.
            delta = rot[k][best] @ est_r[k].T
            for d in tree.descendants[k]:
                pos[d] = pos[k][best] + (pos[d] - est_x[k]) @ delta.T
                rot[d] = delta @ rot[d]
                est_x[d] = pos[k][best] + delta @ (est_x[d] - est_x[k])
                est_r[d] = delta @ est_r[d]
            est_r[k], est_x[k] = rot[k][best], pos[k][best]
            coverage.moved(subtree, best, sub_pixels)
        history.append(silhouette_distance(coverage.mask(range(n_nodes), est_r, est_x), observed, params.distance))
        if history[-1] <= min(history):
            best_r, best_x = est_r.copy(), est_x.copy()
    spread = np.array([_spread_deg(rot[k], w[k], est_r[k]) for k in range(n_nodes)])
    # The estimate is the iteration's whose silhouette fitted best (messages can trade fit for consistency).
    final = min(history)
    steps = [f"sweep before BP (gain {swept.energy_gain:.2f})"] if sweep_before else []
    if params.sweep is not None and params.sweep.when == "after_bp" and np.all(np.isfinite(history)):
        swept = limb_sweep(tree, best_r, best_x, observed, camera, params, limits, params.sweep)
        best_r, best_x = swept.rotations, swept.positions
        steps.append(f"sweep (gain {swept.energy_gain:.2f})")
    estimate = tree.posture(best_r, best_x)
    if params.contour_fit is not None and np.all(np.isfinite(history)):
        fit = contour_fit(tree, estimate, observed, camera, params, limits, params.contour_fit)
        estimate, final = fit.posture, fit.final_distance
        steps.append(f"contour fit {fit.status} ({fit.final_distance:.3f})")
    if params.polish is not None and np.all(np.isfinite(history)):
        estimate, _, final = polish(tree, estimate, observed, camera, params, params.polish)
        steps.append("descent")
    note = f" (BP {min(history):.3f}; then {', '.join(steps)})" if steps else ""
    if steps:
        fk = forward_kinematics(skeleton, estimate)
        best_r, best_x = fk.rotation_matrices[0, list(tree.nodes)], fk.joint_xyz_m[0, list(tree.nodes)]
    status = (BPStatus.FAILED if not np.all(np.isfinite(history)) else
              BPStatus.OK if final < start_distance else BPStatus.NO_IMPROVEMENT)
    message = (f"{params.n_iterations} iterations, {n_p} particles, {n_nodes} nodes; d_S "
               f"{start_distance:.3f} -> {final:.3f}{note}")
    return BPResult(status=status, message=message, nodes=tree.nodes, parents=tree.parents, rotations=rot,
                    positions=pos, weights=w, estimate=estimate, spread_deg=spread, history=history,
                    estimate_rotations=best_r, estimate_positions=best_x, start_distance=start_distance,
                    final_distance=final), tree


def sum_product_update(k, log_local, psis, beliefs, messages):
    """One sum-product update of node k over its current states (eq. 7-8); returns k's new belief.

    ``log_local`` (n_k,): log phi (and prior) at k's states; ``psis`` {j: (n_k, n_j)} the pairwise
    potentials to each neighbour j; ``beliefs`` {j: (n_j,)} normalised beliefs; ``messages`` {(j, k):
    message j -> k at k's states}, updated in place. The message j -> k is psi applied to j's belief
    without the message k last sent to j (the one j's belief holds), as PAMPAS does with particles.
    """
    log_m = np.zeros(len(log_local))
    for j, psi in psis.items():
        cavity = beliefs[j] / np.maximum(messages.get((k, j), 1.0), 1e-300)
        messages[(j, k)] = psi @ (cavity / cavity.sum())
        log_m += np.log(np.maximum(messages[(j, k)], 1e-300))
    logw = log_local + log_m
    wk = np.exp(logw - logw.max())
    return wk / wk.sum()


def tree_sum_product(parents, log_unary, pairwise, n_sweeps):
    """Sum-product on a tree with discrete states, with run_bp's schedule (parents first, each sweep).

    ``parents`` (K,) with -1 for the root (parents before children); ``log_unary`` list of (n_k,);
    ``pairwise[c]`` (n_parent, n_c) for every non-root node c. Returns the list of beliefs (marginals on
    a tree once information has crossed it: ``n_sweeps`` > depth).
    """
    n = len(parents)
    children = [[c for c in range(n) if parents[c] == k] for k in range(n)]
    beliefs = [np.full(len(u), 1.0 / len(u)) for u in log_unary]
    messages = {}
    for _ in range(n_sweeps):
        for k in range(n):
            psis = {c: pairwise[c] for c in children[k]}
            if parents[k] >= 0:
                psis[parents[k]] = pairwise[k].T
            beliefs[k] = sum_product_update(k, np.asarray(log_unary[k], dtype=float), psis, beliefs, messages)
    return beliefs


def _connection(tree, p, r_p, x_p, c, x_c, sigma):
    """The connection term of psi between parent-node particles (P_p) and child-node particles (P_c):
    (P_p, P_c)."""
    pred = x_p + r_p @ tree.offset[c]  # (P_p, 3) predicted child joint
    d2 = ((pred[:, None, :] - x_c[None, :, :]) ** 2).sum(axis=-1)
    return np.exp(-d2 / sigma ** 2)


def _within_limits(tree, limits, k, r_k, est_r):
    """J of psi for node k's particles ``r_k`` (P, 3, 3) and each neighbour (its parent, then its children):
    (n_neighbours, P) bool, whether their joint is within the limits.

    J is evaluated against the neighbour's current estimate rather than for all P x P pairs of
    particles: the limit check costs far more than the connection term and changes little between
    particles of one cloud. One batch for all neighbours (the check's cost is mostly per call).
    """
    rels, joints = [], []
    p = tree.parents[k]
    if p >= 0:  # k's joint for each of its particles, under the parent's estimate
        rels.append(tree.fixed[k].T @ est_r[p].T @ r_k)
        joints.append(tree.nodes[k])
    for c in tree.children[k]:  # the child's joint at its estimate, under each of k's particles
        rels.append(tree.fixed[c].T @ r_k.transpose(0, 2, 1) @ est_r[c])
        joints.append(tree.nodes[c])
    if not rels:
        return np.zeros((0, len(r_k)), dtype=bool)
    ok = limits.matrix_violation_deg(np.concatenate(rels), np.repeat(joints, len(r_k))) <= 1e-6
    return ok.reshape(len(joints), len(r_k))
