"""Stage 3 candidates: connected postures from the BP particles, and their depth flips (paper section 6).

For each BP node (parents first) with one segment (one BP child, or a leaf bone), the joint is
placed where its assembled parent puts it (parts stay connected), and the segment's far end is
put on the viewing ray through the projection of the end that the node's BP estimate predicts,
at the segment's length from the joint: one of the ray's two intersections with that sphere.

* First candidate: every segment takes the intersection whose depth order (far end nearer or
  farther than the joint) is the one it has in BP's best-fitting estimate, so the first candidate
  is that estimate, connected (``depth_order="reference"``: the initial posture's order, as the
  paper words it; the flips below cover the other orders either way). The rays go through the
  projections of the estimate's segment ends (the paper: the mean of the samples' projections,
  which here lost much of the fit).
* Flips: the other intersection for n segments, n = 1, 2, ..., descendants re-solved on their own
  rays, so every candidate has exactly the same joint projections and bone lengths. Segments are
  tried in order of the BP particles' weight on the flipped depth order. Candidates outside the
  joint limits are rejected. When a ray misses the sphere the segment is set perpendicular to it
  at its closest approach (then both orders coincide and the segment cannot flip).
Nodes with several BP children (pelvis, chest) keep their BP orientation.
"""

import itertools
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..status import BPStatus
from ..imaging.raster import rasterize_mask
from ..body.rotations import min_rotation_matrix
from ..imaging.silhouette import silhouette_distance
from ..body.skeleton import forward_kinematics


@dataclass(kw_only=True)
class CandidateSet:
    postures: list  # PostureSequence (one frame) per candidate; the first is the unflipped one
    flipped: list  # per candidate: tuple of flipped BP-node indices
    distances: np.ndarray  # d_S of each candidate against the observation
    segment_nodes: tuple  # the BP nodes that can flip
    flip_probability: np.ndarray  # per segment node: BP particle weight on the flipped depth order
    spread_deg: np.ndarray = None  # per BP node: angular spread of its particles (how ambiguous it is)
    n_iterations: int = 0  # BP iterations run
    status: BPStatus = BPStatus.OK
    message: str = ""

    def __post_init__(self):
        self.status = BPStatus(self.status)  # also checks it


def segment_ends(tree):
    """Per BP node: its segment's far end in the node frame (its single BP child's joint, or its bone
    tail for a leaf), or None for nodes with several BP children."""
    ends = []
    for k, joint in enumerate(tree.nodes):
        kids = tree.children[k]
        if len(kids) == 1:
            ends.append(tree.offset[kids[0]])
        elif len(kids) == 0:
            ends.append(tree.skeleton.rest_tail_offsets_m[joint])
        else:
            ends.append(None)
    return ends


def _order(camera, joint, end):
    """+1 where ``end`` is the far intersection of its viewing ray with the sphere about ``joint`` (the segment
    points away along the ray), -1 the near one. (..., 3) -> (...). Under perspective this is not the same
    as comparing camera depths of the two points, which mislabels segments seen across the view."""
    ray = end - camera.center_world_m
    return np.where(np.einsum("...i,...i->...", end - joint, ray) > 0, 1, -1)


def assemble(tree, est_r, est_x, camera, signs, target_uv=None, return_flip_angles=False):
    """Node world rotations, joint positions, and which segments had two intersections, for one sign
    choice per segment node (+1: the far intersection, -1: the near one; 0: the initial posture's order).
    With ``return_flip_angles`` also the angle in degrees between each segment's two solutions."""
    rays = _segment_rays(tree, est_r, est_x, camera, target_uv)
    n = len(tree.nodes)
    solved = (np.array(est_r), np.array(est_x), np.zeros(n, dtype=bool), np.zeros(n))
    _solve_segments(tree, camera, signs, segment_ends(tree), rays, range(n), *solved)
    return solved if return_flip_angles else solved[:3]


def _segment_rays(tree, est_r, est_x, camera, target_uv):
    """Per BP node: the unit viewing ray its segment's far end goes on (through ``target_uv``, or through the
    estimate's far end), or None for nodes without a segment."""
    origin = camera.center_world_m
    rays = []
    for k, end in enumerate(segment_ends(tree)):
        if end is None:
            rays.append(None)
            continue
        if target_uv is not None:
            _, d = camera.rays(target_uv[k])
        else:
            d = est_x[k] + est_r[k] @ end - origin
        rays.append(d / np.linalg.norm(d))
    return rays


def _solve_segments(tree, camera, signs, ends, rays, nodes, rot, joint, flippable, flip_deg):
    """``assemble`` for ``nodes`` (parents first), in place in the other arguments. A node's result depends
    only on its own and its ancestors' signs: nodes whose signs are unchanged since an earlier call can
    keep that call's result. ``ends``: ``segment_ends(tree)``."""
    origin = camera.center_world_m
    # The root stays where BP's estimate puts it (its depth too: moving it would rescale the whole body).
    for k in nodes:
        p = tree.parents[k]
        if p >= 0:
            joint[k] = joint[p] + rot[p] @ tree.offset[k]
        if ends[k] is None:
            continue
        length = np.linalg.norm(ends[k])
        d = rays[k]
        oc = origin - joint[k]
        b = d @ oc
        disc = b * b - (oc @ oc - length ** 2)
        if disc <= 1e-12:
            flippable[k], flip_deg[k] = False, 0.0
            t = -b
        else:
            flippable[k] = True
            near, far = -b - np.sqrt(disc), -b + np.sqrt(disc)
            u, v = origin + near * d - joint[k], origin + far * d - joint[k]
            flip_deg[k] = np.degrees(np.arccos(np.clip(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)), -1, 1)))
            sign = signs[k]
            if sign == 0:  # depth order of the initial posture
                end0 = tree.x0[k] + tree.r0[k] @ ends[k]
                sign = int(_order(camera, tree.x0[k], end0))
            t = far if sign > 0 else near
        q = origin + t * d
        direction = q - joint[k]
        direction /= np.linalg.norm(direction)
        current = rot[k] @ ends[k]
        rot[k] = min_rotation_matrix(current / np.linalg.norm(current), direction) @ rot[k]


def depth_signs(tree, camera, ends=None, rotations=None, joints=None):
    """Per BP node: +1 when its segment points away from the camera along the viewing ray through its far
    end (that end is the ray's far intersection with the sphere about the joint), -1 towards it, 0 for
    nodes without a segment; in the tree's initial posture, or at node world ``rotations``
    and ``joints`` when given."""
    ends = segment_ends(tree) if ends is None else ends
    rot = tree.r0 if rotations is None else rotations
    x = tree.x0 if joints is None else joints
    signs = np.zeros(len(tree.nodes), dtype=int)
    for k, e in enumerate(ends):
        if e is not None:
            signs[k] = int(_order(camera, x[k], x[k] + rot[k] @ e))
    return signs


def make_candidates(tree, bp, observed, camera, limits, n_candidates=16, max_flips=2, distance_params=None,
                    depth_order="estimate", min_flip_deg=30.0):
    """The first candidate and up to ``n_candidates`` - 1 flipped ones (see the module docstring).

    ``depth_order``: "estimate" (default) gives every segment of the first candidate the depth order it has
    in BP's estimate, so the first candidate is that estimate itself (connected, in 3D); "reference" gives
    it the initial (reference) posture's order, as the paper does. The estimate's own order is
    better (docs/experiments.md).
    ``min_flip_deg``: segments whose two solutions are closer than this (seen nearly across the view) are not
    flipped: such a flip is within the 2D error and would spend a candidate on a near-duplicate. A segment of
    length l px within theta of the image plane projects to l cos(theta); at the 1 px precision the fit reaches
    (segment ends 1.1-1.3 px off at 160x120), a thigh (25 px there, the longest segment) cannot be told from
    one across the view while 2 theta < 2 arccos(1 - 1/25) = 32 deg, shorter segments over a wider range.
    30 deg spends the candidates on distinct postures without changing the result (docs/experiments.md).
    """
    if depth_order not in ("estimate", "reference"):
        raise ParameterError(f"`depth_order` must be 'estimate' or 'reference', got {depth_order!r}.")
    ends = segment_ends(tree)
    # BP's estimate as a connected posture (its node positions are particles, only nearly connected).
    fk = forward_kinematics(tree.skeleton, bp.estimate)
    est_r = fk.rotation_matrices[0, list(tree.nodes)]
    est_x = fk.joint_xyz_m[0, list(tree.nodes)]
    # Each segment's far end goes where BP's best-fitting estimate projects it. The paper uses the mean of
    # the pose samples' projections; measured here, that mean lost much of the estimate's silhouette fit.
    target_uv = np.zeros((len(tree.nodes), 2))
    for k, e in enumerate(ends):
        if e is not None:
            target_uv[k] = camera.project(est_x[k] + est_r[k] @ e)[0]
    base_signs = (depth_signs(tree, camera, ends, est_r, est_x) if depth_order == "estimate" else
                  depth_signs(tree, camera, ends))
    segs = tuple(k for k, e in enumerate(ends) if e is not None)
    prob = []
    for k in segs:
        far = np.einsum("pij,j->pi", bp.rotations[k], ends[k]) + bp.positions[k]
        sign = _order(camera, bp.positions[k], far)
        prob.append(float(bp.weights[k][sign != base_signs[k]].sum()))
    prob = np.array(prob)
    rays = _segment_rays(tree, est_r, est_x, camera, target_uv)
    n = len(tree.nodes)
    unflipped = (np.array(est_r), np.array(est_x), np.zeros(n, dtype=bool), np.zeros(n))
    _solve_segments(tree, camera, base_signs, ends, rays, range(n), *unflipped)
    flip_deg = unflipped[3]
    ancestry = []  # per node: itself and its ancestors
    for k in range(n):
        ancestry.append([k] + (ancestry[tree.parents[k]] if tree.parents[k] >= 0 else []))
    solved = {}  # (node, its and its ancestors' signs) -> its rotation, joint and flippable
    order = [segs[i] for i in np.argsort(-prob, kind="stable") if flip_deg[segs[i]] >= min_flip_deg]
    combos = [()]
    for n_flip in range(1, max_flips + 1):
        combos += sorted(itertools.combinations(order, n_flip),
                         key=lambda c: -np.prod([prob[segs.index(k)] + 1e-3 for k in c]))
    postures, flipped = [], []
    first_violation = first_hit = None
    for combo in combos:
        if len(postures) >= n_candidates:
            break
        signs = base_signs.copy()
        signs[list(combo)] *= -1
        # Only the flipped segments and their descendants differ from the unflipped solution, and a node's
        # solution depends only on its own and its ancestors' signs: combos share most of them.
        changed = sorted(set(combo).union(*(tree.descendants[k] for k in combo)))
        rot, joint, flippable, _ = (np.array(a) for a in unflipped)
        for k in changed:
            key = (k, signs[ancestry[k]].tobytes())
            if key not in solved:
                rot[k], joint[k] = est_r[k], est_x[k]
                _solve_segments(tree, camera, signs, ends, rays, [k], rot, joint, flippable, np.zeros(n))
                solved[key] = rot[k].copy(), joint[k].copy(), flippable[k]
            rot[k], joint[k], flippable[k] = solved[key]
        if first_hit is None:
            first_hit = flippable
        elif not flippable[list(combo)].all():
            continue  # a ray that misses its sphere leaves one solution: the flip would be a duplicate
        elif np.any(first_hit & ~flippable):
            continue  # moved in depth, a descendant can no longer reach its ray: projections would differ
        posture = tree.posture(rot, joint)
        violation = limits.violation_deg(posture.local_rotations_wxyz)[0]
        if first_violation is None:
            first_violation = violation
        elif np.any(violation > first_violation + 1e-3):
            continue  # the flip breaks a joint limit the first candidate keeps
        postures.append(posture)
        flipped.append(combo)
    kwargs = {} if distance_params is None else {"params": distance_params}
    dists = np.array([silhouette_distance(rasterize_mask(tree.body.posed_vertices(forward_kinematics(
        tree.skeleton, p), 0), tree.body.triangles, camera), observed, **kwargs) for p in postures])
    n_iterations = len(bp.history) if bp.status != BPStatus.EMPTY_OBSERVATION else 0
    return CandidateSet(postures=postures, flipped=flipped, distances=dists, segment_nodes=segs,
                        flip_probability=prob, spread_deg=bp.spread_deg, n_iterations=n_iterations,
                        status=bp.status, message=bp.message)
