"""Parameters of the segmentation (``segment.segment_video``)."""

from dataclasses import dataclass

from ..errors import ParameterError


@dataclass(frozen=True)
class SegmentationParams:
    """Parameters of ``segment.segment_video``; pixel sizes at the working size, colours in 8-bit levels."""

    working_height_px: int = 480  # frames taller than this are processed downscaled to it
    background_method: str = "uncovered"  # without a clean plate: "uncovered" (each pixel's background from the
    # frames the person leaves it uncovered, ``background``), "median" (temporal median) or "mog2" (OpenCV MOG2)
    background_max_frames: int = 60  # frames (evenly spaced) used to build the background model
    background_iterations: int = 2  # "uncovered": exclude the person, re-estimate; this many times
    background_exclude_px: int = 6  # margin around each frame's person region excluded from the background
    background_min_support: float = 0.15  # a stable value (a background candidate) holds this share of the samples
    background_support_ratio: float = 0.25  # ... and this share of the samples the median's value holds
    background_switch_margin_u8: float = 20.0  # a held pose's ghost: another stable value fits the surrounding
    # background better than the median by this much
    background_context_px: int = 4  # the varying region is grown by this before the surrounding is inpainted
    prior_dilate_px: int = 2  # the person prior (the registered body's render) grown by this: wider keeps fewer
    # samples of the pixels near the body (6: IoU 0.78 against 0.79 on the phone clip at 320x240, 0: 0.76)
    plate_refine_iterations: int = 3  # a given clean plate is replaced by the video's own background where the person
    # leaves it uncovered, over this many rounds (``plate``; 0: the plate as given)
    person_prior_pass: bool = True  # without a clean plate: later passes seeded by the registered body's render
    # (the pipeline's loop of segmentation and registration)
    person_prior_rounds: int = 2  # passes after the first, each seeded by stage 2's matched reference fitted to
    # the last pass's masks (the phone clips: 0.866 -> 0.897 -> 0.907 -> 0.914 by rounds at 1080x1920, flat at
    # 320x240; each round ~0.5 s per 1080p frame; docs/experiments.md)
    prior_max_gap_px: int = 12  # second pass: mask components farther than this from the prior are dropped
    # ... and those with less than this share within that reach of it (``segment.near_prior``)
    prior_min_inside_share: float = 0.25
    # < 1: a part of a kept component outside the reach larger than this share of the prior's area is cut off (a
    # second person touching the performer in the image). Off: where the prior fits the performer poorly it cut the
    # performer (tests/addon/test_pipeline_video.py's ellipse); at 0.1 the runner clip's posture 7.5 deg, off 8.5
    # (docs/experiments.md)
    prior_max_outside_fraction: float = 1.0
    # The masks the prior is fitted to keep, by the same rule, what lies within this share of the height of stage 2's
    # matched reference (the expert, unfitted: farther from the performer than the fitted body) from its render
    prior_fit_reach_fraction: float = 0.1
    held_max_change_u8: float = 14.0  # without a clean plate: a pixel of the performer's mask whose colour changes
    # by at most this to the next frame, joined to that frame's mask, is the performer there too (parts never
    # uncovered, ``held_parts``); 0: off
    compensate_gain: bool = True  # divide each frame by its median gain against the background
    blur_sigma_px: float = 0.0  # Gaussian blur before differencing (sensor noise, compression)
    strong_diff_u8: float = 30.0  # colour difference (max over B, G, R) that marks foreground
    weak_diff_u8: float = 14.0  # weaker difference, kept when connected to strong foreground
    shadow_min_ratio: float = 0.55  # a pixel this much darker than the background ...
    shadow_max_ratio: float = 0.92  # ... up to this much, with the same chromaticity, is a shadow
    shadow_max_chroma_u8: float = 10.0  # chromaticity difference allowed for a shadow
    skin: bool = True  # add skin-coloured pixels that differ (weakly) from a non-skin background
    skin_cr_range_u8: tuple = (135, 175)  # YCrCb Cr range of skin
    skin_cb_range_u8: tuple = (80, 128)  # YCrCb Cb range of skin
    open_radius_px: int = 0  # morphological opening (removes specks)
    close_radius_px: int = 3  # morphological closing (joins thin gaps)
    # With a person prior (the later passes) the closing fills only inside it: between a small figure's limbs it
    # filled background (the 320x240 phone clip 0.812 -> 0.834; docs/experiments.md)
    close_inside_prior: bool = True
    group_gap_fraction: float = 0.025  # components with a gap below this share of the image height are one
    # blob (a hand the coarse mask detached stays with the body)
    min_component_area_fraction: float = 0.0005  # components smaller than this share of the image are noise
    min_person_area_fraction: float = 0.004  # a person covers at least this share of the image (median)
    min_track_fraction: float = 0.3  # a person is seen in at least this share of the frames
    min_motion: float = 0.02  # a person's mask changes by at least this (75th percentile of 1 - IoU of
    # consecutive frames: a performer who holds a pose for most of the clip still moves)
    link_min_iou: float = 0.05  # bounding-box IoU that links blobs of consecutive frames
    # A piece split off a track's body is kept when it was body in the frame before and lies within this share of
    # the body's height of it (a second person who crossed the performer in the image walks on beyond it)
    split_max_gap_fraction: float = 0.15
    # ... a piece left out that large and that tall against the body is another person in that frame
    # (``multiple_people``); the feet a camouflaged leg detaches, a patch of floor, are smaller or lower
    other_person_min_area_share: float = 0.3
    other_person_min_height_share: float = 0.5
    edge_band_px: int = 2  # edge refinement: pixels this close to the coarse edge are re-decided by alpha
    edge_window_px: int = 7  # window over which the local foreground colour is averaged
    edge_min_contrast_u8: float = 20.0  # below this foreground/background contrast the coarse label stays
    grabcut_iterations: int = 0  # > 0: GrabCut refinement (lowered the benchmark IoU; see the README)
    grabcut_band_px: int = 5  # probable-foreground / probable-background band around the coarse edge
    max_hole_area_fraction: float = 0.0005  # holes in the mask smaller than this share of the image are filled
    camera_check_frames: int = 12  # frames checked for camera motion (evenly spaced)
    camera_max_shift_px: float = 2.0  # largest image-corner displacement of a still camera
    camera_min_inliers: int = 20  # fewer inlier features: the alignment failed
    camera_max_moved_fraction: float = 0.15  # more checked frames with a moved camera: status moving_camera
    camera_min_feature_cells: float = 0.35  # share of an 8x8 grid over the reference image that must hold
    # features; fewer: a plain backdrop whose only features are on the performer, the check is skipped
    compensate_camera: bool = True  # a moving camera (the check above): frames warped to the first frame
    # (``stabilize``) and segmented there; False: status moving_camera, no masks
    camera_motion_model: str = "homography"  # "homography" (pan, tilt, zoom, roll) or "similarity"
    camera_min_inlier_fraction: float = 0.5  # fewer of the tracked features fit the motion: the frame is lost
    camera_min_overlap: float = 0.6  # share of a frame's view that must lie inside the reference frame's
    seed: int = 0  # OpenCV's RNG seed (GrabCut's GMM initialisation)

    def __post_init__(self):
        if self.working_height_px < 32:
            raise ParameterError(f"`working_height_px` must be at least 32, got {self.working_height_px}.")
        if self.background_method not in ("uncovered", "median", "mog2"):
            raise ParameterError(f"`background_method` must be 'uncovered', 'median' or 'mog2', got "
                                 f"{self.background_method!r}.")
        if self.person_prior_rounds < 1:
            raise ParameterError(f"`person_prior_rounds` must be >= 1 (`person_prior_pass` turns the passes off), got "
                                 f"{self.person_prior_rounds}.")
        if self.plate_refine_iterations < 0:
            raise ParameterError(f"`plate_refine_iterations` must be >= 0, got {self.plate_refine_iterations}.")
        if self.background_max_frames < 1:
            raise ParameterError(f"`background_max_frames` must be >= 1, got {self.background_max_frames}.")
        if not 0 < self.weak_diff_u8 <= self.strong_diff_u8:
            raise ParameterError(f"need 0 < `weak_diff_u8` <= `strong_diff_u8`, got {self.weak_diff_u8}, "
                                 f"{self.strong_diff_u8}.")
        if not 0 < self.shadow_min_ratio <= self.shadow_max_ratio <= 1:
            raise ParameterError(f"need 0 < `shadow_min_ratio` <= `shadow_max_ratio` <= 1, got "
                                 f"{self.shadow_min_ratio}, {self.shadow_max_ratio}.")
        for name in ("skin_cr_range_u8", "skin_cb_range_u8"):
            r = getattr(self, name)
            if len(r) != 2 or not 0 <= r[0] < r[1] <= 255:
                raise ParameterError(f"`{name}` must be (low, high) in 0..255, got {r!r}.")
        for name in ("open_radius_px", "close_radius_px", "grabcut_iterations", "edge_band_px",
                     "grabcut_band_px", "camera_check_frames", "camera_min_inliers", "background_iterations",
                     "background_exclude_px", "background_context_px", "prior_dilate_px", "prior_max_gap_px"):
            if getattr(self, name) < 0:
                raise ParameterError(f"`{name}` must be >= 0, got {getattr(self, name)}.")
        for name in ("min_component_area_fraction", "min_person_area_fraction", "min_track_fraction",
                     "min_motion", "link_min_iou", "group_gap_fraction", "max_hole_area_fraction",
                     "camera_max_moved_fraction", "camera_min_feature_cells", "camera_min_inlier_fraction",
                     "camera_min_overlap", "background_min_support", "background_support_ratio",
                     "prior_min_inside_share", "prior_max_outside_fraction", "prior_fit_reach_fraction",
                     "split_max_gap_fraction", "other_person_min_area_share", "other_person_min_height_share"):
            if not 0 <= getattr(self, name) <= 1:
                raise ParameterError(f"`{name}` must be in [0, 1], got {getattr(self, name)}.")
        if self.camera_motion_model not in ("homography", "similarity"):
            raise ParameterError(f"`camera_motion_model` must be 'homography' or 'similarity', got "
                                 f"{self.camera_motion_model!r}.")
        if not self.held_max_change_u8 >= 0:
            raise ParameterError(f"`held_max_change_u8` must be >= 0, got {self.held_max_change_u8}.")
        if not self.background_switch_margin_u8 >= 0:
            raise ParameterError(f"`background_switch_margin_u8` must be >= 0, got {self.background_switch_margin_u8}.")
        if not self.camera_max_shift_px > 0:
            raise ParameterError(f"`camera_max_shift_px` must be positive, got {self.camera_max_shift_px}.")


@dataclass(frozen=True)
class MaskQualityParams:
    """Parameters of ``quality.mask_quality``: when a frame's mask is doubtful, judged against the registered body's
    render (distances as shares of the person's height in the masks)."""

    min_render_iou: float = 0.77  # a frame whose mask overlaps the render that explains it best less than this is
    # flagged (bench_phone_flags.py: that overlap runs a median 0.013 below the mask's true IoU, so a mask of true IoU
    # 0.8 overlaps it by ~0.79; 0.75 missed 8 of 56 frames below 0.8 there, 0.77 3, false flags 2 of 64 either way)
    max_iou_drop: float = 0.1  # ... or less than the clip's median overlap minus this
    far_height_fraction: float = 0.06  # mask pixels farther than this from the render are "far" (a ghost, a
    # second person)
    max_far_fraction: float = 0.1  # a frame whose far pixels exceed this share of its mask is flagged
    max_missing_fraction: float = 0.2  # ... or whose render lies outside the mask (a hole) by more than this share

    def __post_init__(self):
        for name in ("min_render_iou", "max_iou_drop", "far_height_fraction", "max_far_fraction",
                     "max_missing_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ParameterError(f"`{name}` must be in [0, 1], got {getattr(self, name)}.")
