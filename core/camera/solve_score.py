"""The camera solve's scoring (``core.camera.solve``): the still frames, the reference candidates, and d_S of the
candidates against the still masks under one camera hypothesis. Pixel coordinates are (col, row), images (row, col).
"""

import math

import numpy as np
from scipy.spatial.transform import Rotation

from ..body.skeleton import (PostureSequence, forward_kinematics, local_rotations_from_world, transform_postures,
                             yaw_matrix)
from ..imaging.raster import project_points, rasterize_mask
from ..temporal.alignment import _feet_ground_point, _Observed, _pair_costs
from .pinhole import look_at_camera


def solved_camera(focal_px, height_above_floor_m, tilt_deg, floor_z_m, size_px, eye_xy_m=(0.0, 0.0)):
    """The camera at (x, y, floor + h) looking along +Y, pitched down by ``tilt_deg``."""
    eye = np.array([*eye_xy_m, floor_z_m + height_above_floor_m])
    t = math.radians(tilt_deg)
    fov_x = math.degrees(2 * math.atan(size_px[0] / 2 / focal_px))
    return look_at_camera(eye, eye + np.array([0.0, math.cos(t), -math.sin(t)]), fov_x_deg=fov_x,
                          width_px=int(size_px[0]), height_px=int(size_px[1]))


def still_frames(masks, valid, change_max):
    """Indices of the frames whose mask differs from each valid neighbour's by at most ``change_max`` (1 - IoU)."""
    idx = np.nonzero(np.asarray(valid, bool))[0]
    if len(idx) < 2:
        return np.zeros(0, int)
    a, b = masks[idx[:-1]], masks[idx[1:]]
    inter = (a & b).reshape(len(a), -1).sum(1)
    union = np.maximum((a | b).reshape(len(a), -1).sum(1), 1)
    change = 1.0 - inter / union
    before = np.r_[np.inf, change]
    after = np.r_[change, np.inf]
    both = np.minimum(before, after) <= change_max
    both &= np.where(np.isfinite(before), before, 0) <= change_max
    both &= np.where(np.isfinite(after), after, 0) <= change_max
    return idx[both]


def _reference_candidates(skeleton, ref_postures, n):
    """Reference frames to try: the slowest third of n (its still phases) and a spread over the motion."""
    x = forward_kinematics(skeleton, ref_postures).joint_xyz_m
    speed = np.r_[np.linalg.norm(np.diff(x, axis=0), axis=-1).mean(axis=1), np.inf]
    speed[-1] = speed[-2] if len(speed) > 1 else 0.0
    n_slow = max(1, n // 3)
    slow = np.argsort(speed, kind="stable")[:n_slow]
    spread = np.linspace(0, ref_postures.n_frames - 1, max(n - n_slow, 2)).round().astype(int)
    return np.unique(np.r_[slow, spread]), np.sort(slow)


def bent_postures(skeleton, postures, bends_deg, joint="LowerBack"):
    """The postures with the upper body (``joint`` and its descendants) turned by each of ``bends_deg`` about the
    line through the hips (a forward or backward bend at the waist): (len(bends_deg) * F) postures, bend-major.
    A golfer's address bends the upper body towards the ball (towards a face-on camera) more or less than the
    reference's, and a depth difference that the camera alone would have to explain: under the true camera of the
    phone clips the reference's head stood above the other golfer's (docs/experiments.md)."""
    names = list(skeleton.joint_names)
    if joint not in names or "LeftUpLeg" not in names or "RightUpLeg" not in names:
        return postures
    parents = skeleton.parent_indices
    sub = [names.index(joint)]
    for j in range(len(names)):  # parents come first in the joint order
        if parents[j] in sub and j not in sub:
            sub.append(j)
    fk = forward_kinematics(skeleton, postures)
    lateral = fk.joint_xyz_m[:, names.index("LeftUpLeg")] - fk.joint_xyz_m[:, names.index("RightUpLeg")]
    lateral[:, 2] = 0.0
    lateral /= np.maximum(np.linalg.norm(lateral, axis=1, keepdims=True), 1e-9)
    rots = []
    for bend in bends_deg:
        world = fk.rotation_matrices.copy()
        world[:, sub] = Rotation.from_rotvec(np.radians(bend) * lateral).as_matrix()[:, None] @ world[:, sub]
        rots.append(local_rotations_from_world(skeleton, world))
    return PostureSequence(np.tile(postures.root_translation_m, (len(bends_deg), 1)), np.concatenate(rots),
                           postures.fps)


class _Scorer:
    """d_S of the reference candidates against the still masks under one camera hypothesis."""

    def __init__(self, skeleton, body, ref_postures, masks, view, params, distance):
        self.view, self.size = view, tuple(view.video_size_px)
        self.obs_masks = masks
        self.obs = _Observed(masks, distance)
        self.distance = distance
        fk_all = forward_kinematics(skeleton, ref_postures)
        self.floor_z = float(np.min(fk_all.joint_xyz_m[..., 2]))  # stage 2's feet-on-feet plane
        pivot = np.array([*fk_all.joint_xyz_m[:, 0, :2].mean(axis=0), self.floor_z])
        cands, slow = _reference_candidates(skeleton, ref_postures, params.n_reference_candidates)
        self.triangles = body.triangles
        self._skeleton, self._body, self._pivot = skeleton, body, pivot
        self.n_postures = len(cands)  # candidate k is posture k % n_postures at bend k // n_postures
        self._cands = bent_postures(skeleton, ref_postures.select(cands), params.bends_deg)
        self.verts = {}
        v0 = self._vertices(0.0)
        # The candidates scored: all at first (the yaws, the candidates kept), then each kept posture at every bend
        # (``keep``). A first pass with the postures unbent only kept other postures, which put the phone clips'
        # lens at +59% and +33% rather than +0.5% and +29% (docs/experiments.md).
        self.active = np.arange(self._cands.n_frames)
        self.sole_z = float(v0[..., 2].min())  # the floor the camera's height is measured from
        slow_sel = np.isin(np.tile(cands, self._cands.n_frames // len(cands)), slow)
        self.body_height_m = float(np.median(v0[slow_sel, :, 2].max(axis=1) - self.sole_z))
        rows = [np.nonzero(m.any(axis=1))[0] for m in masks]
        # Observed top and bottom rows in the video's pixels (row centres; the bottom edge of the lowest row).
        top = view.to_video_px(np.array([[0.0, r[0]] for r in rows]))[:, 1]
        bottom = view.to_video_px(np.array([[0.0, r[-1] + 1.0] for r in rows]))[:, 1]
        self.top_row, self.bottom_row = float(np.median(top)), float(np.median(bottom))
        # Each mask's lowest row (the feet on the floor) and centroid column, in the solve's view: the renders' feet
        # go on the feet's row (``feet_row_anchor``).
        self.obs_bottom_col = np.array([[r[-1], self.obs.centroid_rc[k, 1]] if len(r) else [np.nan, np.nan]
                                        for k, r in enumerate(rows)], float)
        self.feet_row_anchor = params.feet_row_anchor
        self.search_px = params.anchor_search_px if params.feet_row_anchor else 1
        self.n_evaluations = 0

    def _vertices(self, yaw):
        """(n_candidates, V, 3) posed vertices of the candidates turned by ``yaw`` (deg) about the pivot, cached."""
        yaw = round(float(yaw), 3)
        if yaw not in self.verts:
            turned = transform_postures(self._skeleton, self._cands, yaw_matrix(np.radians(yaw)), np.zeros(3),
                                        self._pivot)
            self.verts[yaw] = self._body.posed_vertices(forward_kinematics(self._skeleton, turned))
        return self.verts[yaw]

    def _lowest_vertex_shift(self, verts, cam, feet_obs):
        """The floor shift that puts the ray through the lowest projected vertex on ``feet_obs`` (a first guess)."""
        shift = np.array([*(feet_obs - self._pivot)[:2], 0.0])  # the body in front of the camera first
        uv, depth = project_points(verts + shift, cam)
        low = int(np.argmax(np.where(depth > 0, uv[:, 1], -np.inf)))
        origin, d = cam.rays(uv[low][None])
        if abs(d[0, 2]) < 1e-9 or (self.floor_z - origin[2]) / d[0, 2] <= 0:
            return shift
        ground = origin + (self.floor_z - origin[2]) / d[0, 2] * d[0]
        return shift + np.array([*(feet_obs - ground)[:2], 0.0])

    def tilt_for(self, f_px, h_m):
        """The tilt (deg) that gives a vertical body of the reference's height its observed pixel height with its
        feet on the observed bottom row, or None."""
        cy = self.size[1] / 2
        theta = np.radians(np.arange(-45.0, 85.0, 0.1))
        beta_f = theta + np.arctan((self.bottom_row - cy) / f_px)
        ok = beta_f > 1e-3
        dist = np.where(ok, h_m / np.tan(np.where(ok, beta_f, 1.0)), np.nan)
        beta_t = np.arctan((h_m - self.body_height_m) / dist)
        top = cy + f_px * np.tan(beta_t - theta)
        g = top - self.top_row
        sign = np.sign(g)
        cross = np.nonzero(ok[:-1] & ok[1:] & (sign[:-1] * sign[1:] <= 0))[0]
        if len(cross) == 0:
            return None
        i = cross[0]
        w = g[i] / (g[i] - g[i + 1]) if g[i] != g[i + 1] else 0.0
        return float(np.degrees(theta[i] + w * (theta[i + 1] - theta[i])))

    def keep(self, candidates):
        """Score only these candidates' postures from now on, each at every bend."""
        postures = np.unique(np.asarray(candidates) % self.n_postures)
        self.active = (postures[None] + self.n_postures * np.arange(self._cands.n_frames // self.n_postures)[:, None]
                       ).ravel()

    def camera(self, f_px, h_m, tilt_deg):
        return solved_camera(f_px, h_m, tilt_deg, self.sole_z, self.size)

    def _shifts(self, render):
        """(n_frames, 2) (row, col) shifts of a render onto the masks: its lowest row on each mask's and its
        centroid column on the mask's; None (onto the centroids, stage 2's) without ``feet_row_anchor``. Centring
        the rows too lets a render slide up or down its mask, which frees the camera's height and focal length
        from the floor contact: a different golfer's address then fitted best by a 2.25x too long lens."""
        rc = np.argwhere(render)
        if not self.feet_row_anchor or len(rc) == 0:
            return None
        shift = self.obs_bottom_col - np.array([rc[:, 0].max(), rc[:, 1].mean()])
        return np.where(np.isfinite(shift), shift, 0.0)

    def __call__(self, f_px, h_m, tilt_deg, yaws, per_candidate=None):
        """(mean cost, best yaw, per-frame costs) under the hypothesis (inf when the feet are above the horizon);
        ``per_candidate``: a dict that gets {yaw: (n_active, n_frames) costs}."""
        self.n_evaluations += 1
        cam = self.view.camera(self.camera(f_px, h_m, tilt_deg))
        feet_obs = _feet_ground_point(self.obs_masks, cam, self.floor_z)
        best = (np.inf, None, None)
        if feet_obs is None:
            return best
        frames = np.arange(len(self.obs_masks))
        for yaw in yaws:
            # Each candidate's feet on the observed feet, by the same estimator on its render as on the masks
            # (stage 2's): its biases cancel.
            costs = []
            for v in self._vertices(yaw)[self.active]:
                v = v + self._lowest_vertex_shift(v, cam, feet_obs)  # near the feet first: the estimator's bias
                # changes with the body's place in the image
                feet_ref = _feet_ground_point([rasterize_mask(v, self.triangles, cam)], cam, self.floor_z)
                if feet_ref is None:
                    continue
                base = np.array([*(feet_obs - feet_ref)[:2], 0.0])
                render = rasterize_mask(v + base, self.triangles, cam)
                costs.append(_pair_costs(render, self.obs, frames, self.distance, self.search_px,
                                         self._shifts(render))[0])
            if len(costs) < len(self.active):
                continue
            costs = np.stack(costs)
            if per_candidate is not None:
                per_candidate[yaw] = costs
            per_frame = costs.min(axis=0)
            if per_frame.mean() < best[0]:
                best = (float(per_frame.mean()), yaw, per_frame)
        return best


def _profile_range(offsets, inside):
    """(low, high) offsets of a profile through the solution: halfway from the last offset within the noise to the
    first one beyond it (the last offset tried when all are within)."""
    offsets, inside = np.asarray(offsets, float), np.asarray(inside, bool)
    out = []
    for side in (offsets < 0, offsets > 0):
        o, ins = offsets[side], inside[side]
        order = np.argsort(np.abs(o))
        o, ins = o[order], ins[order]
        k = int(np.argmin(ins)) if not ins.all() else len(o)
        out.append(o[-1] if k == len(o) else (0.5 * o[k] if k == 0 else 0.5 * (o[k - 1] + o[k])))
    return tuple(out)
