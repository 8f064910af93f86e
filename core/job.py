"""What one job is: the inputs, the settings of every stage, and the result's status (no bpy).

The add-on's operators, the batch and the background job build a ``RegistrationJob`` (with
``io.settings.apply_settings`` for a settings file) and hand it to the one pipeline
(``sportreg_addon.pipeline.run_job``), which returns a ``JobResult``.
"""

from dataclasses import dataclass, field

from .body.asset import BODY_KINDS
from .camera.solve import CameraSolveParams
from .camera.sources import CameraEstimateParams
from .errors import ParameterError
from .executors import check_scheduler
from .phases import MOTIONS
from .refinement.noise_band import NoiseBandParams
from .refinement.registration import RegistrationParams
from .segmentation.params import MaskQualityParams, SegmentationParams
from .status import JobStatus
from .temporal.alignment import AlignmentParams


@dataclass(frozen=True)
class DefaultCameraParams:
    """Framing used when no camera is given: in front of the reference (its -Y side), looking at it."""

    distance_m: float = 5.0
    height_m: float = 1.2
    fov_x_deg: float = 45.0
    width_px: int = 320
    height_px: int = 240

    def __post_init__(self):
        if not self.distance_m > 0:
            raise ParameterError(f"`distance_m` must be positive, got {self.distance_m}.")
        if not 1.0 < self.fov_x_deg < 170.0:
            raise ParameterError(f"`fov_x_deg` must be in (1, 170) degrees, got {self.fov_x_deg}.")
        if self.width_px < 8 or self.height_px < 8:
            raise ParameterError(f"image size must be at least 8x8 px, got {self.width_px}x{self.height_px}.")


def parse_event_frames(items, source):
    """``["top=64", "impact=80.5"]`` -> {event name: reference frame}; ``source`` names the option in the error."""
    out = {}
    for item in items:
        name, sep, frame = str(item).partition("=")
        try:
            out[name.strip()] = float(frame)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise ParameterError(f"{source} {item!r}: expected NAME=FRAME with FRAME a reference frame number.")
    return out


@dataclass(frozen=True)
class PhaseSettings:
    """Which key events to find on the reference (``core.phases.detect_phases``) and map to the video.

    ``event_frames``: {event name: reference frame} given by the user; they replace (or add to) the detected ones.
    """

    motion: str = "auto"  # "auto", "golf", "pitch" or "generic"
    handedness: str | None = None  # None or "auto": from the motion; "right" or "left"
    event_frames: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.motion not in MOTIONS:
            raise ParameterError(f"`phases.motion` must be one of {', '.join(MOTIONS)}, got {self.motion!r}.")
        hand = None if self.handedness in (None, "auto") else self.handedness
        if hand not in (None, "right", "left"):
            raise ParameterError(f"`phases.handedness` must be 'auto', 'right' or 'left', got {self.handedness!r}.")
        object.__setattr__(self, "handedness", hand)
        if not isinstance(self.event_frames, dict):
            raise ParameterError(f"`phases.event_frames` must be a table of event name = reference frame, got "
                                 f"{self.event_frames!r}.")
        for name, frame in self.event_frames.items():
            if isinstance(frame, bool) or not isinstance(frame, (int, float)) or not frame >= 0:
                raise ParameterError(f"`phases.event_frames.{name}` must be a reference frame >= 0, got {frame!r}.")


@dataclass(frozen=True)
class RegistrationJob:
    reference_path: str
    output_dir: str
    masks_path: str | None = None  # the performer's body regions S' (.npz or a folder of PNGs); None: segment
    camera_path: str | None = None  # .qca(.txt) / .json / .toml camera file or a .blend; None: estimated
    video_path: str | None = None  # the performer's video (a file, or a folder of images)
    truth_dir: str | None = None  # a performer case folder: compare the results with its truth
    bvh_scale_m_per_unit: float | None = None
    camera: DefaultCameraParams = field(default_factory=DefaultCameraParams)  # no camera and no video
    camera_estimate: CameraEstimateParams = field(default_factory=CameraEstimateParams)  # no camera, a video
    # No camera file: the camera solved from the masks and the reference (``core.camera.solve``); its prior is
    # ``camera_fov_deg`` (a horizontal field of view the user knows), else the video file's 35 mm focal length.
    camera_solve: CameraSolveParams = field(default_factory=CameraSolveParams)
    camera_fov_deg: float | None = None
    camera_crop_tolerance_px: int = 0  # a video this much smaller than the calibration is taken as cropped
    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    clean_plate_path: str | None = None  # an image (or a video) of the scene without people, for segmentation
    mask_quality: MaskQualityParams = field(default_factory=MaskQualityParams)  # when a frame's mask is doubtful
    alignment: AlignmentParams = field(default_factory=AlignmentParams)
    registration: RegistrationParams = field(default_factory=RegistrationParams)
    last_stage: int = 4  # 1: reference and camera only; 2: stop after the temporal correspondence; 4: all
    max_video_frames: int | None = None  # use only the first N frames of the masks (a quick preview)
    save_blend: bool = True
    camera_id: str | None = None  # which camera of a multi-camera file (.qca serial, JSON/TOML key or name,
    # the camera object's name in a .blend)
    reference_armature: str | None = None  # armature name in a .blend reference (default: the animated one)
    use_cache: bool = True  # reuse finished stages from <output_dir>/cache
    export_comparison: bool = True  # comparison.fbx and comparison.glb (needs stages 3-4)
    comparison_video: bool = True  # comparison.mp4, the video beside the expert (needs stages 3-4)
    min_mask_area_px: int = 20  # frames whose mask has fewer body pixels are skipped (empty segmentation)
    plot_frames: int = 5  # video frames shown in registration_frames.png
    body_model: str = "mpfb2_solver"  # body H of stages 2-4: "mpfb2_solver" (MPFB2, 3,500 triangles) or "mannequin"
    working_person_height_px: int = 80  # stages 2-3 run on the person's box scaled to this height (never
    # upscaled; a person up to 1.25x this keeps the video as it is; 0: off). 80 px: the benchmarks' clips
    # (160x120, the performer 43-73 px tall) run unchanged, and a phone clip runs at the size they measured
    dask_scheduler: str | None = None  # stage-3 frames as Dask tasks: "local" or an address (core.executors)
    phases: PhaseSettings = field(default_factory=PhaseSettings)  # key events of the motion (report "phases")
    noise_band: NoiseBandParams = field(default_factory=NoiseBandParams)  # the per-bone error's noise band

    def __post_init__(self):
        if self.body_model not in BODY_KINDS:
            raise ParameterError(f"`body_model` must be one of {', '.join(BODY_KINDS)}, got {self.body_model!r}.")
        if self.last_stage not in (1, 2, 4):
            raise ParameterError(f"`last_stage` must be 1, 2 or 4, got {self.last_stage}.")
        if self.max_video_frames is not None and self.max_video_frames < 1:
            raise ParameterError(f"`max_video_frames` must be >= 1, got {self.max_video_frames}.")
        if self.min_mask_area_px < 0:
            raise ParameterError(f"`min_mask_area_px` must be >= 0, got {self.min_mask_area_px}.")
        if self.working_person_height_px < 0 or (0 < self.working_person_height_px < 16):
            raise ParameterError(f"`working_person_height_px` must be 0 (off) or at least 16, got "
                                 f"{self.working_person_height_px}.")
        if self.camera_fov_deg is not None and not (isinstance(self.camera_fov_deg, (int, float))
                                                    and 1.0 < self.camera_fov_deg < 170.0):
            raise ParameterError(f"`camera_fov_deg` must be a horizontal field of view in (1, 170) degrees, got "
                                 f"{self.camera_fov_deg!r}.")
        if self.camera_crop_tolerance_px < 0:
            raise ParameterError(f"`camera_crop_tolerance_px` must be >= 0, got {self.camera_crop_tolerance_px}.")
        object.__setattr__(self, "dask_scheduler", check_scheduler(self.dask_scheduler))


@dataclass(kw_only=True)
class JobResult:
    status: JobStatus
    message: str
    outputs: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    history: list = field(default_factory=list)

    def __post_init__(self):
        self.status = JobStatus(self.status)  # also checks it
