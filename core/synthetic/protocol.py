"""The paper's synthetic protocol (section 8): synthetic input images with known 3D postures.

From a real motion, ``n_postures`` postures at regular intervals are the ground truth; each is
rendered with the articulated body model through one camera. The initial posture handed to
stage 3 is the truth with every joint angle (each swing-twist component of
``joint_limits``, all joints but the root, and only components the motion itself moves:
CMU files have joints that never move) changed by a uniform random value in
[-``perturbation_deg``, +``perturbation_deg``], then projected onto the joint limits.

Two properties of each image are counted, as the paper reports its set had them:

* self-occlusion: some part (projecting to at least ``min_part_px`` pixels alone) has at least
  ``occluded_fraction`` of its own projection hidden by other parts in the label map;
* near depth ambiguity: some scored bone (>= 2 cm) lies within ``ambiguity_deg`` of the
  viewing ray through its midpoint (foreshortened: its 3D direction is hard to tell).
"""

from dataclasses import dataclass

import numpy as np

from ..camera.pinhole import look_at_camera
from ..errors import ParameterError
from ..body.joint_limits import cmu_default_limits
from ..imaging.raster import rasterize_labels, rasterize_mask
from ..body.rotations import vector_angle_rad
from ..body.skeleton import PostureSequence, facing_azimuth_rad, forward_kinematics


@dataclass(frozen=True)
class ProtocolParams:
    n_postures: int = 110
    perturbation_deg: float = 20.0
    occluded_fraction: float = 0.3
    min_part_px: int = 20
    ambiguity_deg: float = 15.0
    seed: int = 0

    def __post_init__(self):
        if self.n_postures < 1:
            raise ParameterError(f"`n_postures` must be at least 1, got {self.n_postures}.")
        if not 0 <= self.perturbation_deg <= 90:
            raise ParameterError(f"`perturbation_deg` must be in [0, 90], got {self.perturbation_deg}.")


@dataclass(kw_only=True)
class ProtocolSet:
    frames: np.ndarray  # (n,) reference frame indices
    truth: PostureSequence
    initial: PostureSequence
    masks: np.ndarray  # (n, H, W) bool
    labels: np.ndarray  # (n, H, W) int16 part index, -1 background
    self_occluded: np.ndarray  # (n,) bool
    depth_ambiguous: np.ndarray  # (n,) bool
    worst_occluded_fraction: np.ndarray  # (n,)
    min_bone_to_ray_deg: np.ndarray  # (n,)


def moving_components(skeleton, motion, min_range_deg=1.0):
    """(J, 3) bool: the joint-angle components that vary by more than ``min_range_deg`` over ``motion``.

    CMU skeletons have joints the capture never moves (the hip and clavicle offsets LHipJoint,
    RHipJoint, LeftShoulder, RightShoulder, the index fingers): a performer cannot move them either.
    """
    comps = cmu_default_limits(skeleton).components_deg(motion.local_rotations_wxyz)
    return np.ptp(comps, axis=0) > min_range_deg


def perturb_postures(skeleton, postures, perturbation_deg, rng, movable=None):
    """Every joint angle but the root's (or only the ``movable`` (J, 3) components) moved by
    U[-p, p] degrees, then projected onto the limits."""
    limits = cmu_default_limits(skeleton)
    comps = limits.components_deg(postures.local_rotations_wxyz)
    noise = rng.uniform(-perturbation_deg, perturbation_deg, size=comps.shape)
    noise[:, 0] = 0.0
    if movable is not None:
        noise = noise * np.asarray(movable, dtype=bool)[None]
    local = limits.project(limits.from_components_deg(comps + noise))
    local[:, 0] = postures.local_rotations_wxyz[:, 0]
    return PostureSequence(postures.root_translation_m, local, postures.fps, postures.start_frame)


def make_protocol_set(skeleton, reference, body, camera, params=ProtocolParams()):
    rng = np.random.default_rng(params.seed)
    frames = np.unique(np.linspace(0, reference.n_frames - 1, params.n_postures).round().astype(int))
    truth = reference.select(frames)
    initial = perturb_postures(skeleton, truth, params.perturbation_deg, rng, moving_components(skeleton, reference))
    fk = forward_kinematics(skeleton, truth)
    verts = body.posed_vertices(fk)
    n = len(frames)
    masks = np.empty((n, camera.height_px, camera.width_px), dtype=bool)
    labels = np.empty(masks.shape, dtype=np.int16)
    worst = np.zeros(n)
    for i in range(n):
        lab, _ = rasterize_labels(verts[i], body.triangles, body.triangle_part, camera)
        labels[i] = lab
        masks[i] = lab >= 0
        visible = np.bincount(lab[lab >= 0].ravel(), minlength=body.n_parts)
        for p in range(body.n_parts):
            alone = rasterize_mask(verts[i], body.triangles[body.triangle_part == p], camera).sum()
            if alone >= params.min_part_px:
                worst[i] = max(worst[i], 1.0 - visible[p] / alone)
    mid = 0.5 * (fk.joint_xyz_m + fk.tail_xyz_m)
    rays = mid - camera.center_world_m
    angle = np.degrees(vector_angle_rad(fk.bone_directions, rays))
    angle = np.minimum(angle, 180.0 - angle)
    scored = skeleton.bone_lengths_m() >= 0.02
    min_angle = angle[:, scored].min(axis=1)
    return ProtocolSet(frames=frames, truth=truth, initial=initial, masks=masks, labels=labels,
                       self_occluded=worst >= params.occluded_fraction,
                       depth_ambiguous=min_angle < params.ambiguity_deg, worst_occluded_fraction=worst,
                       min_bone_to_ray_deg=min_angle)


def protocol_camera(skeleton, motion, width_px=320, height_px=240, azimuth_deg=30.0, distance_m=3.7):
    """A camera at ``azimuth_deg`` from the motion's front (``skeleton.facing_azimuth_rad``: where the hips face,
    on average), aimed at the motion's centre.

    At 3.7 m with a 40 deg field of view, a 30 cm bone across the view spans ~36 px at 320x240, as in
    the paper's set.
    """
    x = forward_kinematics(skeleton, motion).joint_xyz_m
    centre = np.array([*x[..., :2].reshape(-1, 2).mean(axis=0), 0.5 * (x[..., 2].min() + x[..., 2].max())])
    az = facing_azimuth_rad(skeleton, motion) + np.radians(azimuth_deg)
    eye = centre + distance_m * np.array([np.cos(az), np.sin(az), 0.1])
    return look_at_camera(eye, centre, fov_x_deg=40.0, width_px=width_px, height_px=height_px)
