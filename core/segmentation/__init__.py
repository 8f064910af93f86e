"""The performer's body region S' in every frame of a video: ``segment`` runs the steps (``camera_motion``,
``masks``, ``tracks``) with the ``params``."""

from .camera_motion import camera_motion_px
from .masks import background_model, coarse_mask, edge_alpha_refine, fill_holes, overlay, refine_mask, skin_mask
from .params import SegmentationParams
from .stabilize import CameraMotion, estimate_camera_motion, warp_video
from .segment import SegmentationError, SegmentationResult, masks_from_files, segment_video, segment_video_file

__all__ = ["SegmentationParams", "SegmentationError", "SegmentationResult", "segment_video", "segment_video_file",
           "masks_from_files", "background_model", "coarse_mask", "refine_mask", "edge_alpha_refine", "fill_holes",
           "skin_mask", "camera_motion_px", "overlay", "CameraMotion", "estimate_camera_motion", "warp_video"]
