"""Stage 3: a deterministic sweep of whole limbs in the image plane (our addition, sportreg issue 20).

BP's particles, the contour fit and the descent all search near their start: a limb that the video shows
20-40 deg away in the image from the time-aligned expert is not reached, although the energy is lower there
(docs/experiments.md, "How far stage 3 reaches"). The sweep tries, for each chain of ``chains`` (a root node
and optionally its middle node: upper arm + forearm, thigh + shin, the lower back), every turn on a grid of
``range_deg`` in ``step_deg`` steps about the viewing ray through the root's joint, and for each of these every
turn of the middle node about the viewing ray through its (moved) joint: the chain's subtree moves rigidly with
each turn. Each combination is scored by stage 3's energy

    E = d_S(S, S') / ``similarity_scale`` - w (log prior(root's turn) + log prior(middle's turn))

(w = ``prior_weight``, 1: the terms of ``bp.posture_energy`` that change; the prior centred on the initial
posture), joint limits
respected (``limits``); the lowest is kept when it lowers E (and, with ``lower_distance_only``, d_S). Chains go in the given order, parents first (the
trunk before the limbs it carries), each seeing the others at their current estimate.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..body.rotations import quat_to_matrix, rotvec_to_quat
from ..imaging.raster import covered_pixels, mask_from_pixels
from ..imaging.silhouette import PartSampleScorer
from .body_tree import NodeCoverage, image_swing, turn_log_prior

LIMB_CHAINS = (("LowerBack", None), ("LeftUpLeg", "LeftLeg"), ("RightUpLeg", "RightLeg"),
               ("LeftArm", "LeftForeArm"), ("RightArm", "RightForeArm"))
SWEEP_WHEN = ("before_bp", "after_bp")


@dataclass(frozen=True)
class LimbSweepParams:
    range_deg: float = 40.0  # turns from -range to +range about each viewing ray
    step_deg: float = 10.0
    chains: tuple = LIMB_CHAINS  # (root joint, middle joint or None), parents first
    # "before_bp": BP starts from the swept posture; "after_bp": the sweep starts the contour fit.
    when: str = "after_bp"
    # Keep only turns that also lower d_S: the energy alone may move a limb back towards the expert (the prior's
    # centre), which BP had moved where the silhouette shows it.
    lower_distance_only: bool = True
    # With it, by at least this much: a limb moves only where the silhouette clearly shows it elsewhere.
    min_distance_gain: float = 0.0
    # The prior's weight in the sweep's score (1: stage 3's energy; 0: d_S alone, the silhouette's hypothesis).
    prior_weight: float = 1.0

    def __post_init__(self):
        if not (self.range_deg > 0 and self.step_deg > 0):
            raise ParameterError(f"`range_deg` and `step_deg` must be > 0, got {self.range_deg}, {self.step_deg}.")
        if self.when not in SWEEP_WHEN:
            raise ParameterError(f"`when` must be one of {SWEEP_WHEN}, got {self.when!r}.")
        if not self.min_distance_gain >= 0:
            raise ParameterError(f"`min_distance_gain` must be >= 0, got {self.min_distance_gain}.")
        if not self.prior_weight >= 0:
            raise ParameterError(f"`prior_weight` must be >= 0, got {self.prior_weight}.")
        if not all(len(c) == 2 for c in self.chains):
            raise ParameterError("`chains` must be (root joint, middle joint or None) pairs.")
        object.__setattr__(self, "chains", tuple(tuple(c) for c in self.chains))  # lists from JSON

    def angles_rad(self):
        n = int(np.floor(self.range_deg / self.step_deg + 1e-9))
        return np.radians(self.step_deg * np.arange(-n, n + 1))


@dataclass(frozen=True)
class SweepResult:
    rotations: np.ndarray  # (K, 3, 3) node world rotations after the sweep
    positions: np.ndarray  # (K, 3) node joints, m
    turns_deg: dict  # chain root joint name -> (root's turn, middle's turn) kept, deg (0, 0: not moved)
    energy_gain: float  # E before minus after (>= 0)


def _turns_about(axis, angles):
    return quat_to_matrix(rotvec_to_quat(angles[:, None] * axis[None, :]))


def _ray(x, camera):
    r = x - camera.center_world_m
    return r / np.linalg.norm(r)


def _limit_ok(tree, limits, k, parent_r, r_k):
    """(N,) whether node k's joint at rotations ``r_k`` (N, 3, 3) under its parent's ``parent_r`` is within the
    limits (the root node has none)."""
    if tree.parents[k] < 0 or limits is None:
        return np.ones(len(r_k), dtype=bool)
    rel = tree.fixed[k].T @ parent_r.T @ r_k
    return limits.matrix_violation_deg(rel, np.full(len(r_k), tree.nodes[k])) <= 1e-6


def limb_sweep(tree, est_r, est_x, observed, camera, bp_params, limits, params=LimbSweepParams()):
    """Sweep each chain of ``params`` from the nodes' poses (``est_r`` (K, 3, 3), ``est_x`` (K, 3) m); returns a
    ``SweepResult`` (inputs unchanged)."""
    observed = np.asarray(observed, dtype=bool)
    est_r, est_x = np.array(est_r), np.array(est_x)
    names = tree.skeleton.joint_names
    node_of = {names[j]: k for k, j in enumerate(tree.nodes)}
    scale, prior_rad, shape = bp_params.similarity_scale, np.radians(bp_params.prior_deg), bp_params.prior_shape
    angles = params.angles_rad()
    image = image_swing(bp_params, est_x, camera)
    scorer = PartSampleScorer(observed, np.zeros_like(observed), camera, bp_params.distance)
    coverage = NodeCoverage(tree, camera)
    n_nodes, kept, gain = len(tree.nodes), {}, 0.0
    for root_name, mid_name in params.chains:
        if root_name not in node_of or (mid_name is not None and mid_name not in node_of):
            raise ParameterError(f"`chains`: {root_name!r} / {mid_name!r} is not a BP node of this skeleton.")
        a = node_of[root_name]
        m = a if mid_name is None else node_of[mid_name]
        if m != a and tree.parents[m] != a:
            raise ParameterError(f"`chains`: {mid_name!r} is not the BP child of {root_name!r}.")
        sub_a = [a] + tree.descendants[a]
        sub_m = [m] + tree.descendants[m]
        rest = coverage.mask([j for j in range(n_nodes) if j not in sub_a], est_r, est_x)
        sub_v, sub_t = tree.combined_mesh(sub_m, est_r, est_x, frame=(est_r[m], est_x[m]))
        parent_r = est_r[tree.parents[a]] if tree.parents[a] >= 0 else np.eye(3)
        root_turns = _turns_about(_ray(est_x[a], camera), angles) if m != a else np.eye(3)[None]
        best, candidates = (np.inf, 0, 0), []
        for i, turn_a in enumerate(root_turns):
            r_a = turn_a @ est_r[a]
            if not _limit_ok(tree, limits, a, parent_r, r_a[None])[0] and not np.allclose(turn_a, np.eye(3)):
                candidates.append((np.full(len(angles), np.inf), np.full(len(angles), np.inf)))
                continue
            if m == a:
                base, x_m, turns_m = rest, est_x[a], _turns_about(_ray(est_x[a], camera), angles)
                r_m = turns_m @ est_r[a]
                ok = _limit_ok(tree, limits, a, parent_r, r_m)
                log_p = turn_log_prior(tree, a, est_r, r_m, prior_rad, shape, image)
            else:
                own = covered_pixels(tree.world_vertices(a, r_a, est_x[a]), tree.meshes[a][1], camera)
                base = rest | mask_from_pixels(own, camera)
                x_m = est_x[a] + turn_a @ (est_x[m] - est_x[a])
                turns_m = _turns_about(_ray(x_m, camera), angles)
                r_m = turns_m @ turn_a @ est_r[m]
                trial_r = est_r.copy()
                trial_r[a] = r_a
                ok = _limit_ok(tree, limits, m, r_a, r_m)
                log_p = (turn_log_prior(tree, a, est_r, r_a[None], prior_rad, shape, image)[0] +
                         turn_log_prior(tree, m, trial_r, r_m, prior_rad, shape, image))
            d = scorer.rebased(base).distances(sub_v, sub_t, r_m, np.repeat(x_m[None], len(r_m), axis=0))
            energy = d / scale - params.prior_weight * log_p
            centre = len(angles) // 2
            if np.allclose(turn_a, np.eye(3)):
                zero, zero_d = float(energy[centre]), float(d[centre])
                ok[centre] = True  # the current pose is always allowed
            energy = np.where(ok, energy, np.inf)
            candidates.append((energy, d))
        for i, (energy, d) in enumerate(candidates):
            if params.lower_distance_only:
                energy = np.where(d < zero_d - max(params.min_distance_gain, 1e-12), energy, np.inf)
            j = int(np.argmin(energy))
            if energy[j] < best[0]:
                best = (float(energy[j]), i, j)
        e, i, j = best
        if not e < zero - 1e-9:
            kept[root_name] = (0.0, 0.0)
            continue
        gain += zero - e
        turn_a = root_turns[i]
        x_m = est_x[a] + turn_a @ (est_x[m] - est_x[a])
        turn_m = _turns_about(_ray(x_m, camera), angles[j:j + 1])[0]
        if m == a:  # single node: the middle grid is its own turn
            turn_a, turn_m = turn_m, np.eye(3)
        for k in sub_a:  # the root's turn about its joint, then the middle's about its moved joint
            est_x[k] = est_x[a] + turn_a @ (est_x[k] - est_x[a])
            est_r[k] = turn_a @ est_r[k]
            if k in sub_m and m != a:
                est_x[k] = x_m + turn_m @ (est_x[k] - x_m)
                est_r[k] = turn_m @ est_r[k]
        for k in sub_a:
            coverage.pixels[k] = None
        kept[root_name] = (float(np.degrees(angles[i])) if m != a else float(np.degrees(angles[j])),
                           float(np.degrees(angles[j])) if m != a else 0.0)
    return SweepResult(rotations=est_r, positions=est_x, turns_deg=kept, energy_gain=gain)
