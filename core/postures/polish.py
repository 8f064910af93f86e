"""Stage 3, after BP: a deterministic local descent on BP's estimate (our addition to the paper).

BP's estimate is its best particle per node, so its fit is limited by the particle cloud's
spacing at the last iteration. The descent lowers the same energy BP's node update scores,

    E(node k at R) = d_S(S, S') / ``similarity_scale`` - log prior(turn(R))

(turn: the node's rotation relative to its parent, away from the initial posture; the prior of
``prior_deg`` and ``prior_shape``, ``body_tree.prior_log_density``), one node at a
time, parents first, the node carrying its subtree rigidly, as in BP. Each try turns the node by
+-``step_deg`` about the three axes of ``body_tree.segment_axes`` (the viewing ray, across, the segment;
world axes for nodes without one segment) and, for the root, also moves it by +-``step_m`` along the
camera's axes; the best try is kept when it lowers E. Steps halve over ``steps_deg``. The joints stay
connected (the posture is forward kinematics of node rotations and the root position).
"""

from dataclasses import dataclass

import numpy as np

from .body_tree import NodeCoverage, image_swing, segment_axes, turn_log_prior
from ..errors import ParameterError
from ..body.rotations import quat_to_matrix, rotvec_to_quat
from ..imaging.silhouette import PartSampleScorer, silhouette_distance
from ..body.skeleton import forward_kinematics


@dataclass(frozen=True)
class PolishParams:
    # Chosen on protocol images (see BPParams.polish).
    steps_deg: tuple = (8.0, 4.0, 2.0, 1.0)  # turn step of each round, degrees
    root_steps_m: tuple = (0.04, 0.02, 0.01, 0.005)  # root move step of each round, metres
    sweeps_per_step: int = 2  # at most: a step's sweeps stop once nothing moves

    def __post_init__(self):
        if len(self.steps_deg) != len(self.root_steps_m):
            raise ParameterError("`steps_deg` and `root_steps_m` must have one value per round.")
        if any(s <= 0 for s in self.steps_deg) or any(s < 0 for s in self.root_steps_m):
            raise ParameterError("`steps_deg` must be > 0 and `root_steps_m` >= 0.")
        if self.sweeps_per_step < 1:
            raise ParameterError(f"`sweeps_per_step` must be >= 1, got {self.sweeps_per_step}.")


def polish(tree, posture, observed, camera, bp_params, params=PolishParams()):
    """Descend from ``posture`` (one frame); returns (PostureSequence, d_S before, d_S after)."""
    observed = np.asarray(observed, dtype=bool)
    fk = forward_kinematics(tree.skeleton, posture)
    est_r = np.array(fk.rotation_matrices[0, list(tree.nodes)])
    est_x = np.array(fk.joint_xyz_m[0, list(tree.nodes)])
    n_nodes = len(tree.nodes)
    scale, prior_rad = bp_params.similarity_scale, np.radians(bp_params.prior_deg)
    scorer = PartSampleScorer(observed, np.zeros_like(observed), camera, bp_params.distance)
    coverage = NodeCoverage(tree, camera)

    def total_distance():
        return float(silhouette_distance(coverage.mask(range(n_nodes), est_r, est_x), observed, bp_params.distance))

    before = total_distance()
    cam_axes = camera.rotation  # rows: the camera's x, y, z axes in world
    for step_deg, step_m in zip(params.steps_deg, params.root_steps_m):
        step = np.radians(step_deg)
        for _ in range(params.sweeps_per_step):
            moved = False
            for k in range(n_nodes):
                subtree = [k] + tree.descendants[k]
                sub_v, sub_t = tree.combined_mesh(subtree, est_r, est_x, frame=(est_r[k], est_x[k]))
                if not len(sub_t):
                    continue
                axes = segment_axes(tree, k, est_r, est_x, camera.center_world_m)
                axes = np.eye(3) if axes is None else axes
                turns = np.concatenate([np.zeros((1, 3)), step * axes, -step * axes])
                new_r = quat_to_matrix(rotvec_to_quat(turns)) @ est_r[k]
                new_x = np.repeat(est_x[k][None], len(new_r), axis=0)
                if tree.parents[k] < 0 and step_m > 0:
                    moves = np.concatenate([step_m * cam_axes, -step_m * cam_axes])
                    new_r = np.concatenate([new_r, np.repeat(est_r[k][None], 6, axis=0)])
                    new_x = np.concatenate([new_x, est_x[k] + moves])
                base = coverage.mask([j for j in range(n_nodes) if j not in subtree], est_r, est_x)
                d, pixels = scorer.rebased(base).distances(sub_v, sub_t, new_r, new_x, return_pixels=True)
                energy = d / scale - turn_log_prior(tree, k, est_r, new_r, prior_rad, bp_params.prior_shape,
                                                    image_swing(bp_params, est_x, camera))
                best = int(np.argmin(energy))
                if best == 0 or not energy[best] < energy[0] - 1e-9:
                    continue
                delta = new_r[best] @ est_r[k].T
                for j in tree.descendants[k]:
                    est_x[j] = new_x[best] + delta @ (est_x[j] - est_x[k])
                    est_r[j] = delta @ est_r[j]
                est_r[k], est_x[k] = new_r[best], new_x[best]
                coverage.moved(subtree, best, pixels)
                moved = True
            if not moved:  # the next sweep would try the very same moves
                break
    return tree.posture(est_r, est_x), before, total_distance()
