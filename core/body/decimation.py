"""Coarser body models for the solver: vertex clustering of each rigid part on a grid.

Works on any ``BodyModel``; the grid lies in each part's joint frame (metres), so a part's
clusters never mix with another part's. Each cluster becomes one vertex placed by quadric error
(Lindstrom 2000) rather than at the mean, which would shrink the body: on the golf swing at
3,500 triangles this raised the median silhouette IoU against the full MPFB2 body from 0.952
to 0.964 (``scripts/bench_body_decimation.py``). Surviving triangles keep their vertex order (winding).
"""

import logging
from dataclasses import replace

import numpy as np

from .model import BodyModel
from ..errors import ParameterError

logger = logging.getLogger(__name__)


def _representatives(verts, triangles, cluster, n_clusters, cell_m):
    """Each cluster's point closest to the planes of its vertices' triangles (Lindstrom's quadrics).

    Where the planes leave a direction free (flat or creased surface) the mean of the cluster's
    vertices decides; a point that would leave its cell's neighbourhood falls back to that mean.
    """
    counts = np.bincount(cluster, minlength=n_clusters)[:, None]
    mean = np.stack([np.bincount(cluster, verts[:, a], n_clusters) for a in range(3)], axis=1) / counts
    p = verts[triangles]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # length = 2 x area: weights by area
    area2 = np.linalg.norm(normal, axis=1, keepdims=True)
    unit = np.divide(normal, area2, out=np.zeros_like(normal), where=area2 > 0)
    q_tri = area2[:, :, None] * unit[:, :, None] * unit[:, None, :]  # (T, 3, 3)
    qb_tri = np.concatenate([q_tri.reshape(-1, 9), (q_tri @ p[:, 0, :, None])[..., 0]], axis=1)  # plane n.x = n.p0
    owner = cluster[triangles].reshape(-1)  # each triangle counts for the clusters of its 3 vertices
    qb = np.stack([np.bincount(owner, np.repeat(qb_tri[:, c], 3), n_clusters) for c in range(12)], axis=1)
    q, b = qb[:, :9].reshape(-1, 3, 3), qb[:, 9:, None]
    lam = 1e-3 * np.trace(q, axis1=1, axis2=2)[:, None, None] + 1e-12
    x = np.linalg.solve(q + lam * np.eye(3), b + lam * mean[:, :, None])[..., 0]
    far = np.linalg.norm(x - mean, axis=1) > cell_m
    x[far] = mean[far]
    return x


def cluster_body(body, cell_m):
    """Vertex clustering per part on a grid of ``cell_m`` in each part's joint frame.

    Vertices in one cell merge into one (see ``_representatives``); triangles that collapse, that have no area, or that
    repeat another's vertex set are dropped; the rest keep their order and winding.
    """
    if not cell_m > 0:
        raise ParameterError(f"`cell_m` must be positive, got {cell_m}.")
    cells = np.floor(body.vertices_local_m / cell_m).astype(np.int64)
    keys = np.column_stack([body.vertex_part, cells])
    _, first, cluster = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    cluster = cluster.reshape(-1)
    centres = _representatives(body.vertices_local_m, body.triangles, cluster, len(first), cell_m)
    tris = cluster[body.triangles]
    ok = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    p = centres[tris]
    area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    ok &= area2 > (1e-3 * cell_m) ** 2
    idx = np.nonzero(ok)[0]
    _, uniq = np.unique(np.sort(tris[idx], axis=1), axis=0, return_index=True)
    idx = idx[np.sort(uniq)]
    used, local = np.unique(tris[idx], return_inverse=True)
    vertex_part = body.vertex_part[first[used]]
    return BodyModel(body.part_names, body.part_joint_indices, centres[used], vertex_part,
                     local.reshape(-1, 3), body.triangle_part[idx], name=f"{body.name}_solver")


def decimate_body(body, target_triangles=None, cell_m=None, max_iterations=40):
    """A coarser body by :func:`cluster_body`: give ``cell_m`` (metres), or ``target_triangles``.

    With a target, the cell size is found by bisection; the result has the count closest to the
    target among the sizes tried (deterministic).
    """
    if (target_triangles is None) == (cell_m is None):
        raise ParameterError("give exactly one of `target_triangles` and `cell_m`.")
    if cell_m is not None:
        return cluster_body(body, cell_m)
    target = int(target_triangles)
    if target < 1:
        raise ParameterError(f"`target_triangles` must be positive, got {target_triangles}.")
    if target >= body.n_triangles:
        return replace(body, name=f"{body.name}_solver")
    lo, hi = 1e-4, 0.5
    best = None
    for _ in range(max_iterations):
        mid = np.sqrt(lo * hi)
        out = cluster_body(body, mid)
        if best is None or abs(out.n_triangles - target) < abs(best[1].n_triangles - target):
            best = (mid, out)
        if out.n_triangles == target:
            break
        lo, hi = (mid, hi) if out.n_triangles > target else (lo, mid)
    logger.info("decimated '%s': cell %.4f m, %d -> %d triangles", body.name, best[0], body.n_triangles,
                best[1].n_triangles)
    return best[1]
