"""Files: videos and masks, atomic writes, the per-stage cache, the user's tables, BVH checks.
"""

from .video import read_video, read_masks, read_clean_plate
from .atomic import atomic_output, atomic_write_json
from .cache import StageCache, FrameStore

__all__ = ["read_video", "read_masks", "read_clean_plate", "atomic_output", "atomic_write_json", "StageCache",
           "FrameStore"]
