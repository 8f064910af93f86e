"""The performer's body region S' in every frame of a video: background model, masks, person tracks.
"""

from .segment import SegmentationError, SegmentationParams, SegmentationResult, segment_video, segment_video_file, masks_from_files

__all__ = ["SegmentationError", "SegmentationParams", "SegmentationResult", "segment_video", "segment_video_file", "masks_from_files"]
