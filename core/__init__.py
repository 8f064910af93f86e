"""sportreg core: the science, with numpy, scipy and OpenCV only (never bpy or mathutils)."""

from . import (alignment, body_decimation, body_model, bp, bvh_check, camera, candidates, errors,  # noqa: F401
               joint_limits, mpfb2_body, overlay, performer_case, posture_error, raster, refinement, registration,
               rotations,
               sample_motion, silhouette, skeleton, synthetic_protocol, temporal, video_io)
