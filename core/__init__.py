"""sportreg core: the science, with numpy, scipy and OpenCV only (never bpy or mathutils)."""

from . import (alignment, body_model, bvh_check, camera, errors, joint_limits, overlay, performer_case,  # noqa: F401
               posture_error, raster, rotations, sample_motion, silhouette, skeleton, temporal, video_io)
