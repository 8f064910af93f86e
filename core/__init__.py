"""sportreg core: the science, with numpy, scipy and OpenCV only (never bpy or mathutils)."""

from . import (alignment, body_asset, body_decimation, body_model, bp, bvh_check, camera, candidates,  # noqa: F401
               errors, joint_limits, mpfb2_body, overlay, performer_case, posture_error, raster, refinement,
               real_pairs, registration, rotations,
               sample_motion, silhouette, skeleton, synthetic_protocol, temporal, video_io)
