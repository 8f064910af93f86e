"""sportreg core: the science, with numpy, scipy and OpenCV only (never bpy or mathutils)."""

from . import body_model, bvh_check, camera, errors, joint_limits, overlay, rotations, sample_motion, skeleton  # noqa: F401
