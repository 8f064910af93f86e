"""The camera solved from the video's masks and the reference when no camera file is given (issue 21 item 2).

Unknowns: the focal length f (square pixels, principal point at the image centre, no distortion), the camera's
height above the floor h and its tilt (pitch down) theta; no roll. The camera's yaw and its place on the floor are
the gauge that stage 2's rigid transform T already searches (the reference is turned about the vertical and put
with its feet on the observed feet, ``temporal.alignment``), so the solve places the camera at (0, 0, floor + h)
looking along +Y.

What is known: the reference's body (its size and joint lengths through the body model H), the floor under its
feet, and the masks of the video's still frames (address, finish), which some reference posture near the
reference's own still phases explains. For each (f, h) on a grid, theta is the one that gives the body its
observed height in pixels with its feet on the observed feet row (a vertical-segment model of the body); the
score is stage 2's silhouette distance d_S (``temporal.alignment._pair_costs``, the render's lowest row put on the
mask's lowest row and its centroid column on the mask's) of the best reference candidate per still frame (each
candidate also bent at the waist a little: another golfer's bend), at the best of a few yaws; a pattern search
over (ln f, h, theta) then refines the best grid point. A prior focal length (a user's field of view, a
QuickTime 35 mm equivalent) adds ``prior_weight`` * ((ln f - ln f_prior) / sigma)^2.

Focal length and distance trade off (the body's size in pixels fixes f / distance; only perspective separates
them), so the result says how well each is determined: the range of f (and of h) whose profile cost (the best over
the other unknowns) is within the noise of the best, the noise being the standard error of the mean cost over the
still frames. A range that spans the whole grid is a flat cost: the solve gives up (``CameraSolveStatus``).

Pixel coordinates are (col, row), images (row, col), as in ``core.camera.pinhole``.
"""

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError
from ..imaging.silhouette import SilhouetteDistanceParams
from ..imaging.working import working_view
from ..status import CameraSolveStatus
from ..temporal.alignment import _feet_ground_point
from .solve_score import _profile_range, _Scorer, solved_camera, still_frames  # noqa: F401 (still_frames: API)

log = logging.getLogger(__name__)

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)  # a "35 mm equivalent" focal length refers to this diagonal


@dataclass(frozen=True)
class CameraSolveParams:
    """Settings of the camera solve. Fields of view are of the image's long side, degrees."""

    enabled: bool = True  # False: no solve, the camera is guessed (``sources.CameraEstimateParams``)
    # The solve's own working view (``core.imaging.working``): perspective, which alone separates focal length from
    # distance, is a few pixels at stage 2's 80 px (a 54 deg lens at 4 m came out at twice its focal length there,
    # 6% off at 200 px: docs/experiments.md).
    person_height_px: int = 200
    fov_long_side_range_deg: tuple = (10.0, 100.0)  # focal lengths searched: a phone's zoom to its wide lens
    n_focal: int = 11  # log-spaced focal lengths on the grid
    height_range_m: tuple = (0.3, 3.0)  # camera heights above the floor searched
    n_height: int = 7
    still_change_max: float = 0.06  # a still frame's mask differs from its neighbours' by at most this (1 - IoU)
    min_still_frames: int = 2  # fewer still frames: the guess is kept (``no_still_phase``)
    max_solve_frames: int = 6  # still frames scored (spread over the still ones)
    n_reference_candidates: int = 24  # reference frames tried first (the slowest third and a spread over the motion)
    # Yaws of T tried first: the whole circle around the given facing (without a camera file the camera may stand on
    # any side of the performer), in steps of this.
    yaw_step_deg: float = 30.0
    n_yaws_kept: int = 1  # yaws of T kept after the first pass (the best ones at the grid's middle camera)
    n_candidates_kept: int = 1  # per still frame, its best reference candidates there are kept (at every bend)
    # Each candidate also bent at the waist by these (deg): the performer's posture, not the camera, makes up for a
    # different golfer's bend (``solve_score.bent_postures``; docs/experiments.md).
    bends_deg: tuple = (-10.0, 0.0, 10.0)  # (-10, -5, 0, 5, 10): no better, 1.5x the time
    refine_rounds: int = 3  # pattern-search rounds after the grid (each halves the steps)
    n_starts: int = 3  # pattern searches, from the best grid points
    # Each render's lowest row on its mask's (the feet on the floor) rather than its centroid on the mask's (stage
    # 2's): the floor contact is the evidence of the camera's height and perspective (docs/experiments.md).
    feet_row_anchor: bool = True
    # ... then the best shift within this many pixels of it, in the solve's view (1: a 70 deg lens at 2.6 m 23% off
    # on the rasterised clips; 3: the phone clips' lens 81% too long, the render sliding up its mask again)
    anchor_search_px: int = 2
    prior_sigma_rel: float = 0.05  # a user's field of view: its focal length's relative std
    metadata_sigma_rel: float = 0.08  # a focal length read from the video file: its relative std
    prior_weight: float = 0.01  # cost units per squared prior sigma
    min_noise: float = 0.002  # floor of the cost noise (d_S units) for the uncertainty ranges
    # ... and a share of the best cost: the reference never explains the masks exactly, and the truth's cost was up
    # to 1.7x the solution's on rasterised clips (docs/experiments.md)
    noise_rel: float = 0.35

    def __post_init__(self):
        lo, hi = self.fov_long_side_range_deg
        if not 1.0 < lo < hi < 170.0:
            raise ParameterError(f"`fov_long_side_range_deg` must be (low, high) within (1, 170) degrees, got "
                                 f"{self.fov_long_side_range_deg}.")
        lo, hi = self.height_range_m
        if not 0.0 < lo < hi:
            raise ParameterError(f"`height_range_m` must be (low, high) with 0 < low < high, got {self.height_range_m}.")
        for name in ("n_focal", "n_height"):
            if getattr(self, name) < 3:
                raise ParameterError(f"`{name}` must be at least 3, got {getattr(self, name)}.")
        for name in ("min_still_frames", "max_solve_frames", "n_reference_candidates", "n_yaws_kept",
                     "n_candidates_kept", "n_starts"):
            if getattr(self, name) < 1:
                raise ParameterError(f"`{name}` must be at least 1, got {getattr(self, name)}.")
        if self.person_height_px < 16:
            raise ParameterError(f"`person_height_px` must be at least 16, got {self.person_height_px}.")
        if not 0.0 < self.still_change_max < 1.0:
            raise ParameterError(f"`still_change_max` must be in (0, 1), got {self.still_change_max}.")
        for name in ("prior_sigma_rel", "metadata_sigma_rel", "min_noise", "noise_rel"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"`{name}` must be positive, got {getattr(self, name)}.")
        if not 0.0 < self.yaw_step_deg <= 180.0:
            raise ParameterError(f"`yaw_step_deg` must be in (0, 180], got {self.yaw_step_deg}.")
        if len(self.bends_deg) < 1 or not all(-45.0 <= b <= 45.0 for b in self.bends_deg):
            raise ParameterError(f"`bends_deg` must hold 1 or more bends within +-45 deg, got {self.bends_deg}.")
        if self.anchor_search_px < 0:
            raise ParameterError(f"`anchor_search_px` must be >= 0, got {self.anchor_search_px}.")
        if not (self.prior_weight >= 0 and self.refine_rounds >= 0):
            raise ParameterError("`prior_weight` and `refine_rounds` must be >= 0.")


@dataclass(frozen=True)
class FocalPrior:
    """A focal length known beforehand: ``focal_px`` with a relative std ``sigma_rel``; ``source`` says whence."""

    focal_px: float
    sigma_rel: float
    source: str

    def __post_init__(self):
        if not (np.isfinite(self.focal_px) and self.focal_px > 0):
            raise ParameterError(f"`focal_px` of the focal-length prior must be positive, got {self.focal_px}.")
        if not self.sigma_rel > 0:
            raise ParameterError(f"`sigma_rel` of the focal-length prior must be positive, got {self.sigma_rel}.")


def fov_prior(fov_x_deg, width_px, params=CameraSolveParams()):
    """The prior of a user-given horizontal field of view (``camera_fov_deg``), validated."""
    if fov_x_deg is None or not 1.0 < float(fov_x_deg) < 170.0:
        raise ParameterError(f"`camera_fov_deg` must be in (1, 170) degrees, got {fov_x_deg}.")
    f_px = 0.5 * width_px / math.tan(math.radians(float(fov_x_deg)) / 2)
    return FocalPrior(f_px, params.prior_sigma_rel, f"a horizontal field of view of {float(fov_x_deg):g} deg given")


def focal_35mm_prior(focal_35mm, size_px, params=CameraSolveParams()):
    """The prior of a 35 mm equivalent focal length (mm, of the image diagonal) read from the video file."""
    f_px = float(focal_35mm) / FULL_FRAME_DIAGONAL_MM * math.hypot(*size_px)
    return FocalPrior(f_px, params.metadata_sigma_rel, f"a 35 mm equivalent focal length of {float(focal_35mm):g} "
                                                       "mm in the video file")


@dataclass(kw_only=True)
class CameraSolveResult:
    status: CameraSolveStatus
    message: str
    camera: object = None  # PinholeCamera of the video's size; None unless ok
    focal_px: float = float("nan")
    fov_x_deg: float = float("nan")
    fov_y_deg: float = float("nan")
    height_m: float = float("nan")  # above the floor under the reference's feet
    tilt_deg: float = float("nan")  # pitch down from the horizontal
    distance_m: float = float("nan")  # along the floor, to the point under the observed feet
    focal_range_px: tuple = (float("nan"), float("nan"))  # profile cost within the noise of the best
    height_range_m: tuple = (float("nan"), float("nan"))
    focal_rel_uncertainty: float = float("nan")  # half the focal range's width in ln f
    focal_determined: bool = False  # False: the range reaches the profile's ends (0.45x-2.2x): at least that wide
    height_uncertainty_m: float = float("nan")  # half the height range's width
    cost: float = float("nan")  # mean d_S over the still frames at the solution (prior term excluded)
    noise: float = float("nan")
    yaw_deg: float = float("nan")
    used_frames: list = field(default_factory=list)  # indices into the masks given
    prior: dict | None = None
    n_evaluations: int = 0
    seconds: float = 0.0

    def __post_init__(self):
        self.status = CameraSolveStatus(self.status)  # also checks it

    def to_report(self):
        keys = ("focal_px", "fov_x_deg", "fov_y_deg", "height_m", "tilt_deg", "distance_m", "focal_rel_uncertainty",
                "height_uncertainty_m", "cost", "noise", "yaw_deg", "n_evaluations", "seconds")
        out = {"status": str(self.status), "message": self.message, "used_frames": list(map(int, self.used_frames)),
               "prior": self.prior, "focal_range_px": [float(v) for v in self.focal_range_px],
               "height_range_m": [float(v) for v in self.height_range_m],
               "focal_determined": bool(self.focal_determined)}
        out.update({k: (float(getattr(self, k)) if np.isfinite(getattr(self, k)) else None) for k in keys})
        return out


def solve_camera(skeleton, body, ref_postures, masks, valid, initial_yaw_deg=0.0, params=CameraSolveParams(),
                 prior=None):
    """The camera of a video from its masks ((n_video, H, W) bool, at the video's size; ``valid``: the frames
    holding the person) and the reference (see the module docstring). ``initial_yaw_deg``: the performer's facing
    relative to the reference as far as known (stage 2's; the whole circle around it is tried). Returns a
    CameraSolveResult; when its status is not ok, ``camera`` is None and the message says why."""
    t0 = time.perf_counter()
    masks = np.asarray(masks, bool)
    valid = np.asarray(valid, bool)
    if masks.ndim != 3 or len(valid) != len(masks):
        raise ParameterError(f"`masks` must be (n_video, H, W) with one `valid` flag per frame, got {masks.shape} "
                             f"and {valid.shape}.")
    if not np.isfinite(initial_yaw_deg):
        raise ParameterError(f"`initial_yaw_deg` must be finite, got {initial_yaw_deg}.")
    prior_report = None if prior is None else {"focal_px": prior.focal_px, "sigma_rel": prior.sigma_rel,
                                                "source": prior.source}
    still = still_frames(masks, valid, params.still_change_max)
    if len(still) < params.min_still_frames:
        return CameraSolveResult(status=CameraSolveStatus.NO_STILL_PHASE, prior=prior_report,
                                 message=f"{len(still)} still video frames (the mask changing by at most "
                                         f"{params.still_change_max:g} from its neighbours'); "
                                         f"{params.min_still_frames} needed.", seconds=time.perf_counter() - t0)
    view = working_view(masks, valid, params.person_height_px)
    used = still[np.unique(np.linspace(0, len(still) - 1, min(len(still), params.max_solve_frames)).round()
                           .astype(int))]
    yaws = [float(initial_yaw_deg + o) for o in np.arange(-180.0, 180.0, params.yaw_step_deg)]
    score = _Scorer(skeleton, body, ref_postures, view.masks(masks[used]), view, params, SilhouetteDistanceParams())
    long_side = max(score.size)
    f_lo, f_hi = (0.5 * long_side / math.tan(math.radians(a) / 2) for a in params.fov_long_side_range_deg[::-1])
    focals = np.geomspace(f_lo, f_hi, params.n_focal)
    heights = np.linspace(*params.height_range_m, params.n_height)

    def prior_cost(f_px):
        if prior is None:
            return 0.0
        return params.prior_weight * (math.log(f_px / prior.focal_px) / prior.sigma_rel) ** 2

    # The yaws: the best few at the grid's middle camera (or the prior's), at a usual height.
    f_mid = prior.focal_px if prior is not None else float(np.sqrt(f_lo * f_hi))
    h_mid = float(np.clip(1.3, *params.height_range_m))
    tilt = score.tilt_for(f_mid, h_mid)
    if tilt is not None:
        per_candidate = {}
        per_yaw = {y: score(f_mid, h_mid, tilt, [y], per_candidate)[0] for y in yaws}
        order = sorted(per_yaw, key=per_yaw.get)
        # The best yaw, refined between the grid's (the focal length otherwise makes up for a yaw off by 7 deg).
        y_best, step = order[0], (abs(yaws[1] - yaws[0]) / 2 if len(yaws) > 1 else 0.0)
        while step >= 1.0:
            for y in (y_best - step, y_best + step):
                per_yaw[y] = score(f_mid, h_mid, tilt, [y], per_candidate)[0]
            y_best = min(per_yaw, key=per_yaw.get)
            step /= 2
        yaws = [y_best] + [y for y in order if y != y_best][:params.n_yaws_kept - 1]
        # ... and the reference candidates that explain some still frame best there.
        kept = [np.argsort(per_candidate[y], axis=0)[:params.n_candidates_kept] for y in yaws if y in per_candidate]
        if kept:
            score.keep(score.active[np.unique(np.concatenate(kept).ravel())])
    table = np.full((len(focals), len(heights)), np.inf)
    frames_table, grid_points = {}, []
    for i, f in enumerate(focals):
        for j, h in enumerate(heights):
            tilt = score.tilt_for(f, h)
            if tilt is None:
                continue
            c, yaw, per_frame = score(f, h, tilt, yaws)
            table[i, j] = c + prior_cost(f)
            frames_table[i, j] = per_frame
            grid_points.append((table[i, j], (f, h, tilt), c, yaw, per_frame))
    if not np.isfinite(table).any():
        return CameraSolveResult(status=CameraSolveStatus.INFEASIBLE, prior=prior_report, used_frames=used.tolist(),
                                 message="no camera on the grid puts the observed feet below the horizon with the "
                                         "body at its observed size.", n_evaluations=score.n_evaluations,
                                 seconds=time.perf_counter() - t0)
    # Pattern search from the best grid point over (ln f, h, tilt offset from ``tilt_for``, yaw), and along the valley
    # where f and h trade off (the view's elevation kept: h - mid scales with f).
    mid = score.body_height_m / 2

    def hypothesis(y):
        f, h = math.exp(y[0]), y[1]
        if not params.height_range_m[0] <= h <= params.height_range_m[1]:
            return None
        tilt = score.tilt_for(f, h)
        return None if tilt is None else (f, h, tilt + y[2])
    def pattern_search(start):
        steps = np.array([0.5 * math.log(focals[1] / focals[0]), 0.5 * (heights[1] - heights[0]), 1.0, 4.0])
        x = np.array([math.log(start[1][0]), start[1][1], start[1][2] - score.tilt_for(*start[1][:2]), start[3]])
        out = start
        for _ in range(params.refine_rounds):
            moved = True
            while moved:
                moved = False
                for k in range(5):
                    for sign in (-1.0, 1.0):
                        y = x.copy()
                        if k < 4:
                            y[k] += sign * steps[k]
                        else:
                            y[0] += sign * steps[0]
                            y[1] = mid + (x[1] - mid) * math.exp(sign * steps[0])
                        hyp = hypothesis(y)
                        if hyp is None:
                            continue
                        c, yaw, pf = score(*hyp, [y[3]])
                        total = c + prior_cost(hyp[0])
                        if total < out[0] - 1e-9:
                            out, x, moved = (total, hyp, c, yaw, pf), y, True
            steps = steps / 2
        return out
    # The cost is piecewise flat at the pixel level: the search starts from the best few grid points.
    starts = sorted(grid_points, key=lambda g: g[0])[:params.n_starts]
    best = min((pattern_search(g) for g in starts), key=lambda r: r[0])
    total, (f_px, h_m, tilt_deg), cost, yaw, per_frame = best
    x = np.array([math.log(f_px), h_m])

    def inside(c_total, pf, share=params.noise_rel):  # within the noise of the best: a paired test over the frames
        d = pf - per_frame
        se = float(np.std(d)) / math.sqrt(len(d))
        ses.append(se)
        return c_total - total <= max(se, params.min_noise, share * cost)
    ses = []
    # Flat: the grid's ends as good as the best by the paired test alone (the share of the cost, which widens the
    # ranges for the reference's misfit, would call a poor match flat and leave stage 2 the guess, which fitted the
    # sample's masks at d_S 0.53 against 0.29 under the solved camera).
    grid_in = np.zeros(table.shape, bool)
    for (i, j), pf in frames_table.items():
        grid_in[i, j] = inside(table[i, j], pf, 0.0)
    flat = bool(grid_in[0].any() and grid_in[-1].any())

    def evaluate(f, h):
        tilt = score.tilt_for(f, h) if params.height_range_m[0] <= h <= params.height_range_m[1] else None
        if tilt is None:
            return False
        c, _, pf = score(f, h, tilt, [yaw])
        return np.isfinite(c) and inside(c + prior_cost(f), pf)
    # Profiles through the solution, each also along the valley.
    ratio = lambda h2: (h2 - mid) / (h_m - mid) if abs(h_m - mid) > 0.05 else 1.0  # noqa: E731
    # Out to 0.45x-2.2x: a different golfer's masks leave the focal length that loosely determined (the range is then
    # honest, docs/experiments.md).
    offsets = np.array([-0.8, -0.6, -0.4, -0.2, -0.1, -0.05, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8])
    f_in = [evaluate(f_px * math.exp(o), h_m) or evaluate(f_px * math.exp(o), mid + (h_m - mid) * math.exp(o))
            for o in offsets]
    h_in = [evaluate(f_px, h_m + o) or (0.5 < ratio(h_m + o) < 2.0 and evaluate(f_px * ratio(h_m + o), h_m + o))
            for o in offsets]
    lf_lo, lf_hi = (x[0] + v for v in _profile_range(offsets, f_in))
    # Within the noise from 0.45x to 2.2x the solution and beyond: the body's size and the view are determined, the
    # focal length hardly (it trades with the distance). Stage 2 still fits the masks far better under this camera
    # than under the guess (docs/experiments.md): it is kept, and said to be poorly determined.
    focal_determined = prior is not None or not bool(f_in[0] and f_in[-1])
    h_lo, h_hi = (h_m + v for v in _profile_range(offsets, h_in))
    noise = max(float(np.median(ses)) if ses else 0.0, params.min_noise, params.noise_rel * cost)
    common = dict(prior=prior_report, used_frames=used.tolist(), n_evaluations=score.n_evaluations, cost=cost, yaw_deg=yaw,
                  noise=noise, focal_range_px=(math.exp(lf_lo), math.exp(lf_hi)), height_range_m=(h_lo, h_hi),
                  focal_rel_uncertainty=(lf_hi - lf_lo) / 2, height_uncertainty_m=(h_hi - h_lo) / 2)
    if flat and prior is None:
        return CameraSolveResult(status=CameraSolveStatus.FLAT_COST, seconds=time.perf_counter() - t0,
                                 message=f"focal lengths at both ends of the grid ({focals[0]:.0f} and "
                                         f"{focals[-1]:.0f} px) explain the still frames within the noise "
                                         f"({noise:.4f}) of the best.", **common)
    cam = score.camera(f_px, h_m, tilt_deg)
    fov_x = math.degrees(2 * math.atan(score.size[0] / 2 / f_px))
    fov_y = math.degrees(2 * math.atan(score.size[1] / 2 / f_px))
    feet = _feet_ground_point(score.obs_masks, view.camera(cam), score.floor_z)
    distance = float("nan")
    if feet is not None:
        distance = float(np.hypot(*(feet - cam.center_world_m)[:2]))
        # The camera moved along the floor so that it sees the feet where the reference stands (stage 2 puts the
        # reference's feet on the observed ones starting from the reference's own place).
        cam = solved_camera(f_px, h_m, tilt_deg, score.sole_z, score.size, (score._pivot - feet)[:2])
    msg = (f"camera solved from {len(used)} still frames: focal length {f_px:.0f} px (horizontal field of view "
           f"{fov_x:.1f} deg; within the noise from {math.exp(lf_lo):.0f} to {math.exp(lf_hi):.0f} px, +-"
           f"{100 * (lf_hi - lf_lo) / 2:.0f}%" + ("" if focal_determined else
                                                  " or more: poorly determined, it trades with the distance")
           + f"), height {h_m:.2f} m (+-{(h_hi - h_lo) / 2:.2f} m), tilt "
           f"{tilt_deg:.1f} deg down, {distance:.1f} m from the performer"
           + (f"; prior: {prior.source}" if prior is not None else "") + ".")
    return CameraSolveResult(status=CameraSolveStatus.OK, message=msg, camera=cam, focal_px=f_px, fov_x_deg=fov_x,
                             fov_y_deg=fov_y, height_m=h_m, tilt_deg=tilt_deg, distance_m=distance,
                             focal_determined=focal_determined,
                             seconds=time.perf_counter() - t0, **common)
